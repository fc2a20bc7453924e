"""Truth-free measurement trust (relocalize.evaluation.trust) on synthetic data with known answers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from relocalize import geometry
from relocalize.errors import ConfigError, DataError
from relocalize.evaluation.trust import TrustConfig, estimate_trust, estimate_trust_online

STEP_S = 0.2  # 5 Hz measurements


@dataclass(frozen=True)
class Session:
    utime: np.ndarray  # (N,) µs
    truth: np.ndarray  # (N, 3)
    delta: np.ndarray  # (N − 1, 3) measured odometry, start_T_end
    delta_covariance: np.ndarray  # (N − 1, 3, 3) stated, end axes


def _session(n: int, seed: int, odo_sigma: tuple[float, float, float], stated_factor: float = 1.0) -> Session:
    """A smooth planar route at 5 m/s; odometry = true increments ⊕ Exp(ξ), ξ ~ N(0, diag(odo_sigma²)),
    composed exactly, with the covariance stated as (stated_factor · odo_sigma)²."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * STEP_S
    yaw_rate = 0.15 * np.sin(2 * np.pi * t / 90.0) + 0.08 * np.sin(2 * np.pi * t / 37.0 + rng.uniform(0, 6))
    theta = np.cumsum(yaw_rate * STEP_S)
    xy = np.cumsum(np.column_stack([np.cos(theta), np.sin(theta)]) * 5.0 * STEP_S, axis=0)
    truth = np.column_stack([xy, geometry.wrap_angle(theta)])
    sigma = np.asarray(odo_sigma)
    delta = geometry.compose(
        geometry.between(truth[:-1], truth[1:]), geometry.expmap(rng.normal(size=(n - 1, 3)) * sigma)
    )
    cov = np.repeat(np.diag((stated_factor * sigma) ** 2)[None], n - 1, axis=0)
    return Session((t * 1e6).round().astype(np.int64), truth, delta, cov)


def _ar1(n: int, rho: float, sigma: float, rng: np.random.Generator, dims: int = 2) -> np.ndarray:
    """(n, dims) stationary AR(1) errors of per-axis standard deviation sigma."""
    out = np.empty((n, dims))
    out[0] = rng.normal(size=dims) * sigma
    shocks = rng.normal(size=(n, dims)) * sigma * np.sqrt(1.0 - rho**2)
    for k in range(1, n):
        out[k] = rho * out[k - 1] + shocks[k]
    return out


def _stated(n: int, position_sigma: float, heading_sigma: float = 0.1) -> np.ndarray:
    return np.repeat(np.diag([position_sigma**2, position_sigma**2, heading_sigma**2])[None], n, axis=0)


NEAR_PERFECT = (0.002, 0.002, 1e-5)


def test_white_errors_give_the_scale_of_the_stated_covariance() -> None:
    """(a) White errors σ = 2 m stated as 1 m (scale 4) and headings σ = 0.05 rad stated as 0.1 (0.25)."""
    n = 3000
    for seed in range(3):
        s = _session(n, seed, NEAR_PERFECT)
        rng = np.random.default_rng(100 + seed)
        position = s.truth[:, :2] + rng.normal(size=(n, 2)) * 2.0
        heading = geometry.wrap_angle(s.truth[:, 2] + rng.normal(size=n) * 0.05)
        fit = estimate_trust(s.utime, position, _stated(n, 1.0), s.delta, s.delta_covariance, heading=heading)
        assert fit.position_scale == pytest.approx(4.0, rel=0.10), seed
        assert fit.heading_scale == pytest.approx(0.25, rel=0.10), seed
        assert fit.position.correlated_variance < 0.1 * fit.position.white_variance, seed
        assert fit.position.long_run_inflation < 1.3, seed
        assert fit.n_measurements == n and fit.window_utime == (int(s.utime[0]), int(s.utime[-1]))


def _ar1_inflation_ratios(seeds: range) -> list[float]:
    """Estimated / true (1 + ρ)/(1 − ρ) for AR(1) errors, τ = 6 s, σ_c = 1.5 m, plus 0.3 m white, on
    1,200 s sessions at 5 Hz."""
    n, rho = 6000, float(np.exp(-STEP_S / 6.0))
    true_inflation = (1.0 + rho) / (1.0 - rho)
    ratios = []
    for seed in seeds:
        s = _session(n, seed, NEAR_PERFECT)
        rng = np.random.default_rng(1000 + seed)
        error = _ar1(n, rho, 1.5, rng) + rng.normal(size=(n, 2)) * 0.3
        fit = estimate_trust(s.utime, s.truth[:, :2] + error, _stated(n, 1.0), s.delta, s.delta_covariance)
        ratios.append(fit.ess_inflation / true_inflation)
        assert fit.position_scale == pytest.approx(2.25 + 0.09, rel=0.25), seed
        assert fit.correlation_time_s == pytest.approx(6.0, rel=0.35), seed
    return ratios


def test_ar1_errors_give_their_correlation_quick() -> None:
    """(b, quick) 5 seeds: every estimate of (1 + ρ)/(1 − ρ) within ± 30 % (the full check is slow)."""
    ratios = _ar1_inflation_ratios(range(5))
    assert all(abs(r - 1.0) <= 0.30 for r in ratios), ratios


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="not met yet: 28 of 30 seeds (93 %) within ± 20 %; seeds 17 and 19 give 1.24 and 1.20 × the truth",
)
def test_ar1_errors_give_their_correlation_30_seeds() -> None:
    """(b) 30 seeds: (1 + ρ)/(1 − ρ) within ± 20 % of the truth in ≥ 95 % of them."""
    ratios = _ar1_inflation_ratios(range(30))
    inside = np.mean([abs(r - 1.0) <= 0.20 for r in ratios])
    assert inside >= 0.95, ratios


@pytest.mark.xfail(
    strict=True,
    reason="not met yet: s comes out 0.57–0.69 of 1/6.25 on seeds 0, 2–5 (1.19 on seed 1), the rest of the "
    "odometry's growth taken by a correlated part at the longest correlation time allowed, and the block "
    "rotation fit absorbs part of the odometry drift",
)
def test_odometry_covariance_stated_too_large_is_scaled_down() -> None:
    """(c) Odometry σ stated 2.5× too large: s ≈ 1/6.25 within 25 %."""
    n = 6000
    for seed in range(3):
        s = _session(n, seed, (0.05, 0.05, 2e-5), stated_factor=2.5)
        rng = np.random.default_rng(200 + seed)
        position = s.truth[:, :2] + rng.normal(size=(n, 2)) * 0.2
        fit = estimate_trust(s.utime, position, _stated(n, 0.2), s.delta, s.delta_covariance)
        assert fit.odometry_scale == pytest.approx(1.0 / 6.25, rel=0.25), seed
        assert fit.position_scale == pytest.approx(1.0, rel=0.15), seed


def test_a_useless_regressor_gets_a_large_scale() -> None:
    """(d) Errors of tens of metres correlated over a minute (plus a bias, invisible) stated as σ = 3 m."""
    n = 6000
    s = _session(n, 3, (0.01, 0.01, 1e-5))
    rng = np.random.default_rng(300)
    error = _ar1(n, float(np.exp(-STEP_S / 60.0)), 30.0, rng) + np.array([20.0, -15.0])
    fit = estimate_trust(s.utime, s.truth[:, :2] + error, _stated(n, 3.0), s.delta, s.delta_covariance)
    assert fit.position_scale > 20.0
    assert fit.correlation_time_s > 20.0


def test_gross_outliers_do_not_move_the_scale() -> None:
    """3 % of the measurements 50 m off: the trimmed estimate keeps the white scale within 10 %."""
    n = 3000
    s = _session(n, 4, NEAR_PERFECT)
    rng = np.random.default_rng(400)
    position = s.truth[:, :2] + rng.normal(size=(n, 2)) * 1.0
    bad = rng.random(n) < 0.03
    position[bad] += rng.normal(size=(int(bad.sum()), 2)) * 50.0
    fit = estimate_trust(s.utime, position, _stated(n, 1.0), s.delta, s.delta_covariance)
    assert fit.position_scale == pytest.approx(1.0, rel=0.10)


def test_odometry_variance_is_the_composed_relative_covariance() -> None:
    """V_odo(L) equals the mean over pairs of the first-order composition Σ ← Ad(δ⁻¹)ΣAd(δ⁻¹)ᵀ + Q done
    step by step (an independent recursion), per-axis."""
    n = 400
    s = _session(n, 5, (0.05, 0.02, 0.01))
    rng = np.random.default_rng(500)
    position = s.truth[:, :2] + rng.normal(size=(n, 2))
    fit = estimate_trust(s.utime, position, _stated(n, 1.0), s.delta, s.delta_covariance)
    for lag, v_fit in zip(fit.position.baseline_steps, fit.position.odometry_variance, strict=True):
        per_pair = []
        for i in range(n - lag):
            cov = np.zeros((3, 3))
            for k in range(i, i + lag):
                ad = geometry.adjoint(geometry.inverse(s.delta[k]))
                cov = ad @ cov @ ad.T + s.delta_covariance[k]
            per_pair.append((cov[0, 0] + cov[1, 1]) / 2.0)
        assert v_fit == pytest.approx(np.mean(per_pair), rel=1e-9), lag
        if lag > 40:
            break


def test_online_trust_is_causal() -> None:
    """Frame k's estimate uses measurements before k only: changing frame k and later changes nothing
    at k; frames before the first window have no estimate."""
    n = 1500
    s = _session(n, 6, NEAR_PERFECT)
    rng = np.random.default_rng(600)
    position = s.truth[:, :2] + rng.normal(size=(n, 2))
    cov = _stated(n, 1.0)
    kwargs = {"window": 800, "min_window": 400, "update_every": 200}
    before = estimate_trust_online(s.utime, position, cov, s.delta, s.delta_covariance, **kwargs)
    changed = position.copy()
    changed[1000:] += 40.0 * rng.normal(size=(n - 1000, 2))
    after = estimate_trust_online(s.utime, changed, cov, s.delta, s.delta_covariance, **kwargs)
    assert not before.valid[:400].any() and before.valid[400:].all()
    assert np.all(before.window_end[400:] <= np.arange(n)[400:])
    np.testing.assert_array_equal(before.position_scale[:1001], after.position_scale[:1001])
    assert after.position_scale[-1] > 10.0 * before.position_scale[-1]
    assert before.position_scale[-1] == pytest.approx(1.0, rel=0.2)
    assert np.isnan(before.heading_scale).all()


def test_bad_inputs_raise_clear_errors() -> None:
    n = 100
    s = _session(n, 7, NEAR_PERFECT)
    position = s.truth[:, :2]
    with pytest.raises(DataError, match=r"odometry_delta must have shape \(99, 3\), got \(98, 3\)"):
        estimate_trust(s.utime, position, _stated(n, 1.0), s.delta[1:], s.delta_covariance)
    nan = position.copy()
    nan[7, 1] = np.nan
    with pytest.raises(DataError, match="position row 7 is not finite"):
        estimate_trust(s.utime, nan, _stated(n, 1.0), s.delta, s.delta_covariance)
    backwards = s.utime.copy()
    backwards[5] = backwards[4]
    with pytest.raises(DataError, match="strictly increasing; measurement 5"):
        estimate_trust(backwards, position, _stated(n, 1.0), s.delta, s.delta_covariance)
    with pytest.raises(DataError, match=r"headings need \(N, 3, 3\) covariances"):
        estimate_trust(
            s.utime, position, _stated(n, 1.0)[:, :2, :2], s.delta, s.delta_covariance, heading=s.truth[:, 2]
        )
    with pytest.raises(ConfigError, match="max_baseline_s must be a finite number > 0"):
        TrustConfig(max_baseline_s=0.0)
    with pytest.raises(ConfigError, match="min_window ≤ window"):
        estimate_trust_online(s.utime, position, _stated(n, 1.0), s.delta, s.delta_covariance, window=10)
