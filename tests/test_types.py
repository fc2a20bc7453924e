from __future__ import annotations

import numpy as np
import pytest

from relocalize.errors import DataError
from relocalize.types import Estimates, Measurements, Odometry, PoseSeries, interpolate_poses


def test_pose_series_rejects_non_monotonic_time() -> None:
    with pytest.raises(DataError, match="row 2"):
        PoseSeries(np.array([1, 2, 2]), np.zeros((3, 3)))


def test_pose_series_rejects_nan() -> None:
    p = np.zeros((3, 3))
    p[1, 0] = np.nan
    with pytest.raises(DataError, match="row 1"):
        PoseSeries(np.array([1, 2, 3]), p)


def test_odometry_kind_checked() -> None:
    with pytest.raises(DataError):
        Odometry(np.array([1]), np.zeros((1, 3)), kind="integrated")  # type: ignore[arg-type]


def test_position_only_measurements() -> None:
    pose = np.array([[1.0, 2.0, np.nan], [1.0, 2.0, 0.5]])
    cov = np.tile(np.eye(3), (2, 1, 1))
    cov[0, 2, :] = np.nan
    cov[0, :, 2] = np.nan
    m = Measurements(np.array([10, 20]), pose, cov)
    assert m.has_heading.tolist() == [False, True]
    cov[1, 2, 2] = np.nan
    with pytest.raises(DataError, match="row 1"):
        Measurements(np.array([10, 20]), pose, cov)


def test_estimates_status_checked() -> None:
    with pytest.raises(DataError, match="unknown status"):
        Estimates(np.array([1]), np.zeros((1, 3)), np.zeros((1, 3, 3)), ("ok",))


def test_interpolate_poses_refuses_extrapolation_and_gaps() -> None:
    s = PoseSeries(np.array([0, 10, 1000]), np.array([[0.0, 0, 3.0], [1.0, 0, -3.0], [2.0, 0, 0.0]]))
    mid = interpolate_poses(s, np.array([5]))
    np.testing.assert_allclose(mid[0, :2], [0.5, 0.0])
    assert abs(abs(mid[0, 2]) - np.pi) < 1e-9
    np.testing.assert_allclose(interpolate_poses(s, np.array([1000]), max_gap_us=100), [[2.0, 0, 0]])
    with pytest.raises(DataError, match="outside the coverage"):
        interpolate_poses(s, np.array([1001]))
    with pytest.raises(DataError, match="gap"):
        interpolate_poses(s, np.array([500]), max_gap_us=100)
