"""The odometry-to-measurements fit: one rigid SE(2) transform that lays an odometry chain onto a window of
absolute measurements, with the fit's χ² and covariance.

Two parts of the back end ask the same question — do these measurements describe one trajectory once the
odometry between them is taken into account, and where is it? — and both ask it here:

- the global initialization (``--prior none``, :class:`~relocalize.backend.smoother.Backend`): the newest
  ``init_window`` measurements, tested at ``init_probability``;
- the kidnap detector's consistency test (:mod:`relocalize.backend.kidnap`, docs/kidnap.md step 2): a run
  of disagreeing measurements, tested at ``consistency_probability``.

The fit (:func:`fit_alignment`): the window is the pool's newest measurements, extended backwards (for
position-only ones) until the odometry spans ``min_travel_m`` — the heading of a position-only window is
unobservable without motion; world_T_odo starts from the measured headings' weighted circular mean (or a
weighted 2-D Procrustes fit of the positions) and is refined by Gauss–Newton with each measurement's full
innovation covariance (its own plus the odometry chain's, relative to the window's first frame); the fit
is *consistent* when its χ² is below the χ² quantile with Σ dims − 3 degrees of freedom.

Pure numpy: no gtsam, no state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.geometry import compose, compose_jacobians, covariance_body_to_world, wrap_angle
from relocalize.stats import chi2_quantile

FloatArray = NDArray[np.float64]


@dataclass
class PendingFrame:
    """A frame's inputs as the back end receives them (``Backend.add_frame``), before they are in a graph:
    buffered by the global initialization, remembered by the kidnap detector.

    Attributes:
        frame: the frame's index k.
        delta: (3,) relative pose from the previous frame (prev_T_curr); None for the first frame of a
            chain (it is ignored there).
        delta_covariance: (3, 3) its covariance on the end pose's axes.
        measurement: (3,) measured world_T_body (θ NaN: position-only), or None.
        measurement_covariance: (3, 3) world axes.
    """

    frame: int
    delta: FloatArray | None
    delta_covariance: FloatArray | None
    measurement: FloatArray | None
    measurement_covariance: FloatArray | None


@dataclass(frozen=True)
class Alignment:
    """A consistent fit of an odometry chain to a window of measurements.

    Attributes:
        window: indices (into the frames given to :func:`fit_alignment`) of the fitted measurements,
            oldest first.
        world_T_odo: (3,) the transform (x m, y m, φ rad) that maps the chain's poses into the world.
        chi2: the measurements' χ² against the aligned chain; ``dof`` its degrees of freedom (Σ dims − 3).
        covariance: (3, 3) covariance of world_T_odo's (tx, ty, φ) (inverse Gauss–Newton information);
            None when the information is singular.
    """

    window: tuple[int, ...]
    world_T_odo: FloatArray  # noqa: N815 (frames in the name, docs/conventions.md)
    chi2: float
    dof: int
    covariance: FloatArray | None


def fit_alignment(
    frames: Sequence[PendingFrame],
    odo: FloatArray,
    pool: list[int],
    size: int,
    *,
    min_travel_m: float,
    probability: float,
) -> Alignment | None:
    """Fit the odometry chain to the newest ``size`` measurements of ``pool`` (extended as needed).

    Args:
        frames: consecutive frames (the first one's delta is ignored).
        odo: (N, 3) each frame's pose in the odometry chain (:func:`odometry_chain`, or any fixed origin).
        pool: indices of frames with a measurement, oldest first; 1 <= ``size`` <= len(pool).
        size: the window's length before the extension.
        min_travel_m: a position-only window must span at least this odometry distance.
        probability: χ² probability (Σ dims − 3 dof) below whose quantile the fit is consistent.

    Returns:
        The fit, or None when a position-only window cannot span ``min_travel_m`` within the pool, or the
        fit is not consistent (or has no degree of freedom).
    """
    window = extend_window(frames, odo, pool, size, min_travel_m)
    if window is None:
        return None
    odo_cov = chain_covariance(frames, window[0])
    meas = np.array([frames[i].measurement for i in window])
    meas_cov = np.array([frames[i].measurement_covariance for i in window])
    o, oc = odo[window], odo_cov[window]
    world_T_odo = refine_alignment(align(o, meas, meas_cov), o, oc, meas, meas_cov)
    value, dof = alignment_chi2(world_T_odo, o, oc, meas, meas_cov)
    if dof <= 0 or value > chi2_quantile(probability, dof):
        return None
    covariance = alignment_covariance(world_T_odo, o, oc, meas, meas_cov)
    return Alignment(tuple(window), world_T_odo, float(value), int(dof), covariance)


def extend_window(
    frames: Sequence[PendingFrame], odo: FloatArray, pool: list[int], size: int, min_travel_m: float
) -> list[int] | None:
    """The pool's newest ``size`` measurements; a position-only window is extended backwards within the
    pool until the odometry spans ``min_travel_m`` (None when even the whole pool does not)."""
    start = len(pool) - size
    window = pool[start:]
    if any(math.isfinite(float(frames[i].measurement[2])) for i in window):  # type: ignore[index]
        return window
    while start > 0 and travel(odo, pool[start:]) < min_travel_m:
        start -= 1
    window = pool[start:]
    if travel(odo, window) < min_travel_m:
        return None
    return window


def odometry_chain(deltas: Sequence[FloatArray | None]) -> FloatArray:
    """(N, 3) poses of consecutive frames in the frame of the first one (its delta ignored)."""
    out = np.zeros((len(deltas), 3))
    for i in range(1, len(deltas)):
        d = deltas[i]
        assert d is not None
        out[i] = compose(out[i - 1], d)
    return out


def travel(odo: FloatArray, window: list[int]) -> float:
    """Largest odometry distance (m) of a window's frames from its first frame."""
    return float(np.max(np.linalg.norm(odo[window, :2] - odo[window[0], :2], axis=1)))


def chain_covariance(frames: Sequence[PendingFrame], start: int) -> FloatArray:
    """(N, 3, 3) covariance of each frame's chain pose relative to frame ``start``, on that pose's axes
    (zero up to ``start``)."""
    n = len(frames)
    out = np.zeros((n, 3, 3))
    for i in range(start + 1, n):
        d, c = frames[i].delta, frames[i].delta_covariance
        assert d is not None and c is not None
        j1, _ = compose_jacobians(np.zeros(3), d)
        out[i] = j1 @ out[i - 1] @ j1.T + c
    return out


def align(odo: FloatArray, meas: FloatArray, meas_cov: FloatArray) -> FloatArray:
    """world_T_odo (3,) that best maps odometry poses onto the measurements (weighted SE(2) fit).

    The rotation comes from the measured headings when any are present (circular mean weighted by
    1/σθ²), else from a weighted 2-D Procrustes fit of the positions.
    """
    w = 1.0 / np.trace(meas_cov[:, :2, :2], axis1=1, axis2=2)
    full = np.isfinite(meas[:, 2])
    if np.any(full):
        dth = wrap_angle(meas[full, 2] - odo[full, 2])
        wt = 1.0 / meas_cov[full, 2, 2]
        phi = float(np.arctan2(np.sum(wt * np.sin(dth)), np.sum(wt * np.cos(dth))))
    else:
        o_c = odo[:, :2] - np.average(odo[:, :2], axis=0, weights=w)
        m_c = meas[:, :2] - np.average(meas[:, :2], axis=0, weights=w)
        cross = np.sum(w * (o_c[:, 0] * m_c[:, 1] - o_c[:, 1] * m_c[:, 0]))
        dot = np.sum(w * (o_c[:, 0] * m_c[:, 0] + o_c[:, 1] * m_c[:, 1]))
        phi = float(np.arctan2(cross, dot))
    c, s = math.cos(phi), math.sin(phi)
    rotated = odo[:, :2] @ np.array([[c, s], [-s, c]])
    t = np.average(meas[:, :2] - rotated, axis=0, weights=w)
    return np.array([t[0], t[1], phi])


def transform_jacobian(world_T_odo: FloatArray, odo_pose: FloatArray) -> FloatArray:
    """(3, 3) ∂(world_T_odo ∘ odo_pose)/∂(tx, ty, φ), world axes.

    p = R(φ)·o + t, θ = φ + o_θ, so the Jacobian is [[1, 0, −s·ox − c·oy], [0, 1, c·ox − s·oy], [0, 0, 1]].
    """
    c, s = math.cos(float(world_T_odo[2])), math.sin(float(world_T_odo[2]))
    ox, oy = float(odo_pose[0]), float(odo_pose[1])
    return np.array([[1.0, 0.0, -s * ox - c * oy], [0.0, 1.0, c * ox - s * oy], [0.0, 0.0, 1.0]])


def residuals(
    world_T_odo: FloatArray, odo: FloatArray, odo_cov: FloatArray, meas: FloatArray, meas_cov: FloatArray
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """Per measurement: innovation ν, its covariance S and ∂ν/∂(tx, ty, φ), for a world_T_odo guess
    (2-vectors for position-only measurements)."""
    pred = compose(world_T_odo, odo)
    out = []
    for i in range(len(meas)):
        p_world = covariance_body_to_world(odo_cov[i], pred[i, 2])
        jac = transform_jacobian(world_T_odo, odo[i])
        if np.isfinite(meas[i, 2]):
            nu = np.array([*(meas[i, :2] - pred[i, :2]), float(wrap_angle(meas[i, 2] - pred[i, 2]))])
            out.append((nu, meas_cov[i] + p_world, -jac))
        else:
            out.append((meas[i, :2] - pred[i, :2], meas_cov[i, :2, :2] + p_world[:2, :2], -jac[:2]))
    return out


def refine_alignment(
    guess: FloatArray, odo: FloatArray, odo_cov: FloatArray, meas: FloatArray, meas_cov: FloatArray
) -> FloatArray:
    """Gauss–Newton on world_T_odo with each measurement's full innovation covariance (a few steps)."""
    x = guess.copy()
    for _ in range(5):
        h = np.zeros((3, 3))
        b = np.zeros(3)
        for nu, cov, jac in residuals(x, odo, odo_cov, meas, meas_cov):
            w = np.linalg.inv(cov)
            h += jac.T @ w @ jac
            b += jac.T @ w @ nu
        try:
            step = np.linalg.solve(h, -b)
        except np.linalg.LinAlgError:
            break
        x = x + step
        x[2] = float(wrap_angle(x[2]))
        if np.max(np.abs(step)) < 1e-9:
            break
    return x


def alignment_chi2(
    world_T_odo: FloatArray, odo: FloatArray, odo_cov: FloatArray, meas: FloatArray, meas_cov: FloatArray
) -> tuple[float, int]:
    """χ² of the measurements against the aligned odometry, and its degrees of freedom (Σ dims − 3)."""
    total, dims = 0.0, 0
    for nu, cov, _ in residuals(world_T_odo, odo, odo_cov, meas, meas_cov):
        total += float(nu @ np.linalg.solve(cov, nu))
        dims += nu.shape[0]
    return total, dims - 3


def alignment_covariance(
    world_T_odo: FloatArray, odo: FloatArray, odo_cov: FloatArray, meas: FloatArray, meas_cov: FloatArray
) -> FloatArray | None:
    """(3, 3) covariance of world_T_odo's (tx, ty, φ): the inverse Gauss–Newton information at the fit;
    None when that information is singular."""
    info = np.zeros((3, 3))
    for _, s, jac in residuals(world_T_odo, odo, odo_cov, meas, meas_cov):
        info += jac.T @ np.linalg.solve(s, jac)
    try:
        return np.asarray(np.linalg.inv(info), dtype=np.float64)
    except np.linalg.LinAlgError:
        return None


def pose_covariance(
    world_T_odo: FloatArray, odo_pose: FloatArray, transform_covariance: FloatArray
) -> FloatArray:
    """World-axes covariance (3, 3) of world_T_odo ∘ odo_pose given world_T_odo's (tx, ty, φ) covariance
    (the odometry pose taken as exact: the fit's own uncertainty)."""
    jac = transform_jacobian(world_T_odo, odo_pose)
    out = jac @ transform_covariance @ jac.T
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)
