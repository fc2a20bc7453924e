"""What the back end takes and gives: the initial prior, the counts of what happened to the
measurements and the solver, and the per-frame result (:class:`~relocalize.backend.smoother.Backend`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class InitialPrior:
    """The prior on the first frame's pose.

    Attributes:
        pose: (3,) world_T_body (x, y, θ); θ is ignored when ``heading_known`` is False.
        covariance: (3, 3) in **world axes**.
        heading_known: False: the heading is uninformative — the prior is a world-axes position prior plus
            a heading prior of standard deviation ``sqrt(covariance[2, 2])`` around ``pose[2]``, never a
            Pose2 prior (whose Logmap error would couple a wrong heading into the position).
        consumes_first_measurement: the prior *is* the first frame's measurement (``--prior first``); that
            measurement then adds no factor of its own (no double counting).
    """

    pose: FloatArray
    covariance: FloatArray
    heading_known: bool = True
    consumes_first_measurement: bool = False


@dataclass
class BackendCounts:
    """What happened to the measurements and the solver, counted."""

    frames: int = 0
    measurements: int = 0
    used: int = 0
    down_weighted: int = 0
    rejected: int = 0
    missing: int = 0
    rejected_before_initialization: int = 0
    recoveries: int = 0
    initialized_at_frame: int | None = None
    window_held_frames: int | None = None
    kidnaps_declared: int = 0
    kidnaps_retracted: int = 0
    priors_refuted: int = 0
    multimodal_measurements: int = 0
    secondary_mode_chosen: int = 0

    def as_dict(self) -> dict[str, int | None]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class BackendResult:
    """Everything the back end produced, one row per frame.

    Attributes:
        utime: (N,) int64 µs.
        online_pose: (N, 3) online estimate of each frame right after its update; NaN before the first
            estimate (global localization still collecting).
        online_covariance: (N, 3, 3) its marginal covariance, **world axes**; NaN where the pose is NaN.
        status: (N,) measurement status of each frame (types.MEASUREMENT_STATUSES).
        nis: (N,) squared Mahalanobis distance of each measurement's innovation; NaN without one.
        nis_dimension: (N,) its dimension (3 full pose, 2 position-only, 0 without a measurement).
        mode: (N,) the mode of each frame's measurement that the online estimate used (0 for a
            single-mode measurement), −1 where none was (the null component, rejected, missing, kidnap).
        smoothed_pose: (N, 3) whole-session smoothing; NaN where no smoothing was run.
        counts: what happened, counted.
    """

    utime: NDArray[np.int64]
    online_pose: FloatArray
    online_covariance: FloatArray
    status: tuple[str, ...]
    nis: FloatArray
    nis_dimension: NDArray[np.int64]
    smoothed_pose: FloatArray
    counts: dict[str, int | None]
    mode: NDArray[np.int64] | None = None
