"""The online incremental smoother behind one interface: ``gtsam.IncrementalFixedLagSmoother`` (bounded work
per update) or plain iSAM2, fed only new factors and new values (each pose's between factor in the same
update as the pose); estimates and marginals read through ``calculateEstimatePose2`` and
``marginalCovariance`` (on the pose's own axes).

While an uninformative initial heading is still unobservable the fixed-lag window is held open (bounded by
``hold_max_frames``), so that no frame is marginalized at an undetermined linearization point
(:meth:`OnlineSmoother.hold_window`).

Multimodal measurements enter as switched compiled factors (:mod:`~relocalize.backend.mixtures`): after
every update the smoother re-chooses the component of each one still in the window at the updated
estimate and swaps the factors whose choice changed, in one more update.

A fresh smoother can be seeded at a known pose and marginal (:func:`anchor_seed`): the back end does so to
retry a failed update (QR factorization) and to restore a kidnap declaration's abandoned track.
"""

from __future__ import annotations

import logging
import math

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend.factors import checked_covariance, gaussian, pose2, pose_array
from relocalize.backend.mixtures import OnlineMixtures, TermGraph, changed
from relocalize.backend.strategies import BackendConfig

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


class OnlineSmoother:
    """The incremental smoother of a config: fixed-lag (window in frames, one timestamp per key = its
    frame index) or plain iSAM2.

    Args:
        config: the back end's settings (``smoother``, ``lag_frames``, the iSAM2 relinearization keys).
        qr: QR factorization instead of Cholesky (slower, but solves the poorly conditioned systems
            Cholesky declares indeterminate).
    """

    def __init__(self, config: BackendConfig, *, qr: bool = False) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(config.relinearize_threshold)
        params.relinearizeSkip = config.relinearize_skip
        if qr:
            # QR is slower than Cholesky but solves the poorly conditioned systems Cholesky declares
            # indeterminate (e.g. a very tight odometry next to an uninformative heading).
            params.setFactorization("QR")
        self.fixed_lag: gtsam.IncrementalFixedLagSmoother | None = None
        self.isam2: gtsam.ISAM2 | None = None
        self.lag = float(config.lag_frames)
        if config.smoother == "fixed-lag":
            self.fixed_lag = gtsam.IncrementalFixedLagSmoother(self.lag, params)
            self.smoother: gtsam.IncrementalFixedLagSmoother | gtsam.ISAM2 = self.fixed_lag
        else:
            self.isam2 = gtsam.ISAM2(params)
            self.smoother = self.isam2
        self.lag_frames = config.lag_frames
        self.mixtures = OnlineMixtures()
        #: Factor swaps made by re-choosing a mixture's component (each a removal plus an addition).
        self.swaps = 0

    def update(
        self, graph: TermGraph | gtsam.NonlinearFactorGraph, values: gtsam.Values, frames: list[int]
    ) -> None:
        """Add new factors and the new values of ``frames`` (the keys X(k) of the new values); then
        re-choose the components of the mixture measurements in the window."""
        if isinstance(graph, TermGraph):
            indices = self._update(graph.graph, values, frames)
            self.mixtures.added(graph.terms, indices)
        else:
            self._update(graph, values, frames)
        if self.mixtures.placed and frames:
            self._rechoose(max(frames))

    def _update(
        self,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        frames: list[int],
        remove: list[int] | None = None,
    ) -> list[int]:
        """One smoother update; the smoother's indices of the new factors."""
        if self.fixed_lag is not None:
            stamps = gtsam.FixedLagSmootherKeyTimestampMap()
            for k in frames:
                stamps.insert((X(k), float(k)))  # type: ignore[no-untyped-call]
            self.fixed_lag.update(graph, values, stamps, remove or [])
            result = self.fixed_lag.getISAM2Result()
        else:
            assert self.isam2 is not None
            result = self.isam2.update(graph, values, remove or [])
        return [int(i) for i in result.getNewFactorsIndices()]

    def _rechoose(self, newest: int) -> None:
        """Re-choose each window mixture's component at the estimate; swap the factors that changed."""
        window = max(self.lag, float(self.lag_frames))
        self.mixtures.forget_before(newest - int(window) + 1)
        placed = self.mixtures.placed
        if not placed:
            return
        wanted = np.array([p.term.frame for p in placed])
        if self.fixed_lag is not None:
            values = self.fixed_lag.calculateEstimate()
            frames = np.asarray(values.keys(), dtype=np.int64) - X(0)
            rows = np.minimum(np.searchsorted(frames, wanted), len(frames) - 1)
            present = frames[rows] == wanted
            if not present.all():  # marginalized already: the choice is final
                self.mixtures.keep(present)
                rows = rows[present]
            at = gtsam.utilities.extractPose2(values)[rows]
        else:
            at = np.array([pose_array(self.smoother.calculateEstimatePose2(X(int(k)))) for k in wanted])
        swaps = changed(self.mixtures.placed, self.mixtures.stack.choose(at.reshape(-1, 3)))
        if not swaps:
            return
        graph = gtsam.NonlinearFactorGraph()
        for p, mode in swaps:
            graph.add(p.term.factor(mode))
        indices = self._update(graph, gtsam.Values(), [], [p.index for p, _ in swaps])
        for (p, mode), index in zip(swaps, indices, strict=True):
            p.mode, p.index = mode, index
        self.swaps += len(swaps)

    def set_lag(self, frames: float) -> None:
        """Change the fixed-lag window (frames); no effect on plain iSAM2."""
        self.lag = frames
        if self.fixed_lag is not None:
            self.fixed_lag.setSmootherLag(frames)

    def hold_window(self, k: int, started: int, cov_body: FloatArray, config: BackendConfig) -> int | None:
        """Keep every frame in the fixed-lag window while the newest heading is still unobservable.

        Marginalizing a frame freezes its linearization point; a frame linearized at a heading that the
        motion has not yet determined (an uninformative initial heading) would lock that error in. So the
        window is held open until the newest heading's σ falls below ``hold_heading_sigma_rad`` (or for
        at most ``hold_max_frames`` frames), then shrinks back to ``lag_frames``: the old frames are then
        marginalized at a well-determined linearization point. Bounded work: the hold ends by itself.

        Args:
            k: the newest frame; ``cov_body`` (3, 3) its marginal, on its own axes.
            started: the frame the track started at (the hold can only begin there).
            config: ``lag_frames``, ``hold_heading_sigma_rad``, ``hold_max_frames``.

        Returns:
            The frames held so far when the hold begins (0) or ends (its length), else None.
        """
        if self.fixed_lag is None:
            return None
        sigma = math.sqrt(max(float(cov_body[2, 2]), 0.0))
        held = self.lag > config.lag_frames
        uncertain = sigma > config.hold_heading_sigma_rad
        if uncertain and not held and k - started < config.hold_max_frames:
            if k == started:
                logger.info(
                    "frame %d: heading σ %.2f rad; holding the window open until it is observable", k, sigma
                )
                self.set_lag(float(config.hold_max_frames))
                return 0
        elif held and (not uncertain or k - started >= config.hold_max_frames):
            logger.info(
                "frame %d: heading σ %.3f rad; fixed-lag window back to %d frames",
                k,
                sigma,
                config.lag_frames,
            )
            self.set_lag(float(config.lag_frames))
            return k - started
        return None

    def estimate(self, k: int) -> tuple[FloatArray, FloatArray]:
        """(3,) pose and (3, 3) marginal covariance on the pose's own (body) axes."""
        pose = pose_array(self.smoother.calculateEstimatePose2(X(k)))
        return pose, np.asarray(self.smoother.marginalCovariance(X(k)), dtype=np.float64)


def anchor_seed(
    k: int, pose: FloatArray, covariance_body: FloatArray, *, min_variance: float
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The first update of a fresh smoother that takes over at frame k: a prior on X(k) at ``pose`` (3,)
    with its marginal ``covariance_body`` (3, 3, the pose's axes), and the value of X(k).

    Raises:
        DataError: the marginal is not a usable covariance.
    """
    cov = checked_covariance(covariance_body, "marginal", min_variance=min_variance)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose2(X(k), pose2(pose), gaussian(cov)))
    values = gtsam.Values()
    values.insert(X(k), pose2(pose))
    return graph, values
