"""Umeyama alignment (positions only, as evo), planar SE(2) with m = 2, and handedness checks.

evo aligns in 3-D (``traj.align`` → ``geometry.umeyama_alignment`` with m = 3). On planar data (z = 0
everywhere) its cross-covariance has a zero third row and column, and when the best planar fit is a
proper rotation its result is diag(R₂, 1) with the same R₂ and translation as the planar Umeyama here: the
two give identical APE. When the estimate is the **mirror image** of the reference (one of them in a
left-handed frame, e.g. y → −y, NED vs ENU mixed up), the best planar fit is a reflection. A proper
planar rotation cannot produce it, so the planar alignment here leaves a large error and reports
``reflection_detected``; evo's 3-D alignment instead finds the proper 3-D rotation diag(M₂, −1) — a 180°
flip about an in-plane axis — which maps the mirrored positions exactly onto the reference and hides the
mistake. :func:`is_plane_flip` recognises such an alignment when comparing against evo.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from relocalize import geometry
from relocalize.errors import DataError
from relocalize.types import FloatArray

logger = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class UmeyamaResult:
    """y ≈ c · R · x + t.

    Attributes:
        rotation: (m, m) proper rotation.
        translation: (m,).
        scale: c (1 unless scale was estimated).
        reflection: the best fit was a reflection (det U · det V < 0 with full rank): a proper rotation
            cannot align the two point sets; they are mirror images of each other.
    """

    rotation: FloatArray
    translation: FloatArray
    scale: float
    reflection: bool


def umeyama(x: FloatArray, y: FloatArray, *, with_scale: bool = False) -> UmeyamaResult:
    """Least-squares similarity (or rigid) transform mapping points ``x`` onto ``y`` (Umeyama 1991).

    Same formulas as ``evo.core.geometry.umeyama_alignment``: means, σx² = mean ‖x − μx‖²,
    Σxy = mean (y − μy)(x − μx)ᵀ = U D Vᵀ, S = I except S[m−1, m−1] = −1 when det U · det V < 0,
    R = U S Vᵀ, c = tr(D S) / σx², t = μy − c R μx.

    Args:
        x: (m, n) source points (estimate positions), one column per point.
        y: (m, n) target points (reference positions).
        with_scale: estimate c as well.

    Raises:
        DataError: shapes differ, or fewer than m − 1 singular values exceed machine epsilon (evo's
            "degenerate covariance rank").
    """
    if x.shape != y.shape or x.ndim != 2:
        raise DataError(f"umeyama: x and y must both be (m, n), got {x.shape} and {y.shape}")
    m, n = x.shape
    mean_x, mean_y = x.mean(axis=1), y.mean(axis=1)
    sigma_x = float(np.mean(np.sum((x - mean_x[:, None]) ** 2, axis=0)))
    cov_xy = (y - mean_y[:, None]) @ (x - mean_x[:, None]).T / n
    u, d, vt = np.linalg.svd(cov_xy)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise DataError(f"umeyama: degenerate covariance rank of {n} points; cannot align")
    s = np.eye(m)
    improper = np.linalg.det(u) * np.linalg.det(vt) < 0.0
    if improper:
        s[m - 1, m - 1] = -1.0
    rotation = u @ s @ vt
    scale = float(np.trace(np.diag(d) @ s) / sigma_x) if with_scale else 1.0
    translation = mean_y - scale * rotation @ mean_x
    full_rank = d[-1] > 1e-9 * max(d[0], np.finfo(np.float64).tiny)
    return UmeyamaResult(rotation, translation, scale, bool(improper and full_rank))


@dataclass(frozen=True)
class Alignment:
    """The planar transform applied to an estimate: est ← (R(rotation_rad), translation) ∘ est.

    Attributes:
        method: ``"none"`` or ``"se2"``.
        rotation_rad: rotation angle of the alignment.
        translation_m: (tx, ty).
        reflection_detected: the estimate is a mirror image of the reference (see module docstring).
        n_points: poses used.
    """

    method: str
    rotation_rad: float
    translation_m: tuple[float, float]
    reflection_detected: bool
    n_points: int

    def as_dict(self) -> dict[str, object]:
        return {
            "method": self.method,
            "rotation_deg": float(np.degrees(self.rotation_rad)),
            "translation_m": list(self.translation_m),
            "reflection_detected": self.reflection_detected,
            "n_points": self.n_points,
        }


def align_se2(est_pose: FloatArray, ref_pose: FloatArray) -> tuple[FloatArray, Alignment]:
    """Planar Umeyama (m = 2, no scale) of associated poses; returns the aligned estimate.

    Args:
        est_pose: (n, 3) estimate poses (x, y, θ).
        ref_pose: (n, 3) associated reference poses.

    Returns:
        (n, 3) aligned estimate (new array) and the alignment.
    """
    res = umeyama(est_pose[:, :2].T, ref_pose[:, :2].T)
    angle = float(np.arctan2(res.rotation[1, 0], res.rotation[0, 0]))
    if res.reflection:
        logger.warning(
            "the estimate is a mirror image of the reference (the best planar fit is a reflection): "
            "check the frame handedness (NED vs ENU, y → −y)"
        )
    transform = np.array([res.translation[0], res.translation[1], angle])
    aligned = geometry.compose(transform, est_pose)
    info = Alignment(
        "se2",
        angle,
        (float(res.translation[0]), float(res.translation[1])),
        res.reflection,
        est_pose.shape[0],
    )
    return aligned, info


def no_alignment(n_points: int) -> Alignment:
    """The identity, as an :class:`Alignment` record."""
    return Alignment("none", 0.0, (0.0, 0.0), False, n_points)


def is_plane_flip(rotation: FloatArray, *, tol: float = 1e-6) -> bool:
    """Whether a 3-D alignment rotation turns the x–y plane upside down (R[2, 2] ≈ −1).

    That is what evo's SE(3) Umeyama returns for a mirrored planar estimate: a 180° rotation about an
    in-plane axis, which mirrors in-plane coordinates and so "fixes" a handedness error.

    Args:
        rotation: (3, 3) rotation matrix, e.g. the ``r_a`` that ``PoseTrajectory3D.align`` returns.
        tol: tolerance on R[2, 2] + 1.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3):
        raise DataError(f"is_plane_flip: expected a (3, 3) rotation, got {r.shape}")
    return bool(r[2, 2] < -1.0 + tol)
