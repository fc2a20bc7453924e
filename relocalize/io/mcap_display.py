"""The geometry of the MCAP file's Foxglove display copies: which rows a viewer is sent, and where.

The writer (:mod:`relocalize.io.mcap_write`) keeps a viewer's load small and its overlays consistent:
pose copies thinned to one row per :data:`DISPLAY_PERIOD_US` (:func:`period_rows`), trajectories-so-far
once per :data:`PATH_PERIOD_US` (:func:`path_rows`) of at most :data:`PATH_MAX_POSES` poses
(:func:`path_indices`), odometry as odom_T_body (:func:`odom_T_body_of`), everything in the display frame
(ENU, :func:`to_display`), and the REP-105 ``map → odom`` transform that makes ``map → odom → base_link``
the estimate (:func:`map_T_odom_at`). Arrays in, arrays out; the messages are built in
:mod:`relocalize.io.foxglove`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from relocalize.geometry import compose, inverse
from relocalize.io import foxglove as fg
from relocalize.types import Odometry, PoseSeries, interpolate_poses

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The Foxglove copies of odometry and ground truth (PoseInFrame, and odom → base_link) keep one row per
#: this period of log time (the first of each period, and the last row): a viewer needs no more than 20 Hz.
DISPLAY_PERIOD_US = 50_000
#: A trajectory-so-far (foxglove.PosesInFrame) is published once per this period of log time ...
PATH_PERIOD_US = 2_000_000
#: ... with at most this many poses (evenly decimated, always ending at the newest one).
PATH_MAX_POSES = 500


def to_display(
    pose: FloatArray, cov: FloatArray | None, world_frame: str
) -> tuple[FloatArray, FloatArray | None]:
    """Poses (N, 3) and covariances (N, 3, 3) or None of a ``world_frame`` session in the display frame
    (ENU): converted from NED, as given from ENU."""
    if world_frame == "NED":
        return fg.ned_to_enu(pose, cov)
    return np.asarray(pose, dtype=np.float64), cov


def period_rows(utime: IntArray, period_us: int) -> IntArray:
    """Indices of the rows of increasing ``utime`` (N,) that open a new ``period_us`` period counted from
    the first row, plus the last row (sorted, unique; empty for N = 0)."""
    if utime.size == 0:
        return np.zeros(0, np.int64)
    bins = (utime - utime[0]) // period_us
    first = np.concatenate([[0], np.flatnonzero(np.diff(bins) != 0) + 1])
    return np.union1d(first, [utime.size - 1]).astype(np.int64)


def path_rows(utime: IntArray) -> IntArray:
    """Rows of increasing ``utime`` (N,) that publish a trajectory-so-far: the last row of each
    PATH_PERIOD_US period counted from the first row, and the last row (sorted, unique; empty for N = 0)."""
    if utime.size == 0:
        return np.zeros(0, np.int64)
    bins = (utime - utime[0]) // PATH_PERIOD_US
    return np.union1d(np.flatnonzero(np.diff(bins) != 0), [utime.size - 1]).astype(np.int64)


def path_indices(newest: int) -> IntArray:
    """Rows 0..``newest`` drawn in a trajectory-so-far: every ``stride``-th row from row 0 plus the newest,
    at most PATH_MAX_POSES, with ``stride`` the smallest power of two that fits.

    A power-of-two stride keeps successive paths of a stream identical up to their last few poses (the
    stride changes only when the path doubles), which the chunk compression then stores almost for free;
    an evenly spaced selection would shift every pose at every message.
    """
    stride = 1
    while (newest + stride - 1) // stride + 1 > PATH_MAX_POSES:
        stride *= 2
    return np.unique(np.append(np.arange(0, newest + 1, stride, dtype=np.int64), newest))


def odom_T_body_of(odo: Odometry) -> FloatArray:
    """odom_T_body of every row: as given for an absolute stream, composed (vectorised) for a relative one."""
    if odo.kind == "absolute":
        return odo.pose
    d = odo.pose
    heading = np.cumsum(d[:, 2])
    before = np.concatenate([[0.0], heading[:-1]])
    c, s = np.cos(before), np.sin(before)
    x = np.cumsum(c * d[:, 0] - s * d[:, 1])
    y = np.cumsum(s * d[:, 0] + c * d[:, 1])
    return np.stack([x, y, np.mod(heading + np.pi, 2 * np.pi) - np.pi], axis=-1)


def map_T_odom_at(
    track: PoseSeries, odom_utime: IntArray, odom_T_body: FloatArray, world_frame: str
) -> tuple[IntArray, FloatArray]:
    """(utime (M,), map_T_odom (M, 3)) at the track's times inside the odometry's coverage, display
    frame: map_T_body ∘ odom_T_body(t)⁻¹ with odom_T_body (N, 3) at ``odom_utime`` (N,) interpolated."""
    inside = (track.utime >= odom_utime[0]) & (track.utime <= odom_utime[-1])
    utime = track.utime[inside]
    if utime.size == 0:
        return utime, np.zeros((0, 3))
    map_T_body, _ = to_display(track.pose[inside], None, world_frame)
    at = interpolate_poses(PoseSeries(odom_utime, odom_T_body, name="odometry"), utime)
    return utime, compose(map_T_body, inverse(at))
