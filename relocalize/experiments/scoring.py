"""The sweep's default run function: replay a task's session with its config and score the replay.

:func:`replay_run` is what a sweep runs unless given another run function; :func:`error_metrics` turns
one replay into the metric columns of its result row (:data:`relocalize.experiments.runner.METRIC_COLUMNS`).
The replay and the readers are imported inside the functions: a sweep with its own run function (the
tests') never loads them.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from relocalize.errors import MissingInputError
from relocalize.evaluation.coverage import DEFAULT_MAX_GROUNDTRUTH_GAP_US
from relocalize.evaluation.errors import frame_errors
from relocalize.evaluation.statistics import compute_statistics
from relocalize.experiments.sweep import RunTask
from relocalize.types import (
    Estimates,
    FloatArray,
    IntArray,
    Measurements,
    PoseSeries,
    Session,
)


def error_metrics(
    online: Estimates,
    groundtruth: PoseSeries,
    *,
    smoothed: PoseSeries | None = None,
    start_utime: int | None = None,
    threshold_m: float = 5.0,
    max_gap_us: int | None = DEFAULT_MAX_GROUNDTRUTH_GAP_US,
) -> dict[str, Any]:
    """The metric columns of one run from its online estimates, smoothed poses and ground truth.

    Errors are position errors (m) in the log's world frame, without alignment (a localization is
    judged in the map's own frame), at each estimate's time; ground truth is interpolated there
    (:func:`relocalize.evaluation.frame_errors`, the replay's error), and frames outside its span or
    inside a gap longer than ``max_gap_us`` are left out. A frame without an online estimate counts as not
    converged. The convergence time is the first time from which the online error stays below
    ``threshold_m`` to the end, in seconds after ``start_utime`` (default: the first frame).

    Args:
        online: the online estimates, one row per measurement frame.
        groundtruth: true poses.
        smoothed: the smoothed trajectory, or None.
        start_utime: reference time of the convergence time (the first measurement).
        threshold_m: the convergence threshold.
        max_gap_us: the gap rule (µs; the replay's ``max_groundtruth_gap_s``; None: no limit).
    """
    row: dict[str, Any] = {"frames": len(online)}
    utime, err, herr = _errors_at(online.utime, online.pose, groundtruth, max_gap_us)
    row.update(_stats("online", err[np.isfinite(err)]))
    if smoothed is not None and len(smoothed):
        _, serr, _ = _errors_at(smoothed.utime, smoothed.pose, groundtruth, max_gap_us)
        row.update(_stats("smoothed", serr[np.isfinite(serr)]))
    if err.size:
        row["final_error_m"] = float(err[-1])
        row["final_heading_error_deg"] = float(np.degrees(herr[-1]))
        bad = ~(err < threshold_m)  # NaN (no estimate) is not converged
        if bad[-1]:
            row["converged"] = False
        else:
            k = int(np.flatnonzero(bad)[-1]) + 1 if bad.any() else 0
            t0 = int(online.utime[0]) if start_utime is None else int(start_utime)
            row["converged"] = True
            row["convergence_time_s"] = max(0.0, (int(utime[k]) - t0) / 1e6)
    return row


def _errors_at(
    utime: IntArray, pose: FloatArray, groundtruth: PoseSeries, max_gap_us: int | None
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Times, position and absolute heading errors of the frames the ground truth covers (NaN where a
    frame has no estimate)."""
    errors = frame_errors(groundtruth, utime, pose, max_gap_us=max_gap_us)
    judged = errors.coverage.covered
    return utime[judged], errors.position_m[judged], errors.heading_rad[judged]


def _stats(prefix: str, err: FloatArray) -> dict[str, float]:
    """ATE statistics with evo's definitions (no alignment), or nothing for no frames."""
    if err.size == 0:
        return {}
    st = compute_statistics(err, what=f"{prefix} position errors")
    return {f"{prefix}_ate_{k}_m": float(st[k]) for k in ("rmse", "mean", "median", "max", "std")}


def replay_run(task: RunTask) -> dict[str, Any]:
    """The default run function: replay the task's session with its config and score it.

    The session and measurements are loaded once per worker process (:func:`load_inputs`) and reused
    by every run on them. Files are written only when the task asks for some (``task.outputs``).

    Raises:
        MissingInputError: the session has no ground truth to score against, or no measurements.
    """
    from relocalize.config import from_dict
    from relocalize.replay import ReplayConfig, replay, write_outputs

    session, measurements = load_inputs(task.root, task.session, task.measurements)
    if session.groundtruth is None:
        raise MissingInputError(f"session {session.name} under {task.root} has no ground truth to score")
    config = from_dict(ReplayConfig, {**task.config, "outputs": list(task.outputs), "progress": False})
    result = replay(session, measurements, config)
    if task.outputs and task.out_dir is not None:
        write_outputs(result, Path(task.out_dir), task.outputs)
    coverage = result.groundtruth_coverage  # the replay's gap rule, as metrics.json records it
    return error_metrics(
        result.online,
        session.groundtruth,
        smoothed=result.smoothed,
        start_utime=int(result.measurements.utime[0]) if len(result.measurements) else None,
        threshold_m=task.convergence_threshold_m,
        max_gap_us=coverage.max_gap_us if coverage is not None else DEFAULT_MAX_GROUNDTRUTH_GAP_US,
    )


@functools.lru_cache(maxsize=2)
def load_inputs(root: str, session: str | None, measurements: str) -> tuple[Session, Measurements]:
    """A session and its measurements, read once per process (cached by root, session and source).

    Args:
        root: the NCLT-layout root.
        session: the session name, or None for the only one under root.
        measurements: ``"session"`` (the session's own ``measurements_<date>.csv``) or a file path.
    """
    from relocalize.io.csvfiles import read_measurements
    from relocalize.io.nclt import read_session

    s = read_session(root, session)
    if measurements == "session":
        if s.measurements is None:
            raise MissingInputError(f"session {s.name} under {root} has no measurements_{s.name}.csv")
        return s, s.measurements
    return s, read_measurements(measurements).measurements
