"""The odometry error model: 100 Hz integrated odometry from true poses.

For the increment δ_k from row k−1 to row k (true, on the body axes at k−1), the odometry reports

    z_k = δ'_k ⊕ Exp(ξ_k),   ξ_k ~ N(0, Q_k),

where δ'_k carries the systematic errors — a per-session scale error s on the translation, a turn-scale
error s_θ and a gyro bias b_k (a random walk) on the rotation, and slips (bursts of lateral and yaw
motion that did not happen) — and ξ_k is white noise on the right of the increment, hence on the end
pose's body axes, with the anisotropic, correlated Q_k of
:class:`~relocalize.synth.config.OdometryNoiseConfig`. The stated ``step_covariance`` is Q_k: honest
for the white part, blind to the systematic part (as real odometry covariances are). The integrated
poses start at identity in the odometry frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.geometry import between, compose, expmap, wrap_angle
from relocalize.synth.config import OdometryNoiseConfig
from relocalize.types import Odometry

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class OdometryErrors:
    """The per-session systematic error parameters that were drawn (for notes and experiments).

    Attributes:
        scale_bias: fractional translation scale error.
        turn_scale_bias: fractional rotation scale error.
        gyro_bias_rad_s: initial gyro bias.
        slip_count: number of slip events.
    """

    scale_bias: float
    turn_scale_bias: float
    gyro_bias_rad_s: float
    slip_count: int


def step_covariance(increments: FloatArray, config: OdometryNoiseConfig) -> FloatArray:
    """Q_k of each increment, on its end pose's body axes.

    Args:
        increments: (N, 3) body-frame increments (dx, dy, dθ).
        config: noise parameters.

    Returns:
        (N, 3, 3) covariances.
    """
    d = np.asarray(increments, dtype=np.float64)
    dist = np.hypot(d[:, 0], d[:, 1])
    turn = np.abs(d[:, 2])
    s_f = np.sqrt(config.forward_sigma_m_per_sqrt_m**2 * dist + config.floor_sigma_m**2)
    s_l = np.sqrt(config.lateral_sigma_m_per_sqrt_m**2 * dist + config.floor_sigma_m**2)
    s_t = np.sqrt(
        config.heading_sigma_rad_per_sqrt_rad**2 * turn
        + config.heading_sigma_rad_per_sqrt_m**2 * dist
        + config.floor_sigma_rad**2
    )
    q = np.zeros((d.shape[0], 3, 3))
    q[:, 0, 0] = s_f**2
    q[:, 1, 1] = s_l**2
    q[:, 2, 2] = s_t**2
    q[:, 1, 2] = q[:, 2, 1] = config.lateral_heading_correlation * s_l * s_t
    return q


def integrate(increments: FloatArray) -> FloatArray:
    """Poses P_0 = identity, P_k = P_{k−1} ∘ z_k (the row-0 increment is ignored); (N, 3).

    Vectorised: θ_k is a cumulative sum and the positions a cumulative sum of rotated translations.
    """
    z = np.asarray(increments, dtype=np.float64)
    theta = np.concatenate([[0.0], np.cumsum(z[1:, 2])])
    c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
    dx = c * z[1:, 0] - s * z[1:, 1]
    dy = s * z[1:, 0] + c * z[1:, 1]
    out = np.zeros_like(z)
    out[1:, 0] = np.cumsum(dx)
    out[1:, 1] = np.cumsum(dy)
    out[:, 2] = wrap_angle(theta)
    return out


def simulate_odometry(
    true_poses: FloatArray,
    utime: IntArray,
    config: OdometryNoiseConfig,
    rng: np.random.Generator,
    carried: NDArray[np.bool_] | None = None,
    name: str = "odometry_100hz",
) -> tuple[Odometry, OdometryErrors]:
    """Integrated 100 Hz odometry ("absolute", per-step covariance) from the true poses at its rows.

    Args:
        true_poses: (N, 3) world_T_body at the odometry rows.
        utime: (N,) int64 µs of the rows.
        config: error model.
        rng: generator.
        carried: (N,) True for the rows whose true increment the wheels did not see (a teleport: the
            robot was carried); their true increment is replaced by no motion.
        name: stream name.

    Returns:
        The odometry stream and the systematic error parameters drawn.
    """
    p = np.asarray(true_poses, dtype=np.float64)
    t = np.asarray(utime, dtype=np.int64)
    n = p.shape[0]
    delta = np.zeros((n, 3))
    if n > 1:
        delta[1:] = between(p[:-1], p[1:])
    if carried is not None:
        delta[np.asarray(carried, dtype=bool)] = 0.0
    dt = np.concatenate([[0.0], np.diff(t) / 1e6])
    biased = delta.copy()
    errors = OdometryErrors(0.0, 0.0, 0.0, 0)
    if config.systematic:
        biased, errors = _systematic(delta, dt, config, rng)
    q = step_covariance(biased, config)
    q[0] = 0.0
    noisy = biased.copy()
    if config.white:
        chol = np.linalg.cholesky(q[1:])
        xi = np.einsum("nij,nj->ni", chol, rng.standard_normal((n - 1, 3)))
        noisy[1:] = compose(biased[1:], expmap(xi))
    poses = integrate(noisy)
    odo = Odometry(t, poses, "absolute", step_covariance=q, covariance_source="per-step", name=name)
    return odo, errors


def _systematic(
    delta: FloatArray, dt: FloatArray, config: OdometryNoiseConfig, rng: np.random.Generator
) -> tuple[FloatArray, OdometryErrors]:
    n = delta.shape[0]
    scale = float(rng.normal(0.0, config.scale_bias_sigma))
    turn_scale = float(rng.normal(0.0, config.turn_scale_bias_sigma))
    b0 = float(rng.normal(0.0, config.heading_drift_sigma_rad_s))
    walk = rng.standard_normal(n) * config.heading_drift_walk_rad_s_sqrt_s * np.sqrt(dt)
    bias = b0 + np.cumsum(walk)
    out = delta.copy()
    out[:, :2] *= 1.0 + scale
    out[:, 2] = delta[:, 2] * (1.0 + turn_scale) + bias * dt
    duration_s = float(np.sum(dt))
    n_slips = int(rng.poisson(config.slips_per_min * duration_s / 60.0))
    t = np.cumsum(dt)
    moving = np.hypot(delta[:, 0], delta[:, 1]) > 1e-4
    for _ in range(n_slips):
        start = rng.uniform(0.0, max(duration_s, 1e-9))
        length = rng.uniform(*config.slip_duration_s)
        rows = (t >= start) & (t < start + length) & moving
        out[rows, 1] += rng.normal(0.0, config.slip_lateral_m_s) * dt[rows]
        out[rows, 2] += rng.normal(0.0, config.slip_heading_rad_s) * dt[rows]
    return out, OdometryErrors(scale, turn_scale, b0, n_slips)


def window_nees(
    true_poses: FloatArray, odometry_poses: FloatArray, step_cov: FloatArray, starts: IntArray, length: int
) -> FloatArray:
    """NEES of the odometry's relative pose over windows [s, s + length] against the truth.

    The window's covariance is Σ = Σ_k H_k Q_k H_kᵀ, H_k the compose Jacobian of acc_k ∘ rest_k with
    respect to acc_k (the per-step recursion Σ ← J₁ Σ J₁ᵀ + Q unrolled), on the window's end axes; the
    error is Log(true_rel⁻¹ ∘ odometry_rel).

    Args:
        true_poses: (N, 3) true poses at the odometry rows.
        odometry_poses: (N, 3) odometry poses.
        step_cov: (N, 3, 3) per-step covariances.
        starts: (M,) first row of each window.
        length: rows per window.

    Returns:
        (M,) NEES values (3 degrees of freedom).
    """
    from relocalize.geometry import compose_jacobians, logmap

    out = np.empty(len(starts))
    for w, s in enumerate(np.asarray(starts, dtype=np.int64)):
        end = int(s) + length
        ks = np.arange(int(s) + 1, end + 1)
        h, _ = compose_jacobians(
            between(odometry_poses[s], odometry_poses[ks]), between(odometry_poses[ks], odometry_poses[end])
        )
        sigma = np.einsum("kij,kjl,kml->im", h, step_cov[ks], h)
        e = logmap(
            between(between(true_poses[s], true_poses[end]), between(odometry_poses[s], odometry_poses[end]))
        )
        out[w] = float(e @ np.linalg.solve(sigma, e))
    return out
