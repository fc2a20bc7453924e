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
from collections.abc import Iterator

import gtsam
import numpy as np
from numpy.typing import NDArray

from relocalize.backend import scalar
from relocalize.backend.kernels import KERNELS
from relocalize.errors import DataError
from relocalize.geometry import covariance_world_to_body, is_psd, nearest_psd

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


class MaxMixture:
    """The components of a max-mixture measurement (Olson & Agarwal, RSS 2012) on one pose.

    Component i is a Gaussian mode with weight wᵢ and constant cᵢ = −log wᵢ + ½ log det Σᵢ (without the
    log-det term a wide mode would beat a tight one of equal weight). At a pose x the active component is
    argminᵢ cᵢ + ½‖Lᵢ rᵢ(x)‖² (Lᵢ the mode's whitener, Lᵢᵀ Lᵢ = Σᵢ⁻¹); the whitened residual of dimension
    d + 1 is [Lᵢ rᵢ ; √(2(cᵢ − minⱼ cⱼ))] with Jacobian [Lᵢ Hᵢ ; 0], so that half its squared norm is the
    active component's negative log-likelihood above the best constant. A full-pose mode's residual is
    Logmap(meanᵢ⁻¹ ∘ x), its world-axes covariance rotated into the mode's own axes (as
    :func:`pose_prior_factor`); a position-only mode's is t − t_meanᵢ in world axes (as
    :func:`position_prior_factor`). The optional null component (index −1) has residual [0 ; √(2 c₀')]
    and a zero Jacobian: with c₀' = ½ χ²_d(p) it wins over the best-constant mode exactly where that
    mode's squared Mahalanobis distance passes the χ² quantile, so no mode drags the pose arbitrarily far.

    Args:
        pose: (K, 3) the modes' means, world_T_body; θ NaN for position-only modes (all or none).
        covariance_world: (K, 3, 3) checked world-axes covariances (the 2×2 block for position-only).
        weight: (K,) in (0, 1].
        null_half_chi2: ½ χ²_d(gate probability), or None for no null component (ungated).
    """

    def __init__(
        self,
        pose: FloatArray,
        covariance_world: FloatArray,
        weight: FloatArray,
        null_half_chi2: float | None,
    ) -> None:
        self.full = bool(math.isfinite(float(pose[0, 2])))
        self.dim = d = 3 if self.full else 2
        #: (K, 3) the modes' means (θ NaN for position-only modes).
        self.pose = np.array(pose, dtype=np.float64).reshape(-1, 3)
        self.positions = np.ascontiguousarray(self.pose[:, :2])
        cov = np.asarray(covariance_world, dtype=np.float64).reshape(-1, 3, 3)
        # each covariance in its mode's own axes (position-only modes: the world-axes 2×2 block)
        cov = covariance_world_to_body(cov, self.pose[:, 2]) if self.full else np.array(cov[:, :2, :2])
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        chol = np.linalg.cholesky(cov)
        #: (K, d, d) the modes' covariances on their own axes (world axes for position-only modes).
        self.covariances = cov
        #: (K, d, d) whiteners Lᵢ; Lᵢ rᵢ is the mode's whitened residual.
        self.whiteners = np.linalg.inv(chol)
        half_log_det = np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)  # ½ log det Σᵢ
        c_ = half_log_det - np.log(np.asarray(weight, dtype=np.float64))
        #: (K,) cᵢ − minⱼ cⱼ ≥ 0; ``best`` the mode of the smallest constant.
        self.best = int(np.argmin(c_))
        self.constants = c_ - c_[self.best]
        self.offsets = np.sqrt(2.0 * self.constants)
        self.null_half_chi2 = null_half_chi2
        self._null_residual = np.zeros(d + 1)
        if null_half_chi2 is not None:
            self._null_residual[-1] = math.sqrt(2.0 * null_half_chi2)
        self._means: list[gtsam.Pose2] | None = None

    @property
    def means(self) -> list[gtsam.Pose2]:
        """The full-pose modes' means as ``gtsam.Pose2`` (empty for position-only modes)."""
        if self._means is None:
            self._means = [pose2(p) for p in self.pose] if self.full else []
        return self._means

    def __len__(self) -> int:
        return len(self.constants)

    def _mode_residual(self, i: int, x: gtsam.Pose2) -> FloatArray:
        if self.full:
            e = np.asarray(self.means[i].localCoordinates(x), dtype=np.float64)
        else:
            e = np.array([x.x() - self.positions[i, 0], x.y() - self.positions[i, 1]])
        return np.asarray(self.whiteners[i] @ e)

    def _mode_residual_at(self, i: int, x: FloatArray) -> FloatArray:
        """:meth:`_mode_residual` at a (3,) pose array, with the scalar SE(2) formulas."""
        if self.full:
            e = scalar.local_coordinates(self.pose[i], x)
        else:
            e = np.array([x[0] - self.positions[i, 0], x[1] - self.positions[i, 1]])
        return np.asarray(self.whiteners[i] @ e)

    def _select(self, residuals: Iterator[FloatArray]) -> tuple[int, FloatArray]:
        """The component of least cost given each mode's whitened residual, in mode order; −1 and zeros
        where the null component's constant is smaller."""
        best_i, best_cost, best_w = -1, math.inf, np.zeros(self.dim)
        for i, w in enumerate(residuals):
            cost = float(self.constants[i]) + 0.5 * float(w @ w)
            if cost < best_cost:
                best_i, best_cost, best_w = i, cost, w
        if self.null_half_chi2 is not None and self.null_half_chi2 < best_cost:
            return -1, np.zeros(self.dim)
        return best_i, best_w

    def active_at(self, x: FloatArray) -> tuple[int, FloatArray]:
        """:meth:`active` at a (3,) pose array, with the scalar SE(2) formulas (the per-frame path)."""
        return self._select(self._mode_residual_at(i, x) for i in range(len(self.constants)))

    def active(self, x: gtsam.Pose2) -> tuple[int, FloatArray]:
        """(active component, its whitened (d,) mode residual) at x; −1 and zeros for the null."""
        return self._select(self._mode_residual(i, x) for i in range(len(self.constants)))

    def residual(self, x: gtsam.Pose2, with_jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """The whitened (d + 1,) residual at x and, when asked, its (d + 1, 3) Jacobian with respect to
        a right perturbation of x (x ∘ Exp(ξ))."""
        i, w = self.active(x)
        if i < 0:
            return self._null_residual, np.zeros((self.dim + 1, 3)) if with_jacobian else None
        out = np.empty(self.dim + 1)
        out[: self.dim] = w
        out[self.dim] = self.offsets[i]
        if not with_jacobian:
            return out, None
        jac = np.zeros((self.dim + 1, 3))
        if self.full:
            h = np.asarray(gtsam.Pose2.LogmapDerivative(self.means[i].between(x)), dtype=np.float64)
        else:
            c, s = math.cos(x.theta()), math.sin(x.theta())
            h = np.array([[c, -s, 0.0], [s, c, 0.0]])
        jac[: self.dim] = self.whiteners[i] @ h
        return out, jac


def max_mixture_factor(
    key: int, mixture: MaxMixture, kernel: gtsam.noiseModel.mEstimator.Base | None
) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` on ``key`` evaluating ``mixture`` (:class:`MaxMixture`), with a unit
    noise model of dimension d + 1, wrapped in ``kernel`` (which then sees the whole whitened residual:
    a less probable mode, whose constant adds to it, pulls less)."""

    def error(_: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[FloatArray] | None) -> FloatArray:
        residual, jac = mixture.residual(values.atPose2(key), jacobians is not None)
        if jacobians is not None and jac is not None:
            jacobians[0] = jac
        return residual

    noise = robust(gtsam.noiseModel.Unit.Create(mixture.dim + 1), kernel)
    return gtsam.CustomFactor(noise, [key], error)
