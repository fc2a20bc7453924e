"""The track a provisional kidnap declaration abandons, kept through the declaration's probation, and its
restoration when the declaration is retracted (docs/kidnap.md, "Recovery").

While the detector holds a declaration provisional, the back end keeps the abandoned track's last estimate
before the declaration (pose and body-axes marginal) and every frame since. A retraction restores that
track exactly as if it had never been abandoned: a fresh online smoother anchored at that estimate is fed
every frame since — odometry link included — with each measurement gated against the restored track's own
prediction (:meth:`AbandonedTrack.restore`). The back end then swaps the smoothers and replaces the
declaration's factors in the whole-session graph by the restored ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.factors import pose2
from relocalize.backend.kidnap import FrameModes
from relocalize.backend.measurement import MeasurementModel
from relocalize.backend.mixtures import TermGraph
from relocalize.backend.online import OnlineSmoother, anchor_seed
from relocalize.backend.session import FrameLog, SessionGraph
from relocalize.backend.strategies import BackendConfig

FloatArray = NDArray[np.float64]

#: A frame kept during a probation: (k, utime, delta, delta covariance, measurement, its covariance, its
#: modes).
ProbationFrame = tuple[
    int, int, FloatArray, FloatArray, FloatArray | None, FloatArray | None, FrameModes | None
]


@dataclass
class AbandonedTrack:
    """The track abandoned by a provisional declaration.

    Attributes:
        anchor: the last frame before the declaration.
        pose: (3,) the track's estimate at ``anchor``.
        covariance_body: (3, 3) its marginal, on the pose's axes.
        graph_size: the whole-session graph's size at the declaration (its factors from then on are the
            declaration's track).
        frames: every frame since, the declaration's frame first.
    """

    anchor: int
    pose: FloatArray
    covariance_body: FloatArray
    graph_size: int
    frames: list[ProbationFrame] = field(default_factory=list)

    def restore(
        self,
        config: BackendConfig,
        model: MeasurementModel,
        log: FrameLog,
        session: SessionGraph,
        k: int,
    ) -> RestoredTrack:
        """Replay the kept frames (up to the newest, frame k) on a fresh smoother anchored at the
        abandoned estimate, gating each measurement against that track's prediction.

        As it goes, frame k's (NIS, dimension) in ``log`` become the restored track's, and the restored
        estimates of the frames before k become the final smoothing's starting values in ``session`` —
        those written before a GTSAM failure part-way stay written.

        Raises:
            RuntimeError: GTSAM cannot solve the restored track (an ill-posed system on a poorly
                conditioned chain).
        """
        online = OnlineSmoother(config)
        seed, seed_values = anchor_seed(
            self.anchor, self.pose, self.covariance_body, min_variance=config.min_variance
        )
        online.update(seed, seed_values, [self.anchor])
        restored = TermGraph()
        pose, cov_body, used_k = self.pose, self.covariance_body, False
        for j, _utime, delta, delta_cov, m, m_cov, modes in self.frames:
            pred, pred_cov = scalar.predict(pose, cov_body, delta, delta_cov)
            graph, gated, use = model.frame_factors(j, pred, pred_cov, delta, delta_cov, m, m_cov, modes)
            if j == k and gated is not None:
                log.nis[k], log.dimension[k] = gated
            values = gtsam.Values()
            values.insert(X(j), pose2(pred))
            online.update(graph, values, [j])
            pose, cov_body = online.estimate(j)
            restored.push_back(graph)
            if j < k:
                session.smoothing_start[j] = pose
            used_k = use
        return RestoredTrack(online, restored, used_k)


@dataclass(frozen=True)
class RestoredTrack:
    """A restored track: its online smoother (estimate at the newest frame), the factors it added (for
    the whole-session graph) and whether the newest frame's measurement was used."""

    online: OnlineSmoother
    factors: TermGraph
    used_newest: bool
