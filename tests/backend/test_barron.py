"""Barron's general loss, its gtsam m-estimator, the maximum-likelihood shape fit and the dof-aware
kernel thresholds (relocalize.backend.barron)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from relocalize.backend import barron
from relocalize.backend.factors import make_kernel
from relocalize.backend.strategies import BackendConfig, resolve_backend
from relocalize.errors import ConfigError, DataError
from relocalize.stats import chi2_quantile

ALPHAS = (2.0, 1.0, 0.5, 0.0, -1.0, -2.0, -10.0, -math.inf)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_the_weight_is_the_loss_derivative_over_x(alpha: float) -> None:
    c, h = 1.7, 1e-6
    x = np.linspace(0.05, 8.0, 60)
    derivative = (barron.barron_loss(x + h, alpha, c) - barron.barron_loss(x - h, alpha, c)) / (2 * h)
    np.testing.assert_allclose(barron.barron_weight(x, alpha, c), derivative / x, rtol=1e-6, atol=1e-10)


@pytest.mark.parametrize("limit", (0.0, 2.0))
def test_the_limits_are_continuous(limit: float) -> None:
    x = np.linspace(0.0, 10.0, 41)
    for near in (limit - 1e-7, limit + 1e-7):
        # ρ and w are smooth in α: a 1e-7 step moves them by about 1e-7 of their size, not more.
        loss, weight = barron.barron_loss(x, limit, 1.3), barron.barron_weight(x, limit, 1.3)
        np.testing.assert_allclose(barron.barron_loss(x, near, 1.3), loss, rtol=2e-6, atol=1e-12)
        np.testing.assert_allclose(barron.barron_weight(x, near, 1.3), weight, rtol=2e-6, atol=1e-12)


def test_the_closed_forms_gaussian_cauchy_geman_mcclure() -> None:
    c = 1.3
    x = np.linspace(0.0, 10.0, 101)
    z = (x / c) ** 2
    np.testing.assert_allclose(barron.barron_loss(x, 2.0, c), 0.5 * z)
    np.testing.assert_allclose(barron.barron_weight(x, 2.0, c), np.full_like(x, 1 / c**2))
    np.testing.assert_allclose(barron.barron_loss(x, 0.0, c), np.log(0.5 * z + 1))
    np.testing.assert_allclose(barron.barron_weight(x, 0.0, c), 2 / (x**2 + 2 * c**2))
    np.testing.assert_allclose(barron.barron_loss(x, -2.0, c), 2 * z / (z + 4), atol=1e-14)
    np.testing.assert_allclose(barron.barron_weight(x, -2.0, c), 16 / (c**2 * (z + 4) ** 2))
    np.testing.assert_allclose(barron.barron_loss(x, -math.inf, c), 1 - np.exp(-0.5 * z))


def test_the_gtsam_kernel_is_c_squared_times_the_numpy_functions() -> None:
    for alpha in ALPHAS:
        for c in (0.7, 1.0, 2.5):
            kernel = barron.barron_kernel(alpha, c)
            for x in (0.0, 0.3, 1.0, 2.0, 4.0, 15.0):
                assert kernel.weight(x) == pytest.approx(
                    c**2 * float(barron.barron_weight(x, alpha, c)), rel=1e-12
                )
                assert kernel.loss(x) == pytest.approx(
                    c**2 * float(barron.barron_loss(x, alpha, c)), rel=1e-12
                )
            assert kernel.weight(0.0) == pytest.approx(1.0)


def test_the_gtsam_kernel_matches_gtsams_own_cauchy_and_geman_mcclure() -> None:
    """α = 0 is gtsam's Cauchy with k = √2 c, α = −2 its Geman–McClure with k = 2c (an independent
    implementation of the same losses and weights)."""
    c = 1.1
    cases = ((0.0, gtsam.noiseModel.mEstimator.Cauchy.Create(math.sqrt(2) * c)),)
    cases += ((-2.0, gtsam.noiseModel.mEstimator.GemanMcClure.Create(2 * c)),)
    for alpha, theirs in cases:
        ours = barron.barron_kernel(alpha, c)
        for x in (0.0, 0.5, 1.5, 3.0, 9.0):
            assert ours.weight(x) == pytest.approx(theirs.weight(x), rel=1e-12)
            assert ours.loss(x) == pytest.approx(theirs.loss(x), rel=1e-12)


def _sample_truncated_barron(
    rng: np.random.Generator, n: int, alpha: float, dim: int, c: float, r_max: float
) -> np.ndarray:
    """n draws from r^{d−1} exp(−c²ρ(r; α, c)) on [0, r_max] by inverting a fine cumulative trapezoid
    (a quadrature independent of the fit's Simpson rule)."""
    r = np.linspace(0.0, r_max, 200_001)
    density = r ** (dim - 1) * np.exp(-(c**2) * barron.barron_loss(r, alpha, c))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(r))])
    return np.interp(rng.uniform(0.0, cdf[-1], n), cdf, r)


# Fitted on 2,000 draws each, seeds 0-4 (d = 3, c = 1, r_max = 6): the largest error is the tolerance's
# scale; a wrong radial factor (d − 1 off by one) moves the estimate by 0.9 or more.
@pytest.mark.parametrize("alpha", (-2.0, 0.0, 1.0))
def test_the_fit_recovers_the_shape_of_truncated_barron_samples(alpha: float) -> None:
    fitted = []
    for seed in range(5):
        norms = _sample_truncated_barron(np.random.default_rng(seed), 2000, alpha, 3, 1.0, 6.0)
        fitted.append(barron.fit_barron_alpha(norms, 3, 1.0, 6.0))
    assert max(abs(a - alpha) for a in fitted) < 0.35, fitted
    assert abs(float(np.mean(fitted)) - alpha) < 0.15, fitted


def test_the_fit_recovers_the_shape_in_two_dimensions_with_another_scale() -> None:
    norms = _sample_truncated_barron(np.random.default_rng(7), 3000, 0.0, 2, 1.5, 8.0)
    assert barron.fit_barron_alpha(norms, 2, 1.5, 8.0) == pytest.approx(0.0, abs=0.35)


@pytest.mark.parametrize("dim", (2, 3))
def test_gaussian_norms_fit_a_gaussian_shape(dim: int) -> None:
    rng = np.random.default_rng(11 + dim)
    r_max = math.sqrt(chi2_quantile(0.9999, dim))
    norms = np.linalg.norm(rng.normal(size=(1000, dim)), axis=1)
    assert barron.fit_barron_alpha(norms[norms <= r_max], dim, 1.0, r_max) > 1.7


def test_outliers_among_gaussian_norms_lower_the_shape() -> None:
    """χ₃ inliers with 0, 10 and 20 % of outliers uniform on [3, 6] (c = 2): about 2, 0.8, −0.7."""
    rng = np.random.default_rng(3)
    inliers = np.linalg.norm(rng.normal(size=(2000, 3)), axis=1)
    inliers = inliers[inliers <= 6.0]
    fitted = []
    for n in (0, 222, 500):
        norms = np.concatenate([inliers, rng.uniform(3.0, 6.0, n)])
        fitted.append(barron.fit_barron_alpha(norms, 3, 2.0, 6.0))
    assert fitted[0] > 1.7 and fitted[1] < 1.2 and fitted[2] < 0.0, fitted
    assert fitted == sorted(fitted, reverse=True)


def test_the_summed_loss_alone_prefers_the_lowest_shape() -> None:
    """Why the fit needs the normaliser: Σρ decreases as α decreases, for Gaussian norms too."""
    norms = np.linalg.norm(np.random.default_rng(0).normal(size=(500, 3)), axis=1)
    sums = [float(np.sum(barron.barron_loss(norms, a, 1.0))) for a in (2.0, 1.0, 0.0, -2.0, -10.0)]
    assert sums == sorted(sums, reverse=True)


def test_the_fit_refuses_bad_norms() -> None:
    with pytest.raises(DataError, match=r"norm 1 is 7\.0, expected a finite value in \[0, 6\]"):
        barron.fit_barron_alpha([1.0, 7.0], 3, 1.0, 6.0)
    with pytest.raises(DataError, match="norm 0 is nan"):
        barron.fit_barron_alpha([math.nan], 3, 1.0, 6.0)
    with pytest.raises(DataError, match="no innovation norms"):
        barron.fit_barron_alpha([], 3, 1.0, 6.0)
    with pytest.raises(ConfigError, match="dimension is 2 or 3, got 4"):
        barron.fit_barron_alpha([1.0], 4, 1.0, 6.0)


def test_a_pose2_prior_with_the_barron_noise_model_ignores_a_gross_outlier() -> None:
    rng = np.random.default_rng(5)
    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([1.0, 1.0, 0.1]))
    noise = barron.barron_noise_model(0.0, 1.0, base)
    inliers = [np.array([*rng.normal(0.0, 1.0, 2), rng.normal(0.0, 0.1)]) for _ in range(10)]
    graph = gtsam.NonlinearFactorGraph()
    gaussian = gtsam.NonlinearFactorGraph()
    for m in [*inliers, np.array([60.0, -40.0, 2.0])]:
        graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*m), noise))
        gaussian.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*m), base))
    start = gtsam.Values()
    start.insert(X(0), gtsam.Pose2(0.0, 0.0, 0.0))
    plain = gtsam.LevenbergMarquardtOptimizer(gaussian, start).optimize().atPose2(X(0))
    start = gtsam.Values()
    start.insert(X(0), plain)  # from the outlier-dragged Gaussian solution
    pose = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize().atPose2(X(0))
    mean = np.mean(inliers, axis=0)
    assert math.hypot(plain.x() - mean[0], plain.y() - mean[1]) > 5.0
    assert math.hypot(pose.x() - mean[0], pose.y() - mean[1]) < 0.3
    assert abs(pose.theta() - mean[2]) < 0.05
    outlier_whitened = math.sqrt(float(base.squaredMahalanobisDistance(np.array([60.0, -40.0, 2.0]))))
    assert noise.robust().weight(outlier_whitened) < 1e-3


def test_the_dof_aware_dcs_leaves_three_dof_inliers_at_full_weight() -> None:
    rng = np.random.default_rng(2)
    distance = np.sqrt(rng.chisquare(3, 20_000))
    phi = barron.dof_kernel_threshold("dcs", 0.95, 3)
    assert phi == pytest.approx(7.8147, abs=1e-4)
    kernel = make_kernel("dcs", phi)
    assert kernel is not None
    full = np.mean([kernel.weight(float(d)) == 1.0 for d in distance])
    assert full >= 0.90
    fixed = make_kernel("dcs", 1.0)
    assert fixed is not None
    assert np.mean([fixed.weight(float(d)) == 1.0 for d in distance]) < 0.25  # today's Φ = 1


def test_dof_thresholds_are_on_the_norm_for_every_other_kernel() -> None:
    for kernel in ("huber", "cauchy", "geman-mcclure", "barron", "adaptive-barron"):
        assert barron.dof_kernel_threshold(kernel, 0.95, 2) == pytest.approx(math.sqrt(5.991465), rel=1e-6)
    with pytest.raises(ConfigError, match="needs a robust kernel"):
        barron.dof_kernel_threshold("none", 0.95, 3)


def test_the_config_selects_the_new_kernels_and_presets_are_unchanged() -> None:
    for strategy in ("none", "robust", "gate", "kernel", "detect"):
        resolved = resolve_backend(strategy, BackendConfig())
        assert resolved.kernel_probability is None
        assert resolved.kernel_threshold == {"none": None, "gate": None, "kernel": 2.3849}.get(strategy, 1.0)
    dof = resolve_backend("detect", BackendConfig(kernel_probability=0.95))
    assert dof.kernel == "dcs" and dof.kernel_threshold is None
    k3, k2 = barron.kernel_for(dof, 3), barron.kernel_for(dof, 2)
    assert k3 is not None and k2 is not None
    assert k3.weight(math.sqrt(7.8)) == 1.0 and k2.weight(math.sqrt(7.8)) < 1.0
    adaptive = resolve_backend("gate", BackendConfig(kernel="adaptive-barron", kernel_probability=0.95))
    kernel = barron.kernel_for(adaptive, 3, alpha=-2.0)
    assert kernel is not None
    c = math.sqrt(chi2_quantile(0.95, 3))
    assert kernel.weight(2.0) == pytest.approx(c**2 * float(barron.barron_weight(2.0, -2.0, c)))
    assert barron.kernel_for(resolve_backend("gate", BackendConfig()), 3) is None


def test_the_config_refuses_conflicting_or_out_of_range_values() -> None:
    with pytest.raises(ConfigError, match=r"kernel_probability and backend\.kernel_threshold are exclusive"):
        resolve_backend("detect", BackendConfig(kernel_probability=0.95, kernel_threshold=2.0))
    with pytest.raises(ConfigError, match="kernel_probability needs a robust kernel"):
        resolve_backend("gate", BackendConfig(kernel_probability=0.95))
    with pytest.raises(ConfigError, match=r"kernel_probability must be in \(0, 1\), got 1\.5"):
        resolve_backend("detect", BackendConfig(kernel_probability=1.5))
    with pytest.raises(ConfigError, match=r"barron_alpha must be in \[backend.barron_alpha_min, 2\]"):
        resolve_backend("gate", BackendConfig(kernel="barron", barron_alpha=3.0))


def test_the_replay_uses_the_dof_aware_threshold_and_barrons_kernel(tmp_path: Path) -> None:
    """End to end on data/sample: a DCS threshold from a χ² probability of each measurement's dimension
    down-weights fewer inliers than Φ = 1; Barron's kernel at α = 2 is the Gaussian factor (the counts
    of plain gating); the adaptive shape, not yet fitted online, is refused with one clear line."""
    from relocalize.cli import main

    def counts(*sets: str) -> dict[str, int]:
        out = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
        args = ["replay", "data/sample", "--outputs", "metrics", "--out", str(out), "--no-progress"]
        for item in sets:
            args += ["--set", item]
        assert main(args) == 0
        return json.loads((out / "metrics.json").read_text())["counts"]

    phi_one = counts("strategy=robust")
    dof = counts("strategy=robust", "backend.kernel_probability=0.95")
    assert dof["down_weighted"] < phi_one["down_weighted"]
    gaussian = counts("strategy=gate", "backend.kernel=barron", "backend.barron_alpha=2")
    gated = counts("strategy=gate")
    assert gaussian["down_weighted"] == 0 and gaussian["used"] == gated["used"]
    with pytest.raises(ConfigError, match="adaptive-barron"):
        from relocalize.backend.measurement import MeasurementModel

        MeasurementModel(resolve_backend("gate", BackendConfig(kernel="adaptive-barron")))
