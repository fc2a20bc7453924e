from __future__ import annotations

import numpy as np
import pytest

from relocalize.errors import DataError
from relocalize.types import (
    Estimates,
    MeasurementModes,
    Measurements,
    Odometry,
    PoseSeries,
    in_gaps,
    interpolate_poses,
)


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


def _modes(rows: list[int], modes: list[int], weights: list[float]) -> MeasurementModes:
    m = len(rows)
    pose = np.column_stack([np.arange(m, dtype=float), np.zeros(m), np.zeros(m)])
    return MeasurementModes(
        np.array(rows), np.array(modes), np.array(weights), pose, np.tile(np.eye(3), (m, 1, 1))
    )


def test_measurement_modes_group_count_and_slice_with_their_measurements() -> None:
    modes = _modes([0, 0, 2, 2, 2], [0, 1, 0, 1, 2], [0.6, 0.3, 0.5, 0.25, 0.25])
    n = 3
    meas = Measurements(
        np.arange(n, dtype=np.int64) * 100, np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)), modes=modes
    )
    assert meas.modes is not None
    assert meas.modes.count(n).tolist() == [2, 0, 3]
    assert meas.modes.of(2) == slice(2, 5) and meas.modes.of(1) == slice(2, 2)
    tail = meas.slice(slice(1, 3))
    assert tail.modes is not None
    assert tail.modes.row.tolist() == [1, 1, 1]
    assert tail.modes.pose[:, 0].tolist() == [2.0, 3.0, 4.0]
    assert Measurements(meas.utime, meas.pose, meas.covariance).modes is None


@pytest.mark.parametrize(
    ("rows", "modes", "weights", "message"),
    [
        ([1, 0], [0, 0], [0.5, 0.5], "grouped by measurement"),
        ([0, 0], [0, 2], [0.5, 0.5], "expected mode 1"),
        ([0, 0], [0, 1], [0.7, 0.6], "sum to 1.3"),
        ([0], [0], [0.0], "weight must be in"),
        ([0] * 9, list(range(9)), [0.1] * 9, "more than 8 modes"),
    ],
)
def test_measurement_modes_refuse_a_malformed_table(
    rows: list[int], modes: list[int], weights: list[float], message: str
) -> None:
    with pytest.raises(DataError, match=message):
        _modes(rows, modes, weights)


def test_a_mode_of_a_measurement_that_does_not_exist_is_refused() -> None:
    with pytest.raises(DataError, match="belongs to measurement 3; there are 2"):
        Measurements(
            np.array([0, 1], dtype=np.int64),
            np.zeros((2, 3)),
            np.tile(np.eye(3), (2, 1, 1)),
            modes=_modes([3], [0], [1.0]),
        )


def test_in_gaps_marks_queries_between_rows_too_far_apart() -> None:
    t = np.array([0, 10, 20, 100, 110], dtype=np.int64)  # one gap of 80 between rows 2 and 3
    q = np.array([5, 20, 21, 50, 99, 100, 105], dtype=np.int64)
    assert in_gaps(t, q, 50).tolist() == [False, False, True, True, True, False, False]
    assert not in_gaps(t, q, 80).any()  # a gap of exactly the limit is allowed
    assert not in_gaps(t[:1], q, 1).any()  # one row has no gap
