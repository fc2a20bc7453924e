"""Vectorised SE(2) maths on (x, y, θ) arrays, with GTSAM's Pose2 conventions.

Every function takes arrays of shape (..., 3) for poses (metres, metres, radians) and (..., 3, 3) for
Jacobians and covariances, broadcasting over leading axes. θ is wrapped to (−π, π].

Tangent-space conventions match ``gtsam.Pose2``: perturbations are on the right, x ⊕ Exp(ξ), so a
covariance of a pose lives on that pose's own (body) axes, in the order (x, y, θ). Jacobians are the
ones GTSAM returns from ``compose``, ``between`` and ``inverse``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_SMALL_ANGLE = 1e-10


def wrap_angle(theta: ArrayLike) -> FloatArray:
    """Wrap angles (rad) to (−π, π]."""
    t = np.asarray(theta, dtype=np.float64)
    wrapped = np.mod(t + np.pi, 2.0 * np.pi) - np.pi
    # np.mod maps +π to −π; the convention is (−π, π].
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


def _as_pose(p: ArrayLike) -> FloatArray:
    a = np.asarray(p, dtype=np.float64)
    if a.shape[-1] != 3:
        raise ValueError(f"expected poses of shape (..., 3), got {a.shape}")
    return a


def rotation_matrix(theta: ArrayLike) -> FloatArray:
    """R(θ) of shape (..., 2, 2)."""
    t = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(t), np.sin(t)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a ∘ b: the pose b, given in a's frame, expressed in a's parent frame."""
    a_, b_ = _as_pose(a), _as_pose(b)
    c, s = np.cos(a_[..., 2]), np.sin(a_[..., 2])
    x = a_[..., 0] + c * b_[..., 0] - s * b_[..., 1]
    y = a_[..., 1] + s * b_[..., 0] + c * b_[..., 1]
    return np.stack([x, y, wrap_angle(a_[..., 2] + b_[..., 2])], -1)


def inverse(p: ArrayLike) -> FloatArray:
    """p⁻¹."""
    p_ = _as_pose(p)
    c, s = np.cos(p_[..., 2]), np.sin(p_[..., 2])
    x = -(c * p_[..., 0] + s * p_[..., 1])
    y = -(-s * p_[..., 0] + c * p_[..., 1])
    return np.stack([x, y, wrap_angle(-p_[..., 2])], -1)


def between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a⁻¹ ∘ b: the pose b expressed in a's frame."""
    return compose(inverse(a), b)


def adjoint(p: ArrayLike) -> FloatArray:
    """Adjoint map Ad(p) of shape (..., 3, 3), as ``gtsam.Pose2.AdjointMap``."""
    p_ = _as_pose(p)
    c, s = np.cos(p_[..., 2]), np.sin(p_[..., 2])
    out = np.zeros((*p_.shape[:-1], 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 0, 2] = p_[..., 1]
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 1, 2] = -p_[..., 0]
    out[..., 2, 2] = 1.0
    return out


def compose_jacobians(a: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Jacobians (H_a, H_b) of a ∘ b on right-perturbation tangent spaces (GTSAM's)."""
    b_ = _as_pose(b)
    h_a = adjoint(inverse(b_))
    h_b = np.broadcast_to(np.eye(3), h_a.shape).copy()
    return h_a, h_b


def between_jacobians(a: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Jacobians (H_a, H_b) of a⁻¹ ∘ b (GTSAM's ``Pose2.between``)."""
    d = between(a, b)
    h_a = -adjoint(inverse(d))
    h_b = np.broadcast_to(np.eye(3), h_a.shape).copy()
    return h_a, h_b


def inverse_jacobian(p: ArrayLike) -> FloatArray:
    """Jacobian of p⁻¹ with respect to p (GTSAM's ``Pose2.inverse``): −Ad(p)."""
    return -adjoint(p)


def expmap(xi: ArrayLike) -> FloatArray:
    """Exp: tangent vector (vx, vy, ω) → pose, as ``gtsam.Pose2.Expmap``."""
    v = _as_pose(xi)
    w = v[..., 2]
    small = np.abs(w) < _SMALL_ANGLE
    w_safe = np.where(small, 1.0, w)
    c, s = np.cos(w), np.sin(w)
    # v_ortho = R(π/2) v; t = (v_ortho − R(w) v_ortho) / w
    ox, oy = -v[..., 1], v[..., 0]
    tx = (ox - (c * ox - s * oy)) / w_safe
    ty = (oy - (s * ox + c * oy)) / w_safe
    tx = np.where(small, v[..., 0], tx)
    ty = np.where(small, v[..., 1], ty)
    return np.stack([tx, ty, wrap_angle(w)], -1)


def logmap(p: ArrayLike) -> FloatArray:
    """Log: pose → tangent vector (vx, vy, ω), as ``gtsam.Pose2.Logmap``."""
    p_ = _as_pose(p)
    w = wrap_angle(p_[..., 2])
    small = np.abs(w) < _SMALL_ANGLE
    c_1 = np.cos(w) - 1.0
    s = np.sin(w)
    det = np.where(small, 1.0, c_1 * c_1 + s * s)
    tx, ty = p_[..., 0], p_[..., 1]
    # R.unrotate(t) − t, then rotate by π/2
    ux = np.cos(w) * tx + s * ty - tx
    uy = -s * tx + np.cos(w) * ty - ty
    px, py = -uy, ux
    vx = np.where(small, tx, w / det * px)
    vy = np.where(small, ty, w / det * py)
    return np.stack([vx, vy, w], -1)


def local_coordinates(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Log(a⁻¹ ∘ b): the tangent vector at a that reaches b (GTSAM's ``localCoordinates``)."""
    return logmap(between(a, b))


def retract(a: ArrayLike, xi: ArrayLike) -> FloatArray:
    """a ∘ Exp(ξ)."""
    return compose(a, expmap(xi))


def interpolate_linear(a: ArrayLike, b: ArrayLike, s: ArrayLike) -> FloatArray:
    """Linear position and shortest-arc heading between a and b at fraction s ∈ [0, 1]."""
    a_, b_ = _as_pose(a), _as_pose(b)
    s_ = np.asarray(s, dtype=np.float64)[..., None]
    xy = a_[..., :2] + s_ * (b_[..., :2] - a_[..., :2])
    dtheta = wrap_angle(b_[..., 2] - a_[..., 2])
    theta = wrap_angle(a_[..., 2] + s_[..., 0] * dtheta)
    return np.concatenate([xy, theta[..., None]], -1)


def interpolate_se2(a: ArrayLike, b: ArrayLike, s: ArrayLike) -> FloatArray:
    """Geodesic interpolation a ∘ Exp(s · Log(a⁻¹ ∘ b)) at fraction s ∈ [0, 1]."""
    s_ = np.asarray(s, dtype=np.float64)[..., None]
    return retract(a, s_ * local_coordinates(a, b))


def world_to_body_matrix(theta: ArrayLike) -> FloatArray:
    """A = diag(R(θ)ᵀ, 1), of shape (..., 3, 3): maps a world-axes tangent vector to body axes."""
    t = np.asarray(theta, dtype=np.float64)
    out = np.zeros((*t.shape, 3, 3))
    r = rotation_matrix(t)
    out[..., :2, :2] = np.swapaxes(r, -1, -2)
    out[..., 2, 2] = 1.0
    return out


def covariance_world_to_body(covariance: ArrayLike, theta: ArrayLike) -> FloatArray:
    """Σ_body = A Σ_world Aᵀ with A = diag(R(θ)ᵀ, 1): the cross terms with θ rotate too."""
    a = world_to_body_matrix(theta)
    cov = np.asarray(covariance, dtype=np.float64)
    return np.einsum("...ij,...jk,...lk->...il", a, cov, a)


def covariance_body_to_world(covariance: ArrayLike, theta: ArrayLike) -> FloatArray:
    """Σ_world = Aᵀ Σ_body A, the inverse of :func:`covariance_world_to_body`."""
    a = world_to_body_matrix(theta)
    cov = np.asarray(covariance, dtype=np.float64)
    return np.einsum("...ji,...jk,...kl->...il", a, cov, a)


def yaw_from_rpy(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """Planar heading of R = Rz(yaw)·Ry(pitch)·Rx(roll): the azimuth of the body x axis.

    Equals ``yaw`` (wrapped) for |pitch| < π/2; roll does not move the body x axis.
    """
    p = np.asarray(pitch, dtype=np.float64)
    y = np.asarray(yaw, dtype=np.float64)
    _ = np.asarray(roll, dtype=np.float64)
    return np.asarray(np.arctan2(np.sin(y) * np.cos(p), np.cos(y) * np.cos(p)), dtype=np.float64)


def yaw_from_quaternion(qx: ArrayLike, qy: ArrayLike, qz: ArrayLike, qw: ArrayLike) -> FloatArray:
    """Planar heading (azimuth of the body x axis) of a Hamilton unit quaternion."""
    x, y, z, w = (np.asarray(q, dtype=np.float64) for q in (qx, qy, qz, qw))
    return np.asarray(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)), dtype=np.float64)


def quaternion_from_yaw(theta: ArrayLike) -> FloatArray:
    """Quaternion (qx, qy, qz, qw) of a rotation by θ about the frame's z axis; shape (..., 4)."""
    t = np.asarray(theta, dtype=np.float64)
    z = np.zeros_like(t)
    return np.stack([z, z, np.sin(t / 2.0), np.cos(t / 2.0)], -1)


def symmetrize(covariance: ArrayLike) -> FloatArray:
    """(Σ + Σᵀ) / 2."""
    c = np.asarray(covariance, dtype=np.float64)
    return 0.5 * (c + np.swapaxes(c, -1, -2))


def nearest_psd(covariance: ArrayLike, floor: float = 0.0) -> FloatArray:
    """Project symmetric matrices onto the PSD cone, eigenvalues floored at ``floor``."""
    c = symmetrize(covariance)
    w, v = np.linalg.eigh(c)
    w = np.maximum(w, floor)
    return np.einsum("...ij,...j,...kj->...ik", v, w, v)


def is_psd(covariance: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
    """Whether each matrix is symmetric positive semi-definite (relative tolerance ``tol``)."""
    c = np.asarray(covariance, dtype=np.float64)
    if not np.all(np.isfinite(c)):
        finite = np.all(np.isfinite(c), axis=(-1, -2))
    else:
        finite = np.ones(c.shape[:-2], dtype=bool)
    c = np.where(np.isfinite(c), c, 0.0)
    scale = np.maximum(np.max(np.abs(c), axis=(-1, -2)), 1e-300)
    sym = np.max(np.abs(c - np.swapaxes(c, -1, -2)), axis=(-1, -2)) <= tol * scale
    w = np.linalg.eigvalsh(symmetrize(c))
    psd = w[..., 0] >= -tol * scale
    return np.asarray(finite & sym & psd)
