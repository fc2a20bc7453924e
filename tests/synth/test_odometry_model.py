"""Odometry error model: stated per-step covariances are honest for white noise; drift follows the bias."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from relocalize.geometry import between, compose_jacobians, logmap, wrap_angle
from relocalize.synth.config import OdometryNoiseConfig, RouteConfig, white_odometry
from relocalize.synth.odometry_model import simulate_odometry
from relocalize.synth.routes import drive

# Large, anisotropic, correlated noise so that a wrong covariance rotation shows in the NEES.
NOISY = white_odometry(
    OdometryNoiseConfig(
        forward_sigma_m_per_sqrt_m=0.15,
        lateral_sigma_m_per_sqrt_m=0.04,
        heading_sigma_rad_per_sqrt_rad=0.08,
        heading_sigma_rad_per_sqrt_m=0.03,
        lateral_heading_correlation=0.7,
    )
)
WINDOW = 400  # 4 s at 100 Hz
SEEDS = 30


def _trajectory() -> tuple[np.ndarray, np.ndarray]:
    """A drive around a square with turns in place and smooth turns (100 Hz), and its utimes."""
    wps = np.array([[20.0, 0.0], [20.0, 20.0], [0.0, 20.0], [0.0, 0.0], [15.0, 2.0], [18.0, 15.0]])
    cfg = RouteConfig(stops_per_min=0.0)
    poses = drive(wps, np.array([0.0, 0.0, 0.3]), 80.0, cfg, np.random.default_rng(0))
    utime = 1_000_000 + np.arange(poses.shape[0], dtype=np.int64) * 10_000
    return poses, utime


def _window_nees(
    truth: np.ndarray, odo_pose: np.ndarray, q: np.ndarray, start: int, rotate_wrong: bool
) -> float:
    """NEES of the odometry relative pose over [start, start + WINDOW] against the truth.

    The accumulated covariance is Σ = Σ_k H_k Q_k H_kᵀ with H_k the Jacobian of the composition
    (P_k⁻¹P_start)⁻¹… i.e. of acc_k ∘ rest_k with respect to acc_k, rest_k = z_{k+1} ∘ … ∘ z_end: the
    product of the per-step compose Jacobians J₁ of Σ ← J₁ Σ J₁ᵀ + Q, unrolled.
    """
    end = start + WINDOW
    ks = np.arange(start + 1, end + 1)
    rest = between(odo_pose[ks], odo_pose[end])
    acc_k = between(odo_pose[start], odo_pose[ks])
    h, _ = compose_jacobians(acc_k, rest)
    sigma = np.einsum("kij,kjl,kml->im", h, q[ks], h)
    acc = between(odo_pose[start], odo_pose[end])
    if rotate_wrong:  # the covariance on the start pose's axes instead of the end pose's
        c, s = np.cos(acc[2]), np.sin(acc[2])
        a = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        sigma = a @ sigma @ a.T
    true_rel = between(truth[start], truth[end])
    e = logmap(between(true_rel, acc))
    return float(e @ np.linalg.solve(sigma, e))


def _anees(rotate_wrong: bool) -> tuple[float, int, float]:
    truth, utime = _trajectory()
    starts = np.arange(0, truth.shape[0] - WINDOW - 1, 4 * WINDOW)
    turns = [abs(wrap_angle(truth[s + WINDOW, 2] - truth[s, 2])) for s in starts]
    nees = []
    for seed in range(SEEDS):
        odo, _ = simulate_odometry(truth, utime, NOISY, np.random.default_rng(seed))
        assert odo.step_covariance is not None
        nees += [_window_nees(truth, odo.pose, odo.step_covariance, int(s), rotate_wrong) for s in starts]
    return float(np.mean(nees)), len(nees), float(max(turns))


def test_white_odometry_covariance_is_consistent_over_30_seeds() -> None:
    anees, m, max_turn = _anees(rotate_wrong=False)
    assert max_turn > np.pi / 3  # the windows include sharp turns
    lo, hi = chi2.ppf([0.025, 0.975], 3 * m) / m
    assert lo <= anees <= hi, (anees, lo, hi)


def test_a_covariance_on_the_wrong_axes_fails_the_same_check() -> None:
    anees, m, _ = _anees(rotate_wrong=True)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * m) / m
    assert not lo <= anees <= hi


def test_odometry_starts_at_identity_with_per_step_covariance() -> None:
    truth, utime = _trajectory()
    odo, _ = simulate_odometry(truth[:500], utime[:500], OdometryNoiseConfig(), np.random.default_rng(1))
    assert odo.kind == "absolute" and odo.covariance_source == "per-step"
    assert np.array_equal(odo.pose[0], np.zeros(3))
    assert odo.step_covariance is not None and np.all(odo.step_covariance[0] == 0)
    assert np.all(np.linalg.eigvalsh(odo.step_covariance[1:]) > 0)


def test_drift_follows_the_configured_scale_bias_and_gyro_bias() -> None:
    truth, utime = _trajectory()
    cfg = OdometryNoiseConfig(
        white=False,
        slips_per_min=0.0,
        turn_scale_bias_sigma=0.0,
        heading_drift_walk_rad_s_sqrt_s=0.0,
        scale_bias_sigma=0.02,
        heading_drift_sigma_rad_s=1e-3,
    )
    odo, err = simulate_odometry(truth, utime, cfg, np.random.default_rng(3))
    odo_len = np.sum(np.linalg.norm(between(odo.pose[:-1], odo.pose[1:])[:, :2], axis=1))
    true_len = np.sum(np.linalg.norm(between(truth[:-1], truth[1:])[:, :2], axis=1))
    assert np.isclose(odo_len / true_len, 1.0 + err.scale_bias, rtol=1e-9)
    duration = (utime[-1] - utime[0]) / 1e6
    true_turn = np.sum(wrap_angle(np.diff(truth[:, 2])))
    odo_turn = np.sum(wrap_angle(np.diff(odo.pose[:, 2])))
    assert np.isclose(odo_turn - true_turn, err.gyro_bias_rad_s * duration, rtol=1e-6)


def test_unrolled_propagation_equals_the_step_by_step_recursion() -> None:
    truth, utime = _trajectory()
    odo, _ = simulate_odometry(truth[:200], utime[:200], NOISY, np.random.default_rng(2))
    assert odo.step_covariance is not None
    q = odo.step_covariance
    sigma, acc = np.zeros((3, 3)), np.zeros(3)
    from relocalize.geometry import compose

    for k in range(1, 200):
        z = between(odo.pose[k - 1], odo.pose[k])
        j1, j2 = compose_jacobians(acc, z)
        sigma = j1 @ sigma @ j1.T + j2 @ q[k] @ j2.T
        acc = compose(acc, z)
    ks = np.arange(1, 200)
    h, _ = compose_jacobians(between(odo.pose[0], odo.pose[ks]), between(odo.pose[ks], odo.pose[199]))
    assert np.allclose(np.einsum("kij,kjl,kml->im", h, q[ks], h), sigma, rtol=1e-9, atol=1e-15)
