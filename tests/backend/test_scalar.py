"""The single-pose hot-path helpers equal relocalize.geometry's vectorised formulas."""

from __future__ import annotations

import numpy as np

from relocalize import geometry
from relocalize.backend import scalar


def test_scalar_helpers_match_geometry() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = np.array([*rng.normal(0, 50, 2), rng.uniform(-np.pi, np.pi)])
        b = np.array([*rng.normal(0, 5, 2), rng.uniform(-np.pi, np.pi)])
        l = rng.normal(size=(3, 3))
        cov = l @ l.T
        np.testing.assert_allclose(scalar.compose(a, b), geometry.compose(a, b), atol=1e-12)
        np.testing.assert_allclose(
            scalar.adjoint_of_inverse(b), geometry.compose_jacobians(a, b)[0], atol=1e-12
        )
        np.testing.assert_allclose(
            scalar.covariance_world_to_body(cov, a[2]),
            geometry.covariance_world_to_body(cov, a[2]),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            scalar.covariance_body_to_world(cov, a[2]),
            geometry.covariance_body_to_world(cov, a[2]),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            scalar.local_coordinates(a, b), geometry.local_coordinates(a, b), atol=1e-9
        )
        pred, pred_cov = scalar.predict(a, cov, b, 0.5 * cov)
        j = geometry.compose_jacobians(a, b)[0]
        np.testing.assert_allclose(pred, geometry.compose(a, b), atol=1e-12)
        np.testing.assert_allclose(pred_cov, j @ cov @ j.T + 0.5 * cov, atol=1e-9)
        assert (
            scalar.wrap(float(a[2] + 7.0)) == float(geometry.wrap_angle(a[2] + 7.0))
            or abs(scalar.wrap(float(a[2] + 7.0)) - float(geometry.wrap_angle(a[2] + 7.0))) < 1e-12
        )
    assert scalar.wrap(-np.pi) == np.pi


def test_mahalanobis_determinant_and_definiteness_match_numpy() -> None:
    rng = np.random.default_rng(1)
    for d in (2, 3):
        for _ in range(100):
            l = rng.normal(size=(d, d))
            cov = l @ l.T + 1e-3 * np.eye(d)
            e = rng.normal(size=d)
            assert abs(scalar.mahalanobis2(e, cov) - e @ np.linalg.solve(cov, e)) < 1e-8 * (
                1 + e @ np.linalg.solve(cov, e)
            )
            general = rng.normal(size=(d, d))  # not symmetric: every entry of the formula counts
            assert abs(scalar.determinant(general) - np.linalg.det(general)) < 1e-10
            assert abs(scalar.determinant(cov) - np.linalg.det(cov)) < 1e-10 * (1 + np.linalg.det(cov))
            w = np.linalg.eigvalsh(cov)
            assert scalar.positive_definite_above(cov, 0.0)
            assert scalar.positive_definite_above(cov, 0.5 * w[0])
            assert not scalar.positive_definite_above(cov, 1.01 * w[0])
    bad = np.eye(3)
    bad[0, 1] = 0.1
    assert not scalar.positive_definite_above(bad, 0.0)  # not symmetric
    bad = np.eye(3)
    bad[2, 2] = np.nan
    assert not scalar.positive_definite_above(bad, 0.0)
