"""Kidnap-recovery metrics: did the online estimate find the robot again after each teleport, and when.

An event (a teleport at ``utime``) is **recovered** at the first online estimate after it that is within
``position_tolerance_m`` and ``heading_tolerance_deg`` of the truth and stays so for ``hold_s``: every
estimate in [t_r, t_r + hold] is within tolerance, and the estimates reach t_r + hold (or a later estimate
outside tolerance comes only after it). It must happen within ``give_up_s`` of the event and before the
next event; otherwise the event is "gave up" (give_up_s passed) or "interrupted" (the next event or the end
of the log came first). Time to recover is t_r − t_event; distance to recover is the ground-truth path
length travelled in that time. Estimate rows without an estimate (NaN) count as not within tolerance;
rows outside the ground truth's coverage (its span, and with ``max_gap_us`` its gaps) are not judged. The
errors are :func:`relocalize.evaluation.frame_errors`'.

False alarms (:func:`kidnap_detections`) are onsets of the ``kidnap`` status that no event explains.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.evaluation.errors import frame_errors
from relocalize.types import Estimates, FloatArray, IntArray, PoseSeries, interpolate_poses


@dataclass(frozen=True)
class EventRecovery:
    """Recovery after one event.

    Attributes:
        event_utime: µs.
        recovered: True when recovered within the give-up time and before the next event.
        outcome: ``"recovered"``, ``"gave up"`` or ``"interrupted"``.
        recovery_utime: t_r, or None.
        time_to_recover_s: t_r − t_event in s (NaN when not recovered).
        distance_to_recover_m: ground-truth path length from the event to t_r (NaN when not recovered).
    """

    event_utime: int
    recovered: bool
    outcome: str
    recovery_utime: int | None
    time_to_recover_s: float
    distance_to_recover_m: float

    def as_dict(self) -> dict[str, object]:
        return {
            "event_utime": self.event_utime,
            "recovered": self.recovered,
            "outcome": self.outcome,
            "recovery_utime": self.recovery_utime,
            "time_to_recover_s": None if np.isnan(self.time_to_recover_s) else self.time_to_recover_s,
            "distance_to_recover_m": None
            if np.isnan(self.distance_to_recover_m)
            else self.distance_to_recover_m,
        }


@dataclass(frozen=True)
class RecoveryResult:
    """Per-event recoveries and a summary.

    Attributes:
        events: one :class:`EventRecovery` per event, in time order.
        position_tolerance_m, heading_tolerance_deg, hold_s, give_up_s: the criteria used.
    """

    events: tuple[EventRecovery, ...]
    position_tolerance_m: float
    heading_tolerance_deg: float
    hold_s: float
    give_up_s: float

    @property
    def success_rate(self) -> float:
        """Fraction of events recovered (NaN without events)."""
        return float(np.mean([e.recovered for e in self.events])) if self.events else float("nan")

    def as_dict(self) -> dict[str, object]:
        times = [e.time_to_recover_s for e in self.events if e.recovered]
        return {
            "criteria": {
                "position_tolerance_m": self.position_tolerance_m,
                "heading_tolerance_deg": self.heading_tolerance_deg,
                "hold_s": self.hold_s,
                "give_up_s": self.give_up_s,
            },
            "n_events": len(self.events),
            "n_recovered": int(sum(e.recovered for e in self.events)),
            "success_rate": None if not self.events else self.success_rate,
            "median_time_to_recover_s": float(np.median(times)) if times else None,
            "events": [e.as_dict() for e in self.events],
        }


def _path_length(truth: PoseSeries, start: int, end: int) -> float:
    """Ground-truth path length between two utimes (interpolated endpoints)."""
    inner = (truth.utime > start) & (truth.utime < end)
    times = np.concatenate([[start], truth.utime[inner], [end]]).astype(np.int64)
    xy = interpolate_poses(truth, times)[:, :2]
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def _within(
    est_pose: FloatArray,
    utime: IntArray,
    truth: PoseSeries,
    pos_tol: float,
    head_tol_rad: float,
    max_gap_us: int | None,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(good, judged) per estimate row."""
    errors = frame_errors(truth, utime, est_pose, max_gap_us=max_gap_us)
    with np.errstate(invalid="ignore"):  # NaN (no estimate, no heading) compares False
        good = (errors.position_m <= pos_tol) & (errors.heading_rad <= head_tol_rad)
    return good, errors.coverage.covered


def _first_recovery(t: IntArray, good: NDArray[np.bool_], hold_us: int, latest_start: int) -> int | None:
    """Index of the first good row (at or before ``latest_start``) whose hold window is all good.

    ``t`` and ``good`` are the rows of one event's window. A start t_k holds when the first bad row after
    it comes later than t_k + hold, or, with no bad row after it, when the rows reach t_k + hold.
    """
    bad_times = t[~good]
    reaches = t[-1] >= t + hold_us
    if bad_times.size:
        nxt = np.searchsorted(bad_times, t, side="right")
        next_bad = bad_times[np.minimum(nxt, bad_times.size - 1)]
        holds = np.where(nxt < bad_times.size, next_bad > t + hold_us, reaches)
    else:
        holds = reaches
    ok = np.flatnonzero(good & holds & (t <= latest_start))
    return int(ok[0]) if ok.size else None


def recovery_after_events(
    estimates: PoseSeries | Estimates,
    truth: PoseSeries,
    event_utime: IntArray,
    *,
    position_tolerance_m: float = 5.0,
    heading_tolerance_deg: float = 10.0,
    hold_s: float = 10.0,
    give_up_s: float = 120.0,
    max_gap_us: int | None = None,
) -> RecoveryResult:
    """Recovery after each event (see the module docstring for the exact criteria).

    Args:
        estimates: online estimates, one row per frame (NaN rows = no estimate yet).
        truth: ground truth.
        event_utime: (K,) µs, non-decreasing.
        position_tolerance_m: distance to the truth that counts as found again.
        heading_tolerance_deg: heading difference that counts as found again.
        hold_s: how long the estimate must stay within tolerance.
        give_up_s: the time after which an event counts as not recovered.
        max_gap_us: the gap rule: rows in a ground-truth gap longer than this (µs) are not judged
            (None: every row inside the ground truth's span is).
    """
    events = np.asarray(event_utime, dtype=np.int64).reshape(-1)
    if events.size > 1 and np.any(np.diff(events) < 0):
        raise DataError("recovery: event utimes must be non-decreasing")
    if len(truth) == 0:
        raise DataError("recovery: the ground truth is empty")
    t, pose = estimates.utime, estimates.pose
    good, judged = _within(
        pose, t, truth, position_tolerance_m, np.radians(heading_tolerance_deg), max_gap_us
    )
    hold_us, give_up_us = round(hold_s * 1e6), round(give_up_s * 1e6)
    out = []
    for k, te in enumerate(events.tolist()):
        t_next = int(events[k + 1]) if k + 1 < events.size else np.iinfo(np.int64).max
        rows = np.flatnonzero((t > te) & (t < t_next) & judged)
        found = _first_recovery(t[rows], good[rows], hold_us, te + give_up_us) if rows.size else None
        tr = int(t[rows[found]]) if found is not None else None
        if tr is not None:
            end = min(tr, int(truth.utime[-1]))
            dist = _path_length(truth, max(te, int(truth.utime[0])), end)
            out.append(EventRecovery(te, True, "recovered", tr, (tr - te) * 1e-6, dist))
            continue
        last_seen = int(t[rows[-1]]) if rows.size else te
        outcome = "gave up" if last_seen - te >= give_up_us else "interrupted"
        out.append(EventRecovery(te, False, outcome, None, float("nan"), float("nan")))
    return RecoveryResult(tuple(out), position_tolerance_m, heading_tolerance_deg, hold_s, give_up_s)


@dataclass(frozen=True, eq=False)
class DetectionResult:
    """Kidnap detections against true events.

    Attributes:
        detected: (K,) an alarm onset within ``window_s`` after each event.
        detection_delay_s: (K,) time from the event to that onset (NaN when not detected).
        false_alarm_utime: onsets of the ``kidnap`` status that no event explains.
        window_s: the window used.
    """

    detected: NDArray[np.bool_]
    detection_delay_s: FloatArray
    false_alarm_utime: IntArray
    window_s: float

    @property
    def false_alarms(self) -> int:
        return int(self.false_alarm_utime.shape[0])

    def as_dict(self) -> dict[str, object]:
        return {
            "window_s": self.window_s,
            "n_events": int(self.detected.shape[0]),
            "n_detected": int(np.sum(self.detected)),
            "detection_delay_s": [None if np.isnan(d) else float(d) for d in self.detection_delay_s],
            "false_alarms": self.false_alarms,
        }


def kidnap_detections(
    estimates: Estimates, event_utime: IntArray, *, window_s: float = 30.0
) -> DetectionResult:
    """Match onsets of the ``kidnap`` status (a row with it after a row without) to events.

    An event is detected by the first onset in [t_event, t_event + window]; every onset that falls in no
    event's window is a false alarm.
    """
    events = np.asarray(event_utime, dtype=np.int64).reshape(-1)
    flag = np.array([s == "kidnap" for s in estimates.status], dtype=bool)
    onset = flag & ~np.concatenate([[False], flag[:-1]])
    onset_t = estimates.utime[onset]
    window_us = round(window_s * 1e6)
    detected = np.zeros(events.shape, dtype=bool)
    delay = np.full(events.shape, np.nan)
    explained = np.zeros(onset_t.shape, dtype=bool)
    for k, te in enumerate(events.tolist()):
        inside = (onset_t >= te) & (onset_t <= te + window_us)
        explained |= inside
        if np.any(inside):
            detected[k] = True
            delay[k] = (int(onset_t[np.flatnonzero(inside)[0]]) - te) * 1e-6
    return DetectionResult(detected, delay, onset_t[~explained], window_s)
