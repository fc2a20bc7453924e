"""From NCLT's 6-DoF rows and 6×6 covariances to planar (x, y, θ), and a cumulative odometry covariance to
per-step noise: the numerical core of the NCLT reader (:mod:`relocalize.io.nclt`), arrays in, arrays out.

θ is the azimuth of the body x axis (:func:`planar_heading`); relative 6-DoF increments are composed in
SE(3) before they are projected (:func:`planar_increments`). The odometry covariance of
``odometry_cov_100hz.csv`` may be cumulative (the covariance of the integrated pose) or per step;
:func:`detect_cumulative` decides from the whole session, and a cumulative one is turned into per-step
noise by :func:`step_noise_from_cumulative`, never used raw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError
from relocalize.geometry import (
    between,
    covariance_world_to_body,
    nearest_psd,
    symmetrize,
    wrap_angle,
    yaw_from_rpy,
)
from relocalize.io.nclt_layout import PLANAR_INDEX, TRIU6_COLS, TRIU6_ROWS
from relocalize.io.textio import psd_mask

FloatArray = NDArray[np.float64]


def planar_heading(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """θ = azimuth of the body x axis (geometry.yaw_from_rpy); ``yaw`` itself, bit for bit, where it
    already lies in (−π, π] and |pitch| < π/2 (the same value, without rounding)."""
    exact = (yaw > -np.pi) & (yaw <= np.pi) & (np.abs(pitch) < np.pi / 2)
    return np.where(exact, yaw, yaw_from_rpy(roll, pitch, yaw))


def six_by_six(triu: FloatArray) -> FloatArray:
    """(N, 21) NCLT upper triangles (docs/formats.md §1.2) → (N, 6, 6) symmetric matrices."""
    out = np.empty((triu.shape[0], 6, 6))
    out[:, TRIU6_ROWS, TRIU6_COLS] = triu
    out[:, TRIU6_COLS, TRIU6_ROWS] = triu
    return out


def planar_block(cov6: FloatArray) -> FloatArray:
    """(N, 6, 6) in (x, y, z, roll, pitch, yaw) → (N, 3, 3) in (x, y, yaw)."""
    return cov6[:, PLANAR_INDEX][:, :, PLANAR_INDEX]


def planar_from_triu(triu: FloatArray) -> FloatArray:
    """(N, 21) NCLT upper triangles → (N, 3, 3) planar (x, y, yaw) blocks, without the full 6×6."""
    slot = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(TRIU6_ROWS, TRIU6_COLS, strict=True))}
    out = np.empty((triu.shape[0], 3, 3))
    for a in range(3):
        for b in range(a, 3):
            out[:, a, b] = out[:, b, a] = triu[:, slot[(int(PLANAR_INDEX[a]), int(PLANAR_INDEX[b]))]]
    return out


@dataclass(frozen=True)
class CumulativeEvidence:
    """What :func:`detect_cumulative` measured on a session's planar covariances.

    Attributes:
        cumulative: the decision.
        nondecreasing_fraction: fraction of steps whose log-determinant does not decrease.
        rank_correlation: Spearman correlation of the log-determinant with time (NaN when constant).
        rows_used: rows with a positive-definite planar covariance that entered the statistics.
    """

    cumulative: bool
    nondecreasing_fraction: float
    rank_correlation: float
    rows_used: int


def detect_cumulative(
    covariance: FloatArray, *, min_nondecreasing: float = 0.9, min_rank_correlation: float = 0.9
) -> CumulativeEvidence:
    """Whether a stream of (N, 3, 3) planar covariances is cumulative (that of an integrated pose).

    A cumulative covariance obeys Σₖ = FₖΣₖ₋₁Fₖᵀ + Qₖ with det Fₖ = 1 (the SE(2) propagation Jacobian),
    so log det Σₖ never decreases; a per-step one goes up and down with the motion. Cumulative ⇔ the
    fraction of non-decreasing steps ≥ ``min_nondecreasing`` and the Spearman correlation of
    log det Σ with time ≥ ``min_rank_correlation``. Rows that are not positive definite are ignored.
    """
    sign, logdet = np.linalg.slogdet(covariance)
    usable = logdet[(sign > 0) & np.isfinite(logdet)]
    if usable.size < 3:
        return CumulativeEvidence(False, float("nan"), float("nan"), int(usable.size))
    frac = float(np.mean(np.diff(usable) >= 0.0))
    rho = rank_correlation_with_index(usable)
    cumulative = bool(frac >= min_nondecreasing and np.isfinite(rho) and rho >= min_rank_correlation)
    return CumulativeEvidence(cumulative, frac, rho, int(usable.size))


def _average_ranks(x: FloatArray) -> FloatArray:
    """Ranks 0..N−1 of ``x``, ties given their average rank (as Spearman's correlation needs)."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    counts = np.diff(np.r_[starts, xs.size])
    ranks = np.empty(x.size)
    ranks[order] = np.repeat(starts + (counts - 1) / 2.0, counts)
    return ranks


def rank_correlation_with_index(x: FloatArray) -> float:
    """Spearman's ρ between ``x`` (N,) and its index (time order); NaN when ``x`` is constant."""
    r = _average_ranks(x)
    t = np.arange(x.size, dtype=np.float64)
    r -= r.mean()
    t -= t.mean()
    denom = float(np.sqrt(np.dot(r, r) * np.dot(t, t)))
    return float(np.dot(r, t) / denom) if denom > 0 else float("nan")


def propagation_jacobian(pose: FloatArray) -> FloatArray:
    """(N−1, 3, 3) Jacobians Fₖ of pose k with respect to pose k−1 for a covariance on the odometry
    frame's (x, y, θ) axes: Fₖ = [[1, 0, −Δy], [0, 1, Δx], [0, 0, 1]] with (Δx, Δy) = tₖ − tₖ₋₁ in
    that frame (a heading error of pose k−1 swings the step's translation)."""
    d = np.diff(pose[:, :2], axis=0)
    f = np.broadcast_to(np.eye(3), (d.shape[0], 3, 3)).copy()
    f[:, 0, 2] = -d[:, 1]
    f[:, 1, 2] = d[:, 0]
    return f


def _floor_matrix(floor_m2: float, floor_rad2: float) -> FloatArray:
    return np.sqrt(np.array([floor_m2, floor_m2, floor_rad2]))


def floor_covariances(
    covariance: FloatArray, floor_m2: float, floor_rad2: float
) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
    """Project (N, 3, 3) matrices to the nearest PSD and floor them.

    The matrix is scaled to S = D⁻¹ΣD⁻¹ with D = diag(√floor_m2, √floor_m2, √floor_rad2), its eigenvalues
    are raised to at least 1 (geometry.nearest_psd), and it is scaled back, so Σ ⪰ diag(floors) in the
    scaled sense. Rows that already satisfy it are returned bit for bit.

    Returns:
        (covariance, not_psd (N,) rows that had a negative eigenvalue, changed (N,) rows modified).
    """
    if not (floor_m2 > 0 and floor_rad2 > 0 and np.isfinite(floor_m2) and np.isfinite(floor_rad2)):
        raise ConfigError(f"variance floors must be positive, got {floor_m2!r} m², {floor_rad2!r} rad²")
    d = _floor_matrix(floor_m2, floor_rad2)
    sym = symmetrize(covariance) / np.outer(d, d)
    changed = ~psd_mask(sym - np.eye(3))
    not_psd = changed.copy()
    not_psd[changed] = ~psd_mask(sym[changed])
    out = covariance.copy()
    if np.any(changed):
        fixed = nearest_psd(sym[changed], floor=1.0)
        out[changed] = fixed * d[:, None] * d[None, :]
    return out, np.asarray(not_psd), np.asarray(changed)


def step_noise_from_cumulative(pose: FloatArray, cumulative: FloatArray) -> FloatArray:
    """Per-step noise from a cumulative covariance, on each step's end-pose body axes (raw, unprojected).

    Assumes the cumulative covariance Σₖ of the integrated pose is on the odometry frame's (x, y, θ)
    axes and was propagated as Σₖ = FₖΣₖ₋₁Fₖᵀ + Qₖ (:func:`propagation_jacobian`). Then
    Qₖ = Σₖ − FₖΣₖ₋₁Fₖᵀ is the step noise in those axes, and A(θₖ) Qₖ A(θₖ)ᵀ with A = diag(R(θₖ)ᵀ, 1)
    puts it on the end pose's body axes (a GTSAM BetweenFactor<Pose2>'s tangent space).

    Args:
        pose: (N, 3) odom_T_body.
        cumulative: (N, 3, 3).

    Returns:
        (N, 3, 3); row 0 is zero (no step ends there).
    """
    f = propagation_jacobian(pose)
    q = cumulative[1:] - np.einsum("nij,njk,nlk->nil", f, cumulative[:-1], f)
    out = np.zeros_like(cumulative)
    out[1:] = covariance_world_to_body(q, pose[1:, 2])
    return out


def _rotation_rpy(rpy: FloatArray) -> FloatArray:
    """(N, 3, 3) R = Rz(yaw)·Ry(pitch)·Rx(roll) from (N, 3) (roll, pitch, yaw)."""
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    r = np.empty((rpy.shape[0], 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


def compose_se3_increments(rows: FloatArray) -> FloatArray:
    """Prefix products T_k = ΔT_0·ΔT_1·…·ΔT_k of (N, 6) body-frame increments (x, y, z, r, p, y).

    Vectorised as a parallel prefix scan (log₂N batched matrix products), not a Python loop.

    Returns:
        (N, 4, 4) poses relative to the frame before row 0.
    """
    n = rows.shape[0]
    t = np.zeros((n, 4, 4))
    t[:, :3, :3] = _rotation_rpy(rows[:, 3:6])
    t[:, :3, 3] = rows[:, :3]
    t[:, 3, 3] = 1.0
    shift = 1
    while shift < n:
        t[shift:] = np.matmul(t[:-shift], t[shift:])
        shift *= 2
    return t


def planar_increments(rows: FloatArray) -> FloatArray:
    """(N, 3) planar increments prev_T_curr of (N, 6) relative 6-DoF rows (``odometry_mu.csv``).

    The rows are composed in SE(3), each integrated pose is projected to the plane (x, y, azimuth of the
    body x axis) and consecutive planar poses are differenced in SE(2): never a sum of rows. When every
    row has roll = pitch = 0 the SE(3) composition is planar and the rows' (x, y, yaw) are the exact
    answer, used as they are.
    """
    if not np.any(rows[:, 3:5]):
        return np.stack([rows[:, 0], rows[:, 1], planar_heading(rows[:, 3], rows[:, 4], rows[:, 5])], axis=1)
    t = compose_se3_increments(rows)
    planar = np.stack([t[:, 0, 3], t[:, 1, 3], np.arctan2(t[:, 1, 0], t[:, 0, 0])], axis=1)
    out = np.empty_like(planar)
    out[0] = planar[0]
    out[1:] = between(planar[:-1], planar[1:])
    out[:, 2] = wrap_angle(out[:, 2])
    return out
