"""The one gap rule of every error against ground truth (relocalize.evaluation.coverage)."""

from __future__ import annotations

import numpy as np
import pytest

from relocalize.errors import DataError
from relocalize.evaluation import reference_at, reference_coverage
from relocalize.types import PoseSeries, interpolate_poses


def _reference() -> PoseSeries:
    # Rows every 0.1 s, a 3 s hole between 2.0 s and 5.0 s.
    t = np.concatenate([np.arange(0, 2_000_001, 100_000), np.arange(5_000_000, 8_000_001, 100_000)])
    pose = np.column_stack([t / 1e6, np.zeros(t.size), np.zeros(t.size)])
    return PoseSeries(t.astype(np.int64), pose, name="groundtruth")


def test_coverage_is_what_interpolate_poses_accepts() -> None:
    ref = _reference()
    rng = np.random.default_rng(3)
    q = np.concatenate([rng.integers(-500_000, 8_500_000, 400), ref.utime[[0, 20, 21, -1]]]).astype(np.int64)
    cov = reference_coverage(ref, q, max_gap_us=1_000_000)
    for i, u in enumerate(q):
        try:
            interpolate_poses(ref, np.array([u]), max_gap_us=1_000_000)
            accepted = True
        except DataError:
            accepted = False
        assert accepted == bool(cov.covered[i]), int(u)
    assert np.array_equal(cov.outside, (q < 0) | (q > 8_000_000))
    assert np.array_equal(cov.in_gap, (q > 2_000_000) & (q < 5_000_000))
    # A query exactly at a row on either side of the hole is covered.
    assert cov.covered[-3] and cov.covered[-2]


def test_reference_at_scores_only_covered_frames_and_counts_the_rest() -> None:
    ref = _reference()
    q = np.array([-1, 1_500_000, 2_500_000, 4_999_999, 5_000_000, 9_000_000], dtype=np.int64)
    series, cov = reference_at(ref, q, max_gap_us=1_000_000)
    assert series.utime.tolist() == [1_500_000, 5_000_000]
    np.testing.assert_allclose(series.pose[:, 0], [1.5, 5.0])
    assert cov.counts() == {"scored": 2, "groundtruth_gap": 2, "outside_groundtruth": 2}
    wide, wide_cov = reference_at(ref, q, max_gap_us=3_000_000)
    assert len(wide) == 4 and wide_cov.counts()["groundtruth_gap"] == 0
    assert wide.pose[1, 0] == pytest.approx(2.5)  # interpolated across the allowed gap


def test_empty_and_single_row_references() -> None:
    q = np.array([0, 10], dtype=np.int64)
    empty = PoseSeries(np.zeros(0, np.int64), np.zeros((0, 3)))
    assert reference_coverage(empty, q, max_gap_us=1).counts() == {
        "scored": 0,
        "groundtruth_gap": 0,
        "outside_groundtruth": 2,
    }
    single = PoseSeries(np.array([10]), np.array([[1.0, 2.0, 0.0]]))
    series, cov = reference_at(single, q, max_gap_us=1)
    assert series.utime.tolist() == [10] and cov.outside.tolist() == [True, False]
