"""Single-pose SE(2) helpers for the back end's per-frame hot path.

relocalize.geometry is vectorised over leading axes; on one pose at a time its generality costs tens of
microseconds per call, which at 5,000 frames per second is most of the budget. These are the same
formulas for one (3,) pose, with ``math`` and explicit 3×3 matrices, tested equal to relocalize.geometry
(tests/backend/test_scalar.py).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
_TWO_PI = 2.0 * math.pi


def wrap(theta: float) -> float:
    """θ wrapped to (−π, π]."""
    t = math.remainder(theta, _TWO_PI)
    return math.pi if t <= -math.pi else t


def compose(a: FloatArray, b: FloatArray) -> FloatArray:
    """a ∘ b of (3,) poses."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2])])


def adjoint_of_inverse(d: FloatArray) -> FloatArray:
    """Ad(d⁻¹) (3, 3): GTSAM's Jacobian of a ∘ d with respect to a."""
    c, s = math.cos(d[2]), math.sin(d[2])
    ix, iy = -(c * d[0] + s * d[1]), -(-s * d[0] + c * d[1])
    # Ad(p) = [[cθ, −sθ, y], [sθ, cθ, −x], [0, 0, 1]] at p = d⁻¹ (θ = −d_θ).
    return np.array([[c, s, iy], [-s, c, -ix], [0.0, 0.0, 1.0]])


def predict(
    pose: FloatArray, covariance_body: FloatArray, delta: FloatArray, delta_covariance: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """pose ∘ delta and its body-axes covariance J Σ Jᵀ + Σ_δ (J = Ad(δ⁻¹)): the odometry prediction."""
    j = adjoint_of_inverse(delta)
    return compose(pose, delta), j @ covariance_body @ j.T + delta_covariance


def world_to_body(theta: float) -> FloatArray:
    """A = diag(R(θ)ᵀ, 1) (3, 3)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def covariance_body_to_world(covariance: FloatArray, theta: float) -> FloatArray:
    """Aᵀ Σ A for one (3, 3) covariance."""
    a = world_to_body(theta)
    return a.T @ covariance @ a


def covariance_world_to_body(covariance: FloatArray, theta: float) -> FloatArray:
    """A Σ Aᵀ for one (3, 3) covariance."""
    a = world_to_body(theta)
    return a @ covariance @ a.T


def local_coordinates(a: FloatArray, b: FloatArray) -> FloatArray:
    """Log(a⁻¹ ∘ b) for (3,) poses (GTSAM's Pose2 localCoordinates)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    tx, ty = c * dx + s * dy, -s * dx + c * dy
    w = wrap(b[2] - a[2])
    if abs(w) < 1e-10:
        return np.array([tx, ty, w])
    cw, sw = math.cos(w), math.sin(w)
    det = (cw - 1.0) ** 2 + sw * sw
    ux, uy = cw * tx + sw * ty - tx, -sw * tx + cw * ty - ty
    return np.array([w / det * -uy, w / det * ux, w])


def mahalanobis2(e: FloatArray, covariance: FloatArray) -> float:
    """eᵀ Σ⁻¹ e for a (2,) or (3,) e and a symmetric positive definite (2, 2) or (3, 3) Σ."""
    if e.shape[0] == 2:
        (a, b), (_, d) = covariance.tolist()
        x, y = float(e[0]), float(e[1])
        det = a * d - b * b
        return (d * x * x - 2.0 * b * x * y + a * y * y) / det
    (a, b, c), (_, d, f), (_, _, g) = covariance.tolist()
    x, y, z = float(e[0]), float(e[1]), float(e[2])
    # Adjugate of the symmetric matrix [[a, b, c], [b, d, f], [c, f, g]].
    i00, i01, i02 = d * g - f * f, c * f - b * g, b * f - c * d
    i11, i12, i22 = a * g - c * c, b * c - a * f, a * d - b * b
    det = a * i00 + b * i01 + c * i02
    q = i00 * x * x + i11 * y * y + i22 * z * z + 2.0 * (i01 * x * y + i02 * x * z + i12 * y * z)
    return q / det


def determinant(covariance: FloatArray) -> float:
    """det of a (2, 2) or (3, 3) matrix."""
    rows = covariance.tolist()
    if len(rows) == 2:
        return float(rows[0][0] * rows[1][1] - rows[0][1] * rows[1][0])
    (a, b, c), (d, e, f), (g, h, i) = rows
    return float(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g))


def positive_definite_above(covariance: FloatArray, floor: float) -> bool:
    """Whether a (2, 2) or (3, 3) matrix is finite, exactly symmetric and Σ − floor·I is positive
    definite (Sylvester's criterion on the leading minors)."""
    rows = covariance.tolist()
    n = len(rows)
    for i in range(n):
        for j in range(n):
            v = rows[i][j]
            if not math.isfinite(v) or (j > i and v != rows[j][i]):
                return False
    a = rows[0][0] - floor
    if n == 2:
        return a > 0.0 and a * (rows[1][1] - floor) - rows[0][1] ** 2 > 0.0
    d, g = rows[1][1] - floor, rows[2][2] - floor
    b, c, f = rows[0][1], rows[0][2], rows[1][2]
    return (
        a > 0.0
        and a * d - b * b > 0.0
        and a * (d * g - f * f) - b * (b * g - c * f) + c * (b * f - c * d) > 0.0
    )
