"""The odometry-to-measurements fit: recovers a known transform, refuses what does not fit, needs motion
for position-only windows; its Jacobian against finite differences."""

from __future__ import annotations

import numpy as np

from relocalize.backend.alignment import (
    Alignment,
    PendingFrame,
    fit_alignment,
    odometry_chain,
    pose_covariance,
    transform_jacobian,
)
from relocalize.geometry import compose, wrap_angle

STEP = np.array([1.0, 0.0, 0.08])
ODO_COV = np.diag([0.02**2, 0.01**2, 0.002**2])
MEAS_COV = np.diag([0.25, 0.25, 0.02**2])
WORLD_T_ODO = np.array([40.0, -25.0, 2.0])


def frames(
    n: int, world_T_odo: np.ndarray, *, position_only: bool = False, seed: int = 0
) -> list[PendingFrame]:
    rng = np.random.default_rng(seed)
    odo = odometry_chain([None, *[STEP] * (n - 1)])
    meas = compose(world_T_odo, odo) + rng.normal(0.0, [0.5, 0.5, 0.02], (n, 3))
    cov = MEAS_COV.copy()
    if position_only:
        meas[:, 2] = np.nan
        cov[2, :] = cov[:, 2] = np.nan
    return [
        PendingFrame(k, None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], cov) for k in range(n)
    ]


def fit(fs: list[PendingFrame], size: int, min_travel_m: float = 5.0) -> Alignment | None:
    odo = odometry_chain([f.delta for f in fs])
    return fit_alignment(fs, odo, list(range(len(fs))), size, min_travel_m=min_travel_m, probability=0.99)


def test_fit_recovers_the_transform_with_a_covariance_that_covers_the_error() -> None:
    found = fit(frames(10, WORLD_T_ODO), 10)
    assert found is not None and found.window == tuple(range(10)) and found.dof == 10 * 3 - 3
    assert found.covariance is not None
    err = found.world_T_odo - WORLD_T_ODO
    err[2] = wrap_angle(err[2])
    assert float(err @ np.linalg.solve(found.covariance, err)) < 11.3  # χ²₃(0.99)
    assert np.linalg.norm(err[:2]) < 1.0


def test_measurements_of_two_places_are_not_one_fit() -> None:
    fs = frames(10, WORLD_T_ODO)
    for f in fs[5:]:
        assert f.measurement is not None
        f.measurement[:2] += np.array([30.0, 0.0])
    assert fit(fs, 10) is None


def test_a_position_only_window_is_extended_until_it_spans_the_travel() -> None:
    fs = frames(12, WORLD_T_ODO, position_only=True)
    found = fit(fs, 3, min_travel_m=5.0)
    # 1 m steps on a turning path: five span 4.97 m, less than 5 m, so the window takes six (seven frames).
    assert found is not None and found.window == tuple(range(5, 12))
    assert fit(fs, 3, min_travel_m=50.0) is None  # the whole pool spans 11 m


def test_transform_jacobian_matches_finite_differences() -> None:
    odo_pose = np.array([3.0, -7.0, 0.4])
    jac = transform_jacobian(WORLD_T_ODO, odo_pose)
    h = 1e-6
    numeric = np.zeros((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        diff = compose(WORLD_T_ODO + d, odo_pose) - compose(WORLD_T_ODO - d, odo_pose)
        diff[2] = wrap_angle(diff[2])
        numeric[:, i] = diff / (2 * h)
    np.testing.assert_allclose(jac, numeric, atol=1e-6)
    cov = np.diag([0.1, 0.2, 0.003])
    np.testing.assert_allclose(pose_covariance(WORLD_T_ODO, odo_pose, cov), jac @ cov @ jac.T)
