"""Kidnap-recovery metrics on hand-made estimate tracks."""

from __future__ import annotations

import numpy as np
import pytest

from relocalize.evaluation import kidnap_detections, recovery_after_events
from relocalize.types import Estimates, PoseSeries

S = 1_000_000


def _truth(duration_s: int = 500) -> PoseSeries:
    """1 m/s along x, 10 Hz."""
    t = np.arange(duration_s * 10 + 1, dtype=np.int64) * (S // 10)
    return PoseSeries(t, np.c_[t / S, np.zeros(t.size), np.zeros(t.size)], name="truth")


def _track(truth: PoseSeries, off: list[tuple[float, float, np.ndarray]]) -> PoseSeries:
    """Estimates equal to the truth plus an offset (x, y, θ) in each [start_s, end_s)."""
    pose = truth.pose.copy()
    for start, end, delta in off:
        rows = (truth.utime >= start * S) & (truth.utime < end * S)
        pose[rows] += delta
    return PoseSeries(truth.utime, pose, name="online")


FAR = np.array([50.0, 0.0, 0.0])


def test_recovery_time_distance_hold_and_give_up() -> None:
    truth = _truth()
    track = _track(
        truth,
        [
            (100, 130, FAR),  # event 1: back at 130 s
            (200, 210, FAR),  # event 2: close at 210 s, off again 215–230 s, then back for good
            (215, 230, FAR),
            (300, 500, FAR),  # event 3: never back
        ],
    )
    events = np.array([100, 200, 300], dtype=np.int64) * S
    result = recovery_after_events(track, truth, events)
    e1, e2, e3 = result.events
    assert e1.recovered and e1.recovery_utime == 130 * S
    assert e1.time_to_recover_s == pytest.approx(30.0)
    assert e1.distance_to_recover_m == pytest.approx(30.0)
    assert e2.recovered and e2.recovery_utime == 230 * S  # 210–215 s did not hold for 10 s
    assert not e3.recovered and e3.outcome == "gave up" and np.isnan(e3.time_to_recover_s)
    assert result.success_rate == pytest.approx(2 / 3)
    summary = result.as_dict()
    assert summary["n_recovered"] == 2 and summary["median_time_to_recover_s"] == pytest.approx(30.0)
    # With a shorter hold the 210 s visit counts; a 20 s give-up makes event 1 fail.
    assert recovery_after_events(track, truth, events, hold_s=4.0).events[1].recovery_utime == 210 * S
    assert not recovery_after_events(track, truth, events, give_up_s=20.0).events[0].recovered


def test_heading_tolerance_missing_estimates_and_interruption() -> None:
    truth = _truth(200)
    turned = _track(truth, [(50, 200, np.array([0.0, 0.0, np.radians(20.0)]))])
    result = recovery_after_events(turned, truth, np.array([50 * S]))
    assert not result.events[0].recovered
    loose = recovery_after_events(turned, truth, np.array([50 * S]), heading_tolerance_deg=25.0)
    assert loose.events[0].recovered and loose.events[0].recovery_utime == 50 * S + S // 10
    pose = truth.pose.copy()
    pose[(truth.utime > 20 * S) & (truth.utime < 40 * S)] = np.nan  # no estimate yet: not recovered
    blank = PoseSeries(truth.utime, np.nan_to_num(pose, nan=1e6), name="blank")
    assert recovery_after_events(blank, truth, np.array([20 * S])).events[0].recovery_utime == 40 * S
    off = _track(truth, [(10, 200, FAR)])
    two = recovery_after_events(off, truth, np.array([10, 60], dtype=np.int64) * S)
    assert two.events[0].outcome == "interrupted"  # the next event came first
    assert two.events[1].outcome == "gave up"  # 140 s off, more than 120 s


def test_nan_rows_of_estimates_count_as_not_recovered() -> None:
    truth = _truth(100)
    pose = truth.pose.copy()
    pose[(truth.utime > 10 * S) & (truth.utime < 30 * S)] = np.nan
    est = Estimates(truth.utime, pose, np.zeros((len(truth), 3, 3)), ("used",) * len(truth))
    result = recovery_after_events(est, truth, np.array([10 * S]))
    assert result.events[0].recovery_utime == 30 * S


def test_kidnap_detections_and_false_alarms() -> None:
    t = np.arange(100, dtype=np.int64) * S
    status = ["used"] * 100
    for k in (12, 13, 14, 50, 80, 81):
        status[k] = "kidnap"
    est = Estimates(t, np.zeros((100, 3)), np.zeros((100, 3, 3)), tuple(status))
    result = kidnap_detections(est, np.array([10, 70], dtype=np.int64) * S, window_s=20.0)
    np.testing.assert_array_equal(result.detected, [True, True])
    np.testing.assert_allclose(result.detection_delay_s, [2.0, 10.0])
    assert result.false_alarms == 1 and result.false_alarm_utime.tolist() == [50 * S]
    assert result.as_dict()["n_detected"] == 2


def test_long_session_with_noisy_estimates() -> None:
    """50,000 frames, estimates flickering in and out of tolerance: the first 10 s-stable return counts."""
    truth = _truth(5000)
    rng = np.random.default_rng(0)
    pose = truth.pose.copy()
    flicker = (truth.utime > 1000 * S) & (truth.utime < 1100 * S) & (rng.random(len(truth)) < 0.3)
    pose[flicker, 0] += 20.0
    pose[(truth.utime > 1000 * S) & (truth.utime < 1030 * S), 0] += 20.0
    track = PoseSeries(truth.utime, pose, name="online")
    event = recovery_after_events(track, truth, np.array([1000 * S])).events[0]
    bad_after = truth.utime[flicker | ((truth.utime > 1000 * S) & (truth.utime < 1030 * S))]
    assert event.recovered and event.recovery_utime is not None
    assert event.recovery_utime > bad_after.max() - 10 * S  # no bad frame within its 10 s hold
    assert not np.any((bad_after >= event.recovery_utime) & (bad_after <= event.recovery_utime + 10 * S))


def test_rows_in_a_groundtruth_gap_are_judged_only_without_a_gap_rule() -> None:
    full = _truth(300)
    track = _track(full, [(100, 130, FAR)])  # back on the truth at 130 s, inside the hole below
    keep = (full.utime <= 110 * S) | (full.utime >= 140 * S)
    holed = PoseSeries(full.utime[keep], full.pose[keep], name="truth")
    events = np.array([100 * S])
    assert recovery_after_events(track, holed, events).events[0].recovery_utime == 130 * S
    ruled = recovery_after_events(track, holed, events, max_gap_us=S).events[0]
    assert ruled.recovered and ruled.recovery_utime == 140 * S  # the first judged row after the hole
