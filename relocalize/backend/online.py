"""The online incremental smoother behind one interface: ``gtsam.IncrementalFixedLagSmoother`` (bounded work
per update) or plain iSAM2, fed only new factors and new values (each pose's between factor in the same
update as the pose); estimates and marginals read through ``calculateEstimatePose2`` and
``marginalCovariance`` (on the pose's own axes).

A fresh smoother can be seeded at a known pose and marginal (:func:`anchor_seed`): the back end does so to
retry a failed update (QR factorization) and to restore a kidnap declaration's abandoned track.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from numpy.typing import NDArray

from relocalize.backend.factors import checked_covariance, gaussian, pose2, pose_array
from relocalize.backend.strategies import BackendConfig

FloatArray = NDArray[np.float64]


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

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, frames: list[int]) -> None:
        """Add new factors and the new values of ``frames`` (the keys X(k) of the new values)."""
        if self.fixed_lag is not None:
            stamps = gtsam.FixedLagSmootherKeyTimestampMap()
            for k in frames:
                stamps.insert((X(k), float(k)))  # type: ignore[no-untyped-call]
            self.fixed_lag.update(graph, values, stamps)
        else:
            assert self.isam2 is not None
            self.isam2.update(graph, values)

    def set_lag(self, frames: float) -> None:
        """Change the fixed-lag window (frames); no effect on plain iSAM2."""
        self.lag = frames
        if self.fixed_lag is not None:
            self.fixed_lag.setSmootherLag(frames)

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
