"""Synthetic chains for back-end tests: a turning trajectory, noisy odometry and noisy measurements.

Noise is drawn exactly as the back end models it: odometry Δ_meas = Δ ⊕ Exp(ξ), ξ ~ N(0, Σ_end) on the
end pose's axes; full-pose measurements truth = m ⊕ Exp(A ν), ν ~ N(0, Σ_world)
in world axes rotated onto the measured pose's axes (A = diag(R(θ_m)ᵀ, 1)); position-only ones
m = t + ν, ν ~ N(0, Σ_world).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.geometry import between, compose, expmap, rotation_matrix, world_to_body_matrix, wrap_angle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Chain:
    utime: NDArray[np.int64]
    truth: FloatArray  # (N, 3)
    delta: FloatArray  # (N, 3), row 0 unused
    delta_covariance: FloatArray  # (N, 3, 3) end axes
    measurement: FloatArray  # (N, 3), θ NaN when position-only
    measurement_covariance: FloatArray  # (N, 3, 3) world axes


def turning_truth(n: int, rng: np.random.Generator, step_m: float = 1.0) -> FloatArray:
    """A path with large turns: heading sweeps through every direction several times."""
    omega = 0.35 * np.sin(np.arange(n) / 7.0) + 0.15 + 0.05 * rng.standard_normal(n)
    poses = np.zeros((n, 3))
    for k in range(1, n):
        poses[k] = compose(poses[k - 1], np.array([step_m, 0.0, omega[k]]))
    return poses


def anisotropic_covariances(n: int, rng: np.random.Generator, full: bool = True) -> FloatArray:
    """World-axes covariances with strong anisotropy, random orientation and θ cross terms."""
    out = np.zeros((n, 3, 3))
    for k in range(n):
        r = rotation_matrix(rng.uniform(-np.pi, np.pi))
        xy = r @ np.diag([4.0**2, 0.3**2]) @ r.T
        out[k, :2, :2] = xy
        if full:
            # θ = wᵀ(x, y) + independent part: PSD by construction, with sizeable θ cross terms.
            w = np.array([0.008, -0.01])
            out[k, :2, 2] = out[k, 2, :2] = xy @ w
            out[k, 2, 2] = w @ xy @ w + 0.04**2
        else:
            out[k, 2, :] = np.nan
            out[k, :, 2] = np.nan
    return out


def make_chain(
    n: int,
    seed: int,
    *,
    position_only: bool = False,
    odometry_sigmas: tuple[float, float, float] = (0.05, 0.02, 0.01),
) -> Chain:
    rng = np.random.default_rng(seed)
    truth = turning_truth(n, rng)
    delta_true = np.zeros((n, 3))
    delta_true[1:] = between(truth[:-1], truth[1:])
    q = np.diag(np.square(odometry_sigmas))
    delta_cov = np.broadcast_to(q, (n, 3, 3)).copy()
    xi = rng.multivariate_normal(np.zeros(3), q, size=n)
    delta = compose(delta_true, expmap(xi))
    cov = anisotropic_covariances(n, rng, full=not position_only)
    meas = truth.copy()
    for k in range(n):
        if position_only:
            meas[k, :2] += rng.multivariate_normal(np.zeros(2), cov[k, :2, :2])
        else:
            # Exactly the Pose2 prior's model: truth = m ⊕ Exp(ξ_body), ξ_body = A(θ_m) ξ_world.
            xi_world = rng.multivariate_normal(np.zeros(3), cov[k])
            theta_m = truth[k, 2] - xi_world[2]
            xi_body = world_to_body_matrix(theta_m) @ xi_world
            meas[k] = compose(truth[k], expmap(-xi_body))
    if position_only:
        meas[:, 2] = np.nan
    utime = (1_000_000 + 200_000 * np.arange(n)).astype(np.int64)
    return Chain(utime, truth, delta, delta_cov, meas, cov)


def pose_errors(truth: FloatArray, estimate: FloatArray) -> FloatArray:
    """(N, 3) world-axes errors truth − estimate, heading wrapped."""
    e = truth - estimate
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def nees(truth: FloatArray, estimate: FloatArray, covariance_world: FloatArray, dims: int = 3) -> FloatArray:
    """(N,) normalised estimation error squared over the first ``dims`` components."""
    e = pose_errors(truth, estimate)[:, :dims]
    c = covariance_world[:, :dims, :dims]
    return np.einsum("ni,ni->n", e, np.linalg.solve(c, e[..., None])[..., 0])
