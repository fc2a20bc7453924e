"""The Gauss–Markov bias-state smoother (relocalize.backend.bias_state) on drives with known answers:
numerical Jacobians, a stock-GTSAM reference graph, and accuracy against the independent-error fusion and
the trust "inflate" approximation on AR(1) measurement errors."""

from __future__ import annotations

import re
from dataclasses import dataclass

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from relocalize import geometry
from relocalize.backend.bias_state import (
    BiasStateResult,
    fuse_independent,
    fuse_with_bias_state,
    measurement_jacobian,
    measurement_residual,
)
from relocalize.errors import DataError

STEP_S = 0.2  # 5 Hz measurement frames
HEADING_SIGMA = 0.05  # rad, white, stated correctly
WEAK_PRIOR = np.diag([100.0, 100.0, 1.0])


@dataclass(frozen=True)
class Drive:
    utime: np.ndarray  # (N,) µs
    truth: np.ndarray  # (N, 3)
    delta: np.ndarray  # (N − 1, 3) measured odometry, start_T_end
    delta_covariance: np.ndarray  # (N − 1, 3, 3) stated (true), end axes
    rng: np.random.Generator


def _drive(n: int, seed: int, odo_sigma: tuple[float, float, float]) -> Drive:
    """A smooth planar route at 5 m/s; odometry = true increments ∘ Exp(ξ), ξ ~ N(0, diag(odo_sigma²))."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * STEP_S
    yaw_rate = 0.15 * np.sin(2 * np.pi * t / 90.0) + 0.08 * np.sin(2 * np.pi * t / 37.0 + rng.uniform(0, 6))
    theta = np.cumsum(yaw_rate * STEP_S)
    xy = np.cumsum(np.column_stack([np.cos(theta), np.sin(theta)]) * 5.0 * STEP_S, axis=0)
    truth = np.column_stack([xy, geometry.wrap_angle(theta)])
    sigma = np.asarray(odo_sigma)
    noise = geometry.expmap(rng.normal(size=(n - 1, 3)) * sigma)
    delta = geometry.compose(geometry.between(truth[:-1], truth[1:]), noise)
    cov = np.repeat(np.diag(sigma**2)[None], n - 1, axis=0)
    return Drive((t * 1e6).round().astype(np.int64), truth, delta, cov, rng)


def _ar1(n: int, rho: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) stationary AR(1) errors of per-axis standard deviation sigma."""
    out = np.empty((n, 2))
    out[0] = rng.normal(size=2) * sigma
    shocks = rng.normal(size=(n, 2)) * sigma * np.sqrt(1.0 - rho**2)
    for k in range(1, n):
        out[k] = rho * out[k - 1] + shocks[k]
    return out


def _measure(d: Drive, error_xy: np.ndarray) -> np.ndarray:
    heading = geometry.wrap_angle(d.truth[:, 2] + d.rng.normal(size=d.truth.shape[0]) * HEADING_SIGMA)
    return np.column_stack([d.truth[:, :2] + error_xy, heading])


def _stated(n: int, position_variance: float) -> np.ndarray:
    return np.repeat(np.diag([position_variance, position_variance, HEADING_SIGMA**2])[None], n, axis=0)


def _rmse(r: BiasStateResult, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((r.pose[:, :2] - truth[:, :2]) ** 2, axis=1))))


def _reference(d: Drive, z: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, gtsam.Marginals]:
    """Independent-error fusion with stock GTSAM factors only: translation priors (world axes), rotation
    priors, odometry between factors and a pose prior whose xy block is isotropic (so axes do not
    matter), solved by LM to a tight tolerance."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    gauss = gtsam.noiseModel.Gaussian.Covariance
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*z[0]), gauss(WEAK_PRIOR)))
    for k in range(z.shape[0]):
        values.insert(X(k), gtsam.Pose2(*z[k]))
        graph.add(gtsam.PoseTranslationPrior2D(X(k), z[k, :2], gauss(cov[k, :2, :2])))
        graph.add(gtsam.PoseRotationPrior2D(X(k), gtsam.Rot2(z[k, 2]), gauss(cov[k, 2:, 2:])))
        if k:
            between = gtsam.Pose2(*d.delta[k - 1])
            graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), between, gauss(d.delta_covariance[k - 1])))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-15)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(200)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    pose = np.array([[p.x(), p.y(), p.theta()] for p in (result.atPose2(X(k)) for k in range(z.shape[0]))])
    return pose, gtsam.Marginals(graph, result)


def test_measurement_jacobian_matches_finite_differences_on_gtsam_retract() -> None:
    """∂r/∂ξ against central differences along GTSAM's own Pose2 retract, ∂r/∂b against [I ; 0]."""
    rng = np.random.default_rng(0)
    pose = np.column_stack([rng.normal(size=(6, 2)) * 20.0, rng.uniform(-np.pi, np.pi, 6)])
    bias = rng.normal(size=(6, 2))
    z = pose + rng.normal(size=(6, 3)) * [2.0, 2.0, 0.3]
    eps = 1e-6

    def residual(p: gtsam.Pose2, b: np.ndarray, zk: np.ndarray) -> np.ndarray:
        return measurement_residual(np.array([[p.x(), p.y(), p.theta()]]), b[None], zk[None])[0]

    for dim in (3, 2):
        analytic = measurement_jacobian(pose, dim)
        for k in range(pose.shape[0]):
            p, zk = gtsam.Pose2(*pose[k]), z[k, :dim]
            steps = np.eye(3) * eps
            numeric = np.column_stack(
                [residual(p.retract(e), bias[k], zk) - residual(p.retract(-e), bias[k], zk) for e in steps]
            ) / (2 * eps)
            np.testing.assert_allclose(analytic[k], numeric, atol=1e-8)
            by_bias = np.column_stack(
                [residual(p, bias[k] + e, zk) - residual(p, bias[k] - e, zk) for e in np.eye(2) * eps]
            ) / (2 * eps)
            np.testing.assert_allclose(by_bias, np.eye(dim, 2), atol=1e-8)
    # The heading residual wraps: a measurement across ±π is a small error.
    r = measurement_residual(
        np.array([[0.0, 0.0, np.pi - 0.01]]), np.zeros((1, 2)), np.array([[0.0, 0.0, -np.pi + 0.01]])
    )
    assert r[0, 2] == pytest.approx(-0.02)


def test_independent_fusion_equals_a_stock_gtsam_graph() -> None:
    """Anisotropic, correlated world-axes position covariances on a turning drive: a missing rotation of
    the Jacobian would show; marginals (rotated to world axes) equal GTSAM's too."""
    n = 300
    d = _drive(n, 1, (0.05, 0.05, 5e-3))
    cov = _stated(n, 1.0)
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 0, 1], cov[:, 1, 0] = 4.0, 0.5, 0.8, 0.8
    z = _measure(d, d.rng.multivariate_normal([0.0, 0.0], cov[0, :2, :2], size=n))
    ours = fuse_independent(
        d.utime, z, cov, d.delta, d.delta_covariance, prior_pose=z[0], prior_cov=WEAK_PRIOR, marginals=True
    )
    pose, marginals = _reference(d, z, cov)
    assert not ours.has_bias_state and np.all(ours.bias == 0.0)
    np.testing.assert_allclose(ours.pose, pose, atol=1e-6)
    assert ours.position_covariance is not None
    for k in (0, 77, 150, n - 1):
        body = marginals.marginalCovariance(X(k))
        world = geometry.covariance_body_to_world(body, pose[k, 2])[:2, :2]
        np.testing.assert_allclose(ours.position_covariance[k], world, rtol=1e-5)


def test_a_vanishing_white_bias_is_the_independent_fusion() -> None:
    """(c) ρ = 0 and σ_c → 0: the bias-state graph equals the stock-GTSAM independent fusion with
    variance σ²_w + σ²_c to 1e-6; σ²_c = 0 makes no bias variables at all."""
    n = 400
    d = _drive(n, 2, (0.05, 0.05, 5e-4))
    white, tiny = 0.8, 1e-8
    z = _measure(d, d.rng.normal(size=(n, 2)) * np.sqrt(white))
    cov = _stated(n, white + tiny)
    pose, _ = _reference(d, z, cov)
    args = (d.utime, z, cov, d.delta, d.delta_covariance)
    with_bias = fuse_with_bias_state(
        *args, white_variance=white, correlated_variance=tiny, rho=0.0, prior_pose=z[0], prior_cov=WEAK_PRIOR
    )
    assert with_bias.has_bias_state
    np.testing.assert_allclose(with_bias.pose, pose, atol=1e-6)
    assert np.max(np.abs(with_bias.bias)) < 1e-6
    none = fuse_with_bias_state(
        *args, white_variance=white, correlated_variance=0.0, rho=0.5, prior_pose=z[0], prior_cov=WEAK_PRIOR
    )
    assert not none.has_bias_state
    np.testing.assert_allclose(none.pose, _reference(d, z, _stated(n, white))[0], atol=1e-6)


def test_the_bias_state_beats_independent_errors_and_the_inflate_approximation() -> None:
    """(a) AR(1) errors (τ = 30 s, σ_c = 1.5 m) plus 0.3 m white, odometry drifting about σ_c over one
    τ: with the true parameters the bias state has the lowest position RMSE pooled over three logs. (It
    is the minimum-variance estimator, so this holds on average; on a single log of ten correlation
    times the inflate approximation, a few per cent behind on average, can be ahead.)"""
    n, sigma_c, sigma_w = 1500, 1.5, 0.3
    rho = float(np.exp(-STEP_S / 30.0))
    var = sigma_w**2 + sigma_c**2
    inflation = (sigma_w**2 + sigma_c**2 * (1 + rho) / (1 - rho)) / var
    squared: dict[str, list[float]] = {"plain": [], "inflate": [], "bias": []}
    for seed in (0, 1, 2):
        d = _drive(n, seed, (0.1, 0.1, 1e-3))
        z = _measure(d, _ar1(n, rho, sigma_c, d.rng) + d.rng.normal(size=(n, 2)) * sigma_w)
        stated = _stated(n, var)
        inflated = stated.copy()
        inflated[:, :2, :2] *= inflation
        odometry = (d.delta, d.delta_covariance)
        prior = {"prior_pose": z[0], "prior_cov": WEAK_PRIOR}
        results = {
            "plain": fuse_independent(d.utime, z, stated, *odometry, **prior),
            "inflate": fuse_independent(d.utime, z, inflated, *odometry, **prior),
            "bias": fuse_with_bias_state(
                d.utime,
                z,
                stated,
                *odometry,
                white_variance=sigma_w**2,
                correlated_variance=sigma_c**2,
                rho=rho,
                **prior,
            ),
        }
        for name, r in results.items():
            squared[name].append(_rmse(r, d.truth) ** 2)
    rmse = {name: float(np.sqrt(np.mean(v))) for name, v in squared.items()}
    assert rmse["bias"] < 0.97 * rmse["inflate"], rmse
    assert rmse["bias"] < 0.9 * rmse["plain"], rmse


def _mean_nees(r: BiasStateResult, truth: np.ndarray) -> float:
    assert r.position_covariance is not None
    e = r.pose[:, :2] - truth[:, :2]
    return float(np.mean(np.einsum("ka,kab,kb->k", e, np.linalg.inv(r.position_covariance), e)))


def test_the_estimated_bias_tracks_the_true_correlated_error() -> None:
    """(b) Precise odometry: the smoothed bias follows the AR(1) error (τ = 6 s) on both axes, apart
    from the white part it is told apart from."""
    n, sigma_c, sigma_w = 1500, 1.5, 0.5
    rho = float(np.exp(-STEP_S / 6.0))
    d = _drive(n, 3, (0.002, 0.002, 1e-5))
    correlated = _ar1(n, rho, sigma_c, d.rng)
    z = _measure(d, correlated + d.rng.normal(size=(n, 2)) * sigma_w)
    stated = _stated(n, sigma_w**2 + sigma_c**2)
    r = fuse_with_bias_state(
        d.utime,
        z,
        stated,
        d.delta,
        d.delta_covariance,
        white_variance=sigma_w**2,
        correlated_variance=sigma_c**2,
        rho=rho,
        prior_pose=z[0],
        prior_cov=WEAK_PRIOR,
    )
    for axis in (0, 1):
        assert np.corrcoef(r.bias[:, axis], correlated[:, axis])[0, 1] > 0.9, axis
    assert r.rounds >= 2 and r.iterations >= r.rounds - 1


def test_the_bias_state_marginals_are_consistent() -> None:
    """Mean position NEES (2 dof) pooled over three logs near 2 with the true model, where the
    independent fusion of the same AR(1) errors (τ = 3 s) is several times too confident. (One log's
    mean alone ranges about 1.4–3.1: its frames' errors are correlated.)"""
    n, sigma_c, sigma_w = 1000, 1.0, 0.5
    rho = float(np.exp(-STEP_S / 3.0))
    nees: dict[str, list[float]] = {"bias": [], "plain": []}
    for seed in (0, 1, 2):
        d = _drive(n, seed, (0.1, 0.1, 1e-3))
        z = _measure(d, _ar1(n, rho, sigma_c, d.rng) + d.rng.normal(size=(n, 2)) * sigma_w)
        stated = _stated(n, sigma_w**2 + sigma_c**2)
        kw = {"prior_pose": z[0], "prior_cov": WEAK_PRIOR, "marginals": True}
        bias = fuse_with_bias_state(
            d.utime,
            z,
            stated,
            d.delta,
            d.delta_covariance,
            white_variance=sigma_w**2,
            correlated_variance=sigma_c**2,
            rho=rho,
            **kw,
        )
        nees["bias"].append(_mean_nees(bias, d.truth))
        nees["plain"].append(
            _mean_nees(fuse_independent(d.utime, z, stated, d.delta, d.delta_covariance, **kw), d.truth)
        )
    assert 1.6 < np.mean(nees["bias"]) < 2.8, nees
    assert np.mean(nees["plain"]) > 8.0, nees


def test_position_only_measurements() -> None:
    """(N, 2) positions: the heading comes from odometry and the prior alone; the bias still helps."""
    n, sigma_c, sigma_w = 1200, 1.5, 0.3
    rho = float(np.exp(-STEP_S / 30.0))
    d = _drive(n, 4, (0.05, 0.05, 5e-4))
    z = d.truth[:, :2] + _ar1(n, rho, sigma_c, d.rng) + d.rng.normal(size=(n, 2)) * sigma_w
    cov = np.repeat(np.eye(2)[None] * (sigma_w**2 + sigma_c**2), n, axis=0)
    prior_pose = np.array([z[0, 0], z[0, 1], d.truth[0, 2] + 0.02])
    args = (d.utime, z, cov, d.delta, d.delta_covariance)
    plain = fuse_independent(*args, prior_pose=prior_pose, prior_cov=WEAK_PRIOR)
    bias = fuse_with_bias_state(
        *args,
        white_variance=sigma_w**2,
        correlated_variance=sigma_c**2,
        rho=rho,
        prior_pose=prior_pose,
        prior_cov=WEAK_PRIOR,
    )
    assert _rmse(bias, d.truth) < 0.8 * _rmse(plain, d.truth)
    assert np.max(np.abs(geometry.wrap_angle(bias.pose[:, 2] - d.truth[:, 2]))) < 0.05


def test_bad_input_is_refused_with_what_is_wrong() -> None:
    n = 20
    d = _drive(n, 5, (0.05, 0.05, 5e-4))
    z = _measure(d, np.zeros((n, 2)))
    cov = _stated(n, 1.0)
    model = {
        "white_variance": 0.5,
        "correlated_variance": 1.0,
        "rho": 0.9,
        "prior_pose": z[0],
        "prior_cov": WEAK_PRIOR,
    }

    def fuse(**changes: object) -> None:
        arrays = {"measurement_pose": z, "measurement_cov": cov, "odometry_delta": d.delta}
        kw: dict[str, object] = {"utime": d.utime, **arrays, "odometry_cov": d.delta_covariance, **model}
        kw.update(changes)
        fuse_with_bias_state(**kw)  # type: ignore[arg-type]

    bad_cov = cov.copy()
    bad_cov[7] = np.diag([1.0, 1.0, -0.1])  # the heading's variance is the one the bias model uses
    nan_z = z.copy()
    nan_z[3, 1] = np.nan
    cases = [
        ({"rho": 1.0}, "rho must be in (−1, 1)"),
        ({"white_variance": 0.0}, "white_variance must be a finite number > 0"),
        ({"correlated_variance": -1.0}, "correlated_variance must be a finite number ≥ 0"),
        ({"utime": d.utime[::-1].copy()}, "utime must be strictly increasing"),
        ({"utime": d.utime.astype(float)}, "utime must be integer microseconds"),
        ({"measurement_pose": z[:, :1]}, "measurement_pose must have shape"),
        ({"measurement_cov": cov[:, :2, :2]}, "measurement_cov must have shape (20, 3, 3)"),
        ({"odometry_delta": d.delta[:-1]}, "odometry_delta must have shape (19, 3)"),
        ({"measurement_pose": nan_z}, "measurement_pose row 3 is not finite"),
        ({"measurement_cov": bad_cov}, "frame 7"),
        ({"prior_cov": -WEAK_PRIOR}, "initial prior covariance"),
        ({"initial_pose": z[:5]}, "initial_pose must be a finite (20, 3) array"),
        ({"max_rounds": 0}, "max_rounds ≥ 1"),
    ]
    for changes, message in cases:
        with pytest.raises(DataError, match=re.escape(message)):
            fuse(**changes)
    bad_cov[7] = np.diag([1.0, -1.0, 0.1])
    with pytest.raises(DataError, match="measurement covariance at frame 7 is not symmetric positive"):
        fuse_independent(
            d.utime, z, bad_cov, d.delta, d.delta_covariance, prior_pose=z[0], prior_cov=WEAK_PRIOR
        )
