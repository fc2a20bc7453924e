"""NEES, coverage, the median / winsorized scale calibration and the mixture likelihood calibration."""

from __future__ import annotations

import numpy as np
from scipy import stats

from relocalize.regressor.calibrate import apply_calibration, consistency, fit_calibration, nees_parts


def _samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Errors drawn from anisotropic, correlated covariances that differ per frame."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, 3, 3)) * np.array([2.0, 1.0, 0.05])[None, :, None]
    cov = A @ np.transpose(A, (0, 2, 1)) + np.diag([0.1, 0.1, 1e-4])
    L = np.linalg.cholesky(cov)
    err = (L @ rng.standard_normal((n, 3, 1)))[:, :, 0]
    return err, cov


def test_nees_of_consistent_errors_follows_chi2() -> None:
    err, cov = _samples(20000, 0)
    parts = nees_parts(err, cov)
    assert abs(parts["pose"].mean() - 3.0) < 0.08
    assert abs(parts["position"].mean() - 2.0) < 0.06
    assert abs(parts["heading"].mean() - 1.0) < 0.04
    c = consistency(err, cov)
    assert abs(c["pose_coverage_95"] - 0.95) < 0.01 and abs(c["position_coverage_68"] - 0.68) < 0.015


def test_calibration_recovers_separate_scales_despite_outliers() -> None:
    err, cov = _samples(8000, 1)
    # The stated covariance is 4× too small in position and 3× too large in heading, and 10 % of the
    # frames are gross outliers (a look-alike place).
    stated = apply_calibration(cov, (0.25, 3.0))
    err = err.copy()
    err[::10, :2] += 80.0
    a, b = fit_calibration(err, stated)
    assert 3.3 < a < 5.2  # median matching is barely moved by the outliers
    assert 0.28 < b < 0.39
    calibrated = apply_calibration(stated, (a, b))
    parts = nees_parts(err, calibrated)
    assert abs(np.median(parts["position"]) - stats.chi2.ppf(0.5, 2)) < 1e-6
    assert abs(np.median(parts["heading"]) - stats.chi2.ppf(0.5, 1)) < 1e-6


def test_winsorized_calibration_matches_the_capped_chi2_mean() -> None:
    from relocalize.regressor.calibrate import WINSOR_LEVEL

    err, cov = _samples(8000, 2)
    stated = apply_calibration(cov, (0.25, 3.0))
    err = err.copy()
    err[::10, :2] += 80.0  # 10 % gross outliers
    a, b = fit_calibration(err, stated, "winsorized")
    # the outliers count with their share, capped: above the median's scale, far below a plain mean's
    a_median, _ = fit_calibration(err, stated, "median")
    plain = float(np.mean(nees_parts(err, stated)["position"]) / 2.0)
    assert a_median < a < 2.0 * a_median and a < plain / 100.0
    assert 0.28 < b < 0.39  # the heading has no outliers: both statistics find the true 1/3
    parts = nees_parts(err, apply_calibration(stated, (a, b)))
    rng = np.random.default_rng(5)
    for name, dof in (("position", 2), ("heading", 1)):
        c = stats.chi2.ppf(WINSOR_LEVEL, dof)
        expected = np.mean(np.minimum(rng.chisquare(dof, 400_000), c))  # Monte-Carlo, not the closed form
        assert abs(np.mean(np.minimum(parts[name], c)) - expected) < 0.01


def test_both_statistics_leave_consistent_covariances_alone() -> None:
    err, cov = _samples(20000, 3)
    for statistic in ("median", "winsorized"):
        a, b = fit_calibration(err, cov, statistic)
        assert abs(a - 1.0) < 0.05 and abs(b - 1.0) < 0.05, statistic


def test_unknown_statistic_is_refused() -> None:
    import pytest

    from relocalize.errors import DataError

    err, cov = _samples(10, 4)
    with pytest.raises(DataError, match="winsorized"):
        fit_calibration(err, cov, "mean")


def _mixture_samples(
    n: int, seed: int, t_place: float, t_heading: float, floor_factor: float
) -> tuple[np.ndarray, ...]:
    """Scores of a place-and-heading mixture and poses drawn from it at known temperatures and
    within-place variance (floor 4 m² before the factor)."""
    from scipy import special

    rng = np.random.default_rng(seed)
    k, h = 40, 36
    centres = np.broadcast_to(rng.uniform(-100, 100, (1, k, 2)), (n, k, 2)).copy()
    place = 3.0 * rng.standard_normal((n, k))
    bins = (np.arange(h) + 0.5) * (2 * np.pi / h) - np.pi
    heading = 3.0 * rng.standard_normal((n, h))
    pick = np.array([rng.choice(k, p=special.softmax(row / t_place)) for row in place])
    xy = centres[np.arange(n), pick] + np.sqrt(4.0 * floor_factor) * rng.standard_normal((n, 2))
    b = np.array([rng.choice(h, p=special.softmax(row / t_heading)) for row in heading])
    theta = bins[b] + rng.uniform(-np.pi / h, np.pi / h, n)
    logp = special.log_softmax(place, axis=1)
    return logp, centres, special.log_softmax(heading, axis=1), bins, np.c_[xy, theta]


def test_mixture_likelihood_recovers_temperatures_and_within_place_variance() -> None:
    from relocalize.regressor.calibrate import fit_mixture_likelihood

    for t_place, t_heading, factor in ((2.0, 0.5, 3.0), (0.7, 1.5, 0.5)):
        logp, centres, hlogp, bins, truth = _mixture_samples(4000, 5, t_place, t_heading, factor)
        tp, th, f = fit_mixture_likelihood(logp, centres, hlogp, bins, truth, floor_m2=4.0)
        assert tp == np.float64(tp) and abs(tp / t_place - 1) < 0.08, (tp, t_place)
        assert abs(th / t_heading - 1) < 0.08, (th, t_heading)
        assert abs(f / factor - 1) < 0.1, (f, factor)
    # the network's own mixture when it is already right
    logp, centres, hlogp, bins, truth = _mixture_samples(4000, 6, 1.0, 1.0, 1.0)
    tp, th, f = fit_mixture_likelihood(logp, centres, hlogp, bins, truth, floor_m2=4.0)
    assert abs(tp - 1) < 0.08 and abs(th - 1) < 0.08 and abs(f - 1) < 0.1


def test_mixture_likelihood_makes_the_mixture_second_moment_consistent() -> None:
    """Poses drawn from a mixture whose temperature is 2: the moment-matched Gaussian of the network's
    own (too sharp) mixture is overconfident; after the fit its mean NEES is its dimension."""
    import torch

    from relocalize.regressor.calibrate import fit_mixture_likelihood
    from relocalize.regressor.heads import mixture_gaussian

    logp, centres, hlogp, bins, truth = _mixture_samples(6000, 7, 2.0, 1.0, 1.0)
    fitted = fit_mixture_likelihood(logp, centres, hlogp, bins, truth, floor_m2=4.0)

    def position_nees(calibration: tuple[float, float, float]) -> np.ndarray:
        t = [torch.as_tensor(a, dtype=torch.float32) for a in (logp, centres, hlogp, bins)]
        mean, cov = mixture_gaussian(t[0], t[1], t[2], t[3], 5.0, 4.0, torch.tensor(calibration))
        err = np.c_[mean.numpy()[:, :2] - truth[:, :2], np.zeros(len(truth))]
        return nees_parts(err, cov.double().numpy())["position"]

    raw, calibrated = position_nees((1.0, 1.0, 1.0)), position_nees(fitted)
    assert raw.mean() > 3.0
    assert abs(calibrated.mean() - 2.0) < 0.35


def test_calibration_choice_resolves_per_head() -> None:
    import pytest

    from relocalize.errors import ConfigError
    from relocalize.regressor.calibrate import resolve_statistic

    assert resolve_statistic("auto", "mixture") == "likelihood"
    assert resolve_statistic("auto", "heteroscedastic") == "median"
    assert resolve_statistic("winsorized", "mixture") == "winsorized"
    with pytest.raises(ConfigError, match="mixture"):
        resolve_statistic("likelihood", "fixed")
    with pytest.raises(ConfigError, match="auto"):
        resolve_statistic("mean", "fixed")
