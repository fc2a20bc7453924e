"""NEES/NIS with χ² bounds; the world-axes error convention against a rotated GTSAM-style marginal."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from relocalize import geometry
from relocalize.errors import DataError
from relocalize.evaluation import chi2_mean_bounds, measurement_nis, nees, nis
from relocalize.types import Measurements, PoseSeries


def test_chi2_bounds() -> None:
    lo, hi = chi2_mean_bounds(1, 3)
    assert lo == pytest.approx(0.215795, abs=1e-6) and hi == pytest.approx(9.348404, abs=1e-6)
    lo, hi = chi2_mean_bounds(200, 2)
    np.testing.assert_allclose([lo, hi], chi2.ppf([0.025, 0.975], 400) / 200)
    assert lo < 2 < hi


def _estimates_with_body_marginals(n: int, seed: int) -> tuple[PoseSeries, PoseSeries, np.ndarray]:
    """Truth with headings all around; estimates x̂ with x = x̂ ⊕ Exp(ξ), ξ ~ N(0, Σ_body) (GTSAM's
    body-axes marginal: 2 m along, 0.2 m across, correlated with heading); returns (est, truth, Σ_body)."""
    rng = np.random.default_rng(seed)
    sigma_body = np.array([[4.0, 0.1, 0.004], [0.1, 0.04, 0.002], [0.004, 0.002, 0.0004]])
    utime = np.arange(n, dtype=np.int64) * 100_000
    est_pose = np.c_[rng.uniform(-100, 100, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    xi = rng.multivariate_normal(np.zeros(3), sigma_body, size=n)
    truth_pose = geometry.retract(est_pose, xi)
    world = geometry.covariance_body_to_world(np.broadcast_to(sigma_body, (n, 3, 3)), est_pose[:, 2])
    est = PoseSeries(utime, est_pose, world, name="est")
    truth = PoseSeries(utime, truth_pose, name="truth")
    return est, truth, sigma_body


def test_nees_is_consistent_with_world_axes_covariances_and_catches_an_unrotated_one() -> None:
    est, truth, sigma_body = _estimates_with_body_marginals(2000, 0)
    full = nees(est, truth)
    assert full.n == 2000 and full.consistent and full.verdict == "consistent"
    assert full.fraction_inside == pytest.approx(0.95, abs=0.02)
    np.testing.assert_allclose(full.bounds, chi2_mean_bounds(2000, 3))
    position = nees(est, truth, dof=2)
    assert position.consistent
    assert position.bounds == pytest.approx(chi2_mean_bounds(2000, 2))
    # The body-axes marginal written out unrotated: anisotropic and turning, so NEES fails.
    unrotated = PoseSeries(est.utime, est.pose, np.broadcast_to(sigma_body, (2000, 3, 3)).copy(), name="bad")
    wrong = nees(unrotated, truth)
    assert not wrong.consistent and wrong.mean > 10 * full.mean


def test_nees_detects_over_and_under_confidence_and_refuses_bad_input() -> None:
    est, truth, _ = _estimates_with_body_marginals(500, 1)
    assert est.covariance is not None
    over = PoseSeries(est.utime, est.pose, est.covariance / 4.0, name="over")
    under = PoseSeries(est.utime, est.pose, est.covariance * 4.0, name="under")
    assert nees(over, truth).verdict == "overconfident"
    assert nees(under, truth).verdict == "underconfident"
    with pytest.raises(DataError, match="no covariance"):
        nees(PoseSeries(est.utime, est.pose, name="nocov"), truth)
    singular = est.covariance.copy()
    singular[7] = 0.0
    with pytest.raises(DataError, match="singular"):
        nees(PoseSeries(est.utime, est.pose, singular, name="sing"), truth)


def test_nis_arrays_and_measurements_with_position_only_rows() -> None:
    rng = np.random.default_rng(2)
    n = 1500
    s = np.array([[0.5, 0.2, 0.01], [0.2, 0.3, -0.02], [0.01, -0.02, 0.05]])
    nu = rng.multivariate_normal(np.zeros(3), s, size=n)
    ok = nis(nu, np.broadcast_to(s, (n, 3, 3)))
    assert ok.consistent and ok.dof.tolist() == [3] * n
    assert nis(nu, np.broadcast_to(s / 5, (n, 3, 3))).verdict == "overconfident"
    # Measurements z = x + ν against predictions with covariance P: S = R + P; a third are position-only.
    utime = np.arange(n, dtype=np.int64) * 200_000
    x = np.c_[rng.uniform(-50, 50, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    p_cov, r_cov = s / 2, s / 2
    z = x + nu
    z[:, 2] = geometry.wrap_angle(z[:, 2])
    meas_cov = np.broadcast_to(r_cov, (n, 3, 3)).copy()
    position_only = np.arange(n) % 3 == 0
    z[position_only, 2] = np.nan
    meas_cov[position_only, 2, :] = np.nan
    meas_cov[position_only, :, 2] = np.nan
    meas = Measurements(utime, z, meas_cov)
    predicted = PoseSeries(utime, x, np.broadcast_to(p_cov, (n, 3, 3)).copy(), name="predicted")
    result = measurement_nis(meas, predicted)
    assert result.n == n and result.consistent
    np.testing.assert_array_equal(result.dof, np.where(position_only, 2, 3))
    total = int(result.dof.sum())
    np.testing.assert_allclose(result.bounds, chi2.ppf([0.025, 0.975], total) / n)
    assert result.as_dict()["dof"] == [2, 3]
