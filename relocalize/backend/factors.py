"""Noise models and factors of the back end, with the covariance-frame conventions in one place.

Conventions (docs/conventions.md):

- a measurement covariance arrives in **world axes**; a ``gtsam.Pose2`` prior's noise lives in the tangent
  space of the measured pose, on its own axes, so it is rotated there: Σ_body = A Σ_world Aᵀ with
  A = diag(R(θ_meas)ᵀ, 1) (:func:`relocalize.geometry.covariance_world_to_body`);
- a position-only measurement becomes a ``gtsam.PoseTranslationPrior2D``, whose error t − t_meas is in
  world axes: its 2×2 noise is used as it is, unrotated;
- a between factor's covariance arrives on the end pose's axes (from the accumulator) and is used as is.

Every covariance is checked (finite, symmetric, positive semi-definite) before it becomes a noise model;
its eigenvalues are floored at a small variance so that a PSD-but-singular matrix still gives a valid
Gaussian. Violations raise :class:`~relocalize.errors.DataError` naming the frame and utime.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.kernels import KERNELS
from relocalize.errors import DataError
from relocalize.geometry import is_psd, nearest_psd

FloatArray = NDArray[np.float64]


def _where(frame: int | None, utime: int | None) -> str:
    parts = []
    if frame is not None:
        parts.append(f"frame {frame}")
    if utime is not None:
        parts.append(f"utime {utime}")
    return f" at {', '.join(parts)}" if parts else ""


def checked_covariance(
    covariance: FloatArray,
    what: str,
    *,
    min_variance: float,
    frame: int | None = None,
    utime: int | None = None,
) -> FloatArray:
    """A covariance made safe for a GTSAM noise model, or a clear error.

    Args:
        covariance: (d, d) covariance, any units.
        what: what it is, for the message ("odometry", "measurement", "initial prior").
        min_variance: eigenvalues are floored at this value (units²).
        frame, utime: where it belongs, for the message.

    Returns:
        (d, d) symmetric positive definite covariance.

    Raises:
        DataError: the matrix is not finite or not symmetric positive semi-definite.
    """
    c = np.asarray(covariance, dtype=np.float64)
    # Fast path (every frame): finite, symmetric, and Σ − floor·I positive definite, i.e. every
    # eigenvalue above the floor; the matrix is then used as it is.
    if c.shape in ((2, 2), (3, 3)) and scalar.positive_definite_above(c, min_variance):
        return c
    if not np.all(np.isfinite(c)):
        raise DataError(f"{what} covariance{_where(frame, utime)} is not finite: {c.tolist()}")
    if not bool(is_psd(c, tol=1e-8)):
        raise DataError(
            f"{what} covariance{_where(frame, utime)} is not symmetric positive semi-definite: {c.tolist()}"
        )
    w = np.linalg.eigvalsh(0.5 * (c + c.T))
    if w[0] >= min_variance:
        return 0.5 * (c + c.T)
    return nearest_psd(c, floor=min_variance)


def checked_pose(pose: FloatArray, what: str, *, frame: int | None = None, utime: int | None = None) -> None:
    """Raise :class:`DataError` if a pose (or position) has a non-finite entry."""
    values = np.asarray(pose, dtype=np.float64).tolist()
    if not all(math.isfinite(v) for v in values):
        raise DataError(f"{what}{_where(frame, utime)} is not finite: {values}")


def gaussian(covariance: FloatArray) -> gtsam.noiseModel.Base:
    """A full Gaussian noise model from an already checked covariance."""
    return gtsam.noiseModel.Gaussian.Covariance(np.ascontiguousarray(covariance))


def make_kernel(kernel: str, threshold: float) -> gtsam.noiseModel.mEstimator.Base | None:
    """The m-estimator ``kernel`` with tuning constant ``threshold`` (whitened units); None for "none"."""
    m = gtsam.noiseModel.mEstimator
    if kernel == "none":
        return None
    if threshold <= 0 or not np.isfinite(threshold):
        raise DataError(f"kernel threshold must be positive and finite, got {threshold}")
    if kernel == "huber":
        return m.Huber.Create(threshold)
    if kernel == "cauchy":
        return m.Cauchy.Create(threshold)
    if kernel == "geman-mcclure":
        return m.GemanMcClure.Create(threshold)
    if kernel == "dcs":
        return m.DCS.Create(threshold)
    raise DataError(f"unknown robust kernel {kernel!r}; expected one of {KERNELS}")


def kernel_weight(kernel: gtsam.noiseModel.mEstimator.Base | None, distance: float) -> float:
    """The weight the kernel gives a residual of Mahalanobis norm ``distance`` (1 without a kernel)."""
    if kernel is None:
        return 1.0
    return float(kernel.weight(float(distance)))  # type: ignore[attr-defined]


def robust(
    base: gtsam.noiseModel.Base, kernel: gtsam.noiseModel.mEstimator.Base | None
) -> gtsam.noiseModel.Base:
    """``base`` wrapped in ``kernel`` (or ``base`` itself without one)."""
    if kernel is None:
        return base
    return gtsam.noiseModel.Robust.Create(kernel, base)


def between_factor(
    key_from: int, key_to: int, delta: FloatArray, covariance_end: FloatArray
) -> gtsam.BetweenFactorPose2:
    """A between factor from a relative pose (3,) and its checked covariance on the end pose's axes."""
    return gtsam.BetweenFactorPose2(
        key_from,
        key_to,
        gtsam.Pose2(float(delta[0]), float(delta[1]), float(delta[2])),
        gaussian(covariance_end),
    )


def pose_prior_factor(
    key: int,
    pose: FloatArray,
    covariance_world: FloatArray,
    kernel: gtsam.noiseModel.mEstimator.Base | None,
) -> gtsam.PriorFactorPose2:
    """A full-pose prior: the world-axes (3, 3) covariance rotated into the measured pose's axes."""
    body = scalar.covariance_world_to_body(covariance_world, float(pose[2]))
    noise = robust(gaussian(0.5 * (body + body.T)), kernel)
    return gtsam.PriorFactorPose2(key, gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2])), noise)


def position_prior_factor(
    key: int,
    position: FloatArray,
    covariance_world_xy: FloatArray,
    kernel: gtsam.noiseModel.mEstimator.Base | None,
) -> gtsam.PoseTranslationPrior2D:
    """A position-only prior; its error t − t_meas is in world axes, so the (2, 2) noise is not rotated."""
    noise = robust(gaussian(covariance_world_xy), kernel)
    return gtsam.PoseTranslationPrior2D(key, np.array([float(position[0]), float(position[1])]), noise)


def pose2(p: FloatArray) -> gtsam.Pose2:
    """(3,) array → ``gtsam.Pose2``."""
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def pose_array(p: gtsam.Pose2) -> FloatArray:
    """``gtsam.Pose2`` → (3,) array (x, y, θ)."""
    return np.array([p.x(), p.y(), p.theta()], dtype=np.float64)
