"""relocalize.stats against scipy.stats.chi2 (an independent implementation), and its import cost."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2

from relocalize.stats import chi2_quantile, regularized_lower_gamma


@pytest.mark.parametrize("dof", [0.5, 1, 2, 3, 4, 5, 6, 9, 12, 24, 49, 150, 1380, 5000])
def test_chi2_quantile_equals_scipy(dof: float) -> None:
    rng = np.random.default_rng(int(dof * 10))
    probability = np.r_[rng.uniform(1e-6, 1 - 1e-6, 25), 1e-6, 0.003, 0.5, 0.95, 0.99, 0.997, 1 - 1e-6]
    np.testing.assert_allclose(chi2_quantile(probability, dof), chi2.ppf(probability, dof), rtol=1e-11)
    assert chi2_quantile(0.95, dof) == pytest.approx(float(chi2.ppf(0.95, dof)), rel=1e-11)


def test_chi2_quantile_broadcasts_and_keeps_scipys_edges() -> None:
    value = chi2_quantile(np.array([[0.95], [0.99]]), np.array([2, 3]))
    assert value.shape == (2, 2)
    np.testing.assert_allclose(value, chi2.ppf([[0.95], [0.99]], [2, 3]), rtol=1e-11)
    assert chi2_quantile(0.0, 3) == 0.0 and chi2_quantile(1.0, 3) == np.inf
    assert np.isnan(chi2_quantile(0.5, 0)) and np.isnan(chi2_quantile(1.5, 3))


def test_regularized_lower_gamma_is_the_chi2_cdf() -> None:
    for dof in (1, 3, 12, 300):
        for x in (0.01, 1.0, 3.0, 10.0, 250.0, 400.0):
            assert regularized_lower_gamma(dof / 2, x / 2) == pytest.approx(
                chi2.cdf(x, dof), rel=1e-12, abs=1e-300
            )


def test_importing_the_back_end_loads_no_scipy_special() -> None:
    code = (
        "import sys, relocalize.stats, relocalize.backend.measurement; print('scipy.special' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
