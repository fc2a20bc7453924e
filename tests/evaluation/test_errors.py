"""Per-frame errors against ground truth under the gap rule (relocalize.evaluation.frame_errors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from relocalize.errors import DataError
from relocalize.evaluation import NOT_SCORED_REASONS, frame_errors
from relocalize.types import PoseSeries

NAN = float("nan")


def _groundtruth() -> PoseSeries:
    # x = t (m per s), heading 3.1 rad throughout; rows at 0, 1, 2 s, then a 3 s hole, then 5, 6 s.
    t = np.array([0, 1_000_000, 2_000_000, 5_000_000, 6_000_000], dtype=np.int64)
    return PoseSeries(t, np.column_stack([t / 1e6, np.zeros(5), np.full(5, 3.1)]), name="groundtruth")


UTIME = np.array([500_000, 1_000_000, 1_500_000, 3_000_000, 5_000_000, 7_000_000], dtype=np.int64)
POSE = np.array(
    [
        [3.5, 4.0, 3.3],  # truth (0.5, 0, 3.1): error (3, 4, 0.2), 5 m
        [NAN, NAN, NAN],  # no estimate
        [1.5, -2.0, -3.1],  # truth (1.5, 0, 3.1): 2 m, heading across ±π: 2π − 6.2 rad
        [3.0, 0.0, 3.1],  # inside the 3 s hole
        [5.0, 1.0, NAN],  # at a row: 1 m, no heading
        [7.0, 0.0, 3.1],  # after the last row
    ]
)


def test_errors_by_hand_with_a_groundtruth_gap() -> None:
    e = frame_errors(_groundtruth(), UTIME, POSE, max_gap_us=1_000_000)
    assert e.scored.tolist() == [True, False, True, False, True, False]
    assert e.counts() == {"scored": 3, "outside_groundtruth": 1, "groundtruth_gap": 1, "no_estimate": 1}
    reasons = e.not_scored()
    assert tuple(reasons) == NOT_SCORED_REASONS
    assert np.flatnonzero(reasons["outside_groundtruth"]).tolist() == [5]
    assert np.flatnonzero(reasons["groundtruth_gap"]).tolist() == [3]
    assert np.flatnonzero(reasons["no_estimate"]).tolist() == [1]
    wrapped = 2 * math.pi - 6.2
    np.testing.assert_allclose(e.position_m, [5.0, NAN, 2.0, NAN, 1.0, NAN], rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(e.heading_rad, [0.2, NAN, wrapped, NAN, NAN, NAN], rtol=1e-9, equal_nan=True)
    np.testing.assert_allclose(e.error[0], [3.0, 4.0, 0.2], rtol=1e-12)
    np.testing.assert_allclose(e.error[2], [0.0, -2.0, wrapped], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(e.truth[4], [5.0, 0.0, 3.1])
    assert np.all(np.isnan(e.truth[~e.scored])) and np.all(np.isnan(e.error[~e.scored]))
    np.testing.assert_array_equal(e.estimate, POSE)  # as given, not overwritten


def test_the_gap_rule_is_explicit() -> None:
    gt = _groundtruth()
    for rule in (None, 3_000_000):  # no limit, or a 3 s gap allowed (the rule is "more than")
        e = frame_errors(gt, UTIME, POSE, max_gap_us=rule)
        assert e.counts()["groundtruth_gap"] == 0 and e.scored[3]
        assert e.position_m[3] == pytest.approx(0.0, abs=1e-12)  # truth at 3 s is x = 3 on the line
    # A frame without an estimate inside the hole is counted once, by the ground truth's reason.
    pose = POSE.copy()
    pose[3] = NAN
    assert frame_errors(gt, UTIME, pose, max_gap_us=1_000_000).counts() == {
        "scored": 3,
        "outside_groundtruth": 1,
        "groundtruth_gap": 1,
        "no_estimate": 1,
    }


def test_scored_series_and_bad_input() -> None:
    gt = _groundtruth()
    keep = np.array([0, 2, 3])  # every scored frame with a heading, plus one in the hole
    est, truth = frame_errors(gt, UTIME[keep], POSE[keep], max_gap_us=1_000_000).scored_series("online")
    assert est.name == "online" and est.utime.tolist() == [500_000, 1_500_000]
    np.testing.assert_allclose(truth.pose[:, 0], [0.5, 1.5])
    with pytest.raises(DataError, match="pose row 2 is not finite"):
        frame_errors(gt, UTIME, POSE, max_gap_us=1_000_000).scored_series()  # the 5 s frame has no heading
    with pytest.raises(DataError, match=r"expected \(M,\) times and \(M, 3\) poses, got \(6,\) and \(6, 2\)"):
        frame_errors(gt, UTIME, POSE[:, :2], max_gap_us=None)
    empty = PoseSeries(np.zeros(0, np.int64), np.zeros((0, 3)), name="groundtruth")
    assert frame_errors(empty, UTIME, POSE, max_gap_us=None).counts()["outside_groundtruth"] == 6
