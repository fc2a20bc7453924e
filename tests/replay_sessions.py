"""Small in-memory sessions for replay tests: relative odometry at 10 Hz, measurements at 2 Hz."""

from __future__ import annotations

import numpy as np

from relocalize.geometry import between, compose, expmap, rotation_matrix, wrap_angle
from relocalize.types import Measurements, Odometry, PoseSeries, Session

STEPS_PER_FRAME = 5


def small_session(
    frames: int = 120, seed: int = 0, *, position_only: bool = False, name: str = "2012-01-08"
) -> tuple[Session, Measurements]:
    """A turning drive with noisy relative odometry (per-step covariance), ground truth at the odometry
    rate and anisotropic, correlated world-axes measurement noise with a few gross outliers."""
    rng = np.random.default_rng(seed)
    n = frames * STEPS_PER_FRAME + 1
    omega = 0.08 * np.sin(np.arange(n) / 25.0) + 0.03
    truth = np.zeros((n, 3))
    for k in range(1, n):
        truth[k] = compose(truth[k - 1], np.array([0.2, 0.0, omega[k]]))
    inc_true = np.zeros((n, 3))
    inc_true[1:] = between(truth[:-1], truth[1:])
    q = np.diag([0.01, 0.005, 0.002]) ** 2
    inc = compose(inc_true, expmap(rng.multivariate_normal(np.zeros(3), q, size=n)))
    utime = (1_326_031_000_000_000 + np.arange(n) * 100_000).astype(np.int64)
    odometry = Odometry(
        utime, inc, "relative", np.broadcast_to(q, (n, 3, 3)).copy(), "per-step", "odometry_rel"
    )
    gt = PoseSeries(utime, truth, name="groundtruth")
    idx = np.arange(frames) * STEPS_PER_FRAME
    cov = np.zeros((frames, 3, 3))
    meas = truth[idx].copy()
    for i in range(frames):
        r = rotation_matrix(rng.uniform(-np.pi, np.pi))
        cov[i, :2, :2] = r @ np.diag([2.0**2, 0.5**2]) @ r.T
        cov[i, 2, 2] = 0.05**2
        meas[i] += rng.multivariate_normal(np.zeros(3), cov[i])
    meas[:, 2] = wrap_angle(meas[:, 2])
    meas[frames // 2, :2] += 60.0  # one gross outlier
    if position_only:
        meas[:, 2] = np.nan
        cov[:, 2, :] = np.nan
        cov[:, :, 2] = np.nan
    session = Session(name, "NED", {"odometry_rel": odometry}, groundtruth=gt)
    return session, Measurements(utime[idx], meas, cov)
