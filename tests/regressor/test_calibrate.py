"""NEES, coverage and the median-matching calibration."""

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
