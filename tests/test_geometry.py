"""SE(2) maths against gtsam.Pose2 and numerical differentiation."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from relocalize import geometry as g


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    p = rng.normal(size=(n, 3)) * [10.0, 10.0, 2.0]
    p[:, 2] = g.wrap_angle(p[:, 2])
    return p


def _numerical_jacobian(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """d Log(f(x)⁻¹ f(x ⊕ δ)) / dδ with central differences on right perturbations."""
    y0 = f(x)
    cols = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        yp = f(g.retract(x, d))
        ym = f(g.retract(x, -d))
        cols.append((g.local_coordinates(y0, yp) - g.local_coordinates(y0, ym)) / (2 * eps))
    return np.stack(cols, -1)


def test_wrap_angle_range() -> None:
    t = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.0, 7.0, -7.0])
    w = g.wrap_angle(t)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(w[:4], np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(t), atol=1e-12)


def test_operations_match_gtsam() -> None:
    rng = np.random.default_rng(1)
    a, b = _random_poses(rng, 100), _random_poses(rng, 100)
    for ai, bi in zip(a, b, strict=True):
        pa, pb = gtsam.Pose2(*ai), gtsam.Pose2(*bi)
        h1, h2 = np.zeros((3, 3), order="F"), np.zeros((3, 3), order="F")
        c = pa.compose(pb, h1, h2)
        np.testing.assert_allclose(g.compose(ai, bi), [c.x(), c.y(), c.theta()], atol=1e-12)
        j1, j2 = g.compose_jacobians(ai, bi)
        np.testing.assert_allclose(j1, h1, atol=1e-12)
        np.testing.assert_allclose(j2, h2, atol=1e-12)
        d = pa.between(pb, h1, h2)
        np.testing.assert_allclose(g.between(ai, bi), [d.x(), d.y(), d.theta()], atol=1e-12)
        j1, j2 = g.between_jacobians(ai, bi)
        np.testing.assert_allclose(j1, h1, atol=1e-12)
        np.testing.assert_allclose(j2, h2, atol=1e-12)
        np.testing.assert_allclose(g.logmap(ai), gtsam.Pose2.Logmap(pa), atol=1e-10)
        e = gtsam.Pose2.Expmap(bi)
        np.testing.assert_allclose(g.expmap(bi), [e.x(), e.y(), e.theta()], atol=1e-10)
        np.testing.assert_allclose(g.adjoint(ai), pa.AdjointMap(), atol=1e-12)
        inv = pa.inverse()
        np.testing.assert_allclose(g.inverse(ai), [inv.x(), inv.y(), inv.theta()], atol=1e-12)


def test_vectorised_equals_elementwise() -> None:
    rng = np.random.default_rng(2)
    a, b = _random_poses(rng, 50), _random_poses(rng, 50)
    batch = g.compose(a, b)
    for i in range(50):
        np.testing.assert_allclose(batch[i], g.compose(a[i], b[i]))


@pytest.mark.parametrize("which", ["compose_a", "compose_b", "between_a", "between_b", "inverse"])
def test_jacobians_numerically(which: str) -> None:
    rng = np.random.default_rng(3)
    for a, b in zip(_random_poses(rng, 20), _random_poses(rng, 20), strict=True):
        if which == "compose_a":
            num = _numerical_jacobian(lambda x, b=b: g.compose(x, b), a)
            ana = g.compose_jacobians(a, b)[0]
        elif which == "compose_b":
            num = _numerical_jacobian(lambda x, a=a: g.compose(a, x), b)
            ana = g.compose_jacobians(a, b)[1]
        elif which == "between_a":
            num = _numerical_jacobian(lambda x, b=b: g.between(x, b), a)
            ana = g.between_jacobians(a, b)[0]
        elif which == "between_b":
            num = _numerical_jacobian(lambda x, a=a: g.between(a, x), b)
            ana = g.between_jacobians(a, b)[1]
        else:
            num = _numerical_jacobian(g.inverse, a)
            ana = g.inverse_jacobian(a)
        np.testing.assert_allclose(ana, num, atol=1e-6)


def test_exp_log_round_trip() -> None:
    rng = np.random.default_rng(4)
    xi = rng.normal(size=(200, 3))
    xi[:, 2] = np.clip(xi[:, 2], -3.0, 3.0)
    xi[:5, 2] = 0.0  # the small-angle branch
    np.testing.assert_allclose(g.logmap(g.expmap(xi)), xi, atol=1e-9)


def test_covariance_rotation_matches_gtsam_marginal_convention() -> None:
    """A world-axes covariance rotated to body axes is what a right perturbation sees."""
    rng = np.random.default_rng(5)
    theta = 1.1
    l = rng.normal(size=(3, 3))
    cov_world = l @ l.T
    cov_body = g.covariance_world_to_body(cov_world, theta)
    # Sample world-axes perturbations: x_world = (t + δt, θ + δθ); the body tangent is Log(x⁻¹ x').
    x = np.array([3.0, -2.0, theta])
    samples = rng.multivariate_normal(np.zeros(3), cov_world * 1e-6, size=20000)
    tangent = g.local_coordinates(x, x + samples)
    np.testing.assert_allclose(
        np.cov(tangent.T) / 1e-6, cov_body, rtol=0.05, atol=0.02 * np.abs(cov_body).max()
    )
    np.testing.assert_allclose(g.covariance_body_to_world(cov_body, theta), cov_world, atol=1e-12)


def test_yaw_extraction() -> None:
    rng = np.random.default_rng(6)
    from scipy.spatial.transform import Rotation

    for _ in range(50):
        r, p, y = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(g.yaw_from_rpy(r, p, y), y, atol=1e-12)
        q = Rotation.from_euler("xyz", [r, p, y]).as_quat()  # x, y, z, w
        mat = Rotation.from_quat(q).as_matrix()
        np.testing.assert_allclose(g.yaw_from_quaternion(*q), np.arctan2(mat[1, 0], mat[0, 0]), atol=1e-12)
    qz = g.quaternion_from_yaw(0.7)
    np.testing.assert_allclose(g.yaw_from_quaternion(*qz), 0.7)


def test_interpolation_shortest_arc() -> None:
    a = np.array([0.0, 0.0, 3.0])
    b = np.array([2.0, 0.0, -3.0])
    mid = g.interpolate_linear(a, b, 0.5)
    np.testing.assert_allclose(mid[:2], [1.0, 0.0])
    assert abs(abs(mid[2]) - np.pi) < 1e-9  # across ±π, not through 0
    se2 = g.interpolate_se2(a, b, np.array([0.0, 1.0]))
    np.testing.assert_allclose(se2[0], a, atol=1e-12)
    np.testing.assert_allclose(g.local_coordinates(se2[1], b), 0.0, atol=1e-12)


def test_nearest_psd() -> None:
    m = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert not g.is_psd(m)
    p = g.nearest_psd(m, floor=1e-9)
    assert g.is_psd(p)
    assert np.min(np.linalg.eigvalsh(p)) >= 1e-9 - 1e-15
