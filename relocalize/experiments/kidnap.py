"""The kidnapped-robot experiment (Fox, Burgard & Thrun 1999): random teleports, recovery per strategy.

Protocol: synthetic sessions (made in memory; no image is rendered — the regressor simulator works from
ground truth) carry the robot to a random place every ``piece_s`` seconds without odometry noticing
(:mod:`relocalize.synth.kidnap`). Each session is replayed with each strategy; an event counts as
**recovered** when the online estimate comes within ``position_tolerance_m`` and ``heading_tolerance_deg``
of the truth and stays there for ``hold_s``, within ``give_up_s`` of the teleport
(:func:`relocalize.evaluation.recovery_after_events`). Teleports into the featureless field are reported
apart. Kidnap-free sessions (same simulator, gross outliers on) give the false kidnap declarations per
km; look-alike confusions of the regressor are counted apart, and a second pass with them switched off
isolates the gross outliers.

Per run: one row per event (``events.csv``) and one per (session, strategy) (``runs.csv``), appended as
sessions finish (:class:`~relocalize.experiments.results.ResultStore`, the sweep's cell format);
:func:`summarize` turns them into the per-strategy table (``summary.json``). Sessions are submitted
through an executor (:mod:`relocalize.experiments.executors`): a session that raises, or whose worker
process dies, is reported and the others go on; an interrupted study continues with ``resume`` (the
sessions whose run rows are all recorded are kept, the rows of a session cut short are dropped and the
session is replayed again).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.config import dumps_toml, to_dict
from relocalize.errors import ConfigError, InputFormatError
from relocalize.evaluation import frame_errors, kidnap_detections, recovery_after_events
from relocalize.experiments.executors import Executor, Job, LocalExecutor, SerialExecutor
from relocalize.experiments.kidnap_summary import KIDNAP_SETS, summarize
from relocalize.experiments.kidnap_summary import markdown_table as markdown_table  # for the pipelines
from relocalize.experiments.results import (
    Cell,
    ResultStore,
    TableSchema,
    drop_partial_line,
    keep_rows,
    read_table,
    typed,
)
from relocalize.experiments.results import write_table as write_table  # the study's tables, for pipelines
from relocalize.io.atomic import write_text_atomic
from relocalize.replay import ReplayConfig, replay
from relocalize.synth import (
    KidnapConfig,
    RegressorSimConfig,
    SynthConfig,
    World,
    make_session,
    make_world,
    simulate_measurements,
)
from relocalize.synth.session import session_dates
from relocalize.synth.world import REGION_NAMES
from relocalize.types import Estimates, PoseSeries, Session, interpolate_poses

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

EVENTS_CSV = "events.csv"
RUNS_CSV = "runs.csv"
SUMMARY_JSON = "summary.json"
CONFIG_TOML = "config.toml"

#: events.csv: one row per teleport of a run, typed.
EVENT_SCHEMA = TableSchema({
    "strategy": str, "set": str, "session": str, "event": int, "kind": str, "recovered": bool,
    "outcome": str, "time_to_recover_s": float, "distance_to_recover_m": float, "frames_to_recover": int,
    "detected": bool, "detection_delay_s": float, "landing_region": str,
})  # fmt: skip
#: runs.csv: one row per (session, set, strategy), typed.
RUN_SCHEMA = TableSchema({
    "strategy": str, "set": str, "session": str, "frames": int, "km": float, "events": int,
    "declared": int, "false_declarations": int, "false_ordinary": int, "false_featureless": int,
    "false_look_alike": int, "ate_outside_n": int, "ate_outside_sum_m": float,
    "ate_outside_sum_sq_m2": float, "ate_ordinary_n": int, "ate_ordinary_sum_m": float, "online_s": float,
})  # fmt: skip
EVENT_COLUMNS = EVENT_SCHEMA.columns
RUN_COLUMNS = RUN_SCHEMA.columns
#: Config keys that change no row: a study resumes with other values of them.
RESUMABLE_KEYS = ("workers",)


def study_replay_config() -> ReplayConfig:
    """The replay defaults of the study: only metrics, no final smoothing (online estimates are judged)."""
    base = ReplayConfig()
    return dataclasses.replace(
        base, outputs=("metrics",), backend=dataclasses.replace(base.backend, final_smoothing="none")
    )


def study_synth_config() -> SynthConfig:
    """The study's synthetic sessions with the simulator's look-alike runs on (a confident wrong place
    moving with the robot for tens of seconds, the true place as a secondary mode; docs/synthetic.md) in
    every set — the look-alike protocol, asked for with ``--set synth.regressor.look_alike_runs=true``
    (and ``synth.regressor.look_alike_run_modes=false`` for the single-mode variant). The study's
    default stays the simulator's default, off, so that the tables of docs/results.md reproduce."""
    base = SynthConfig()
    return dataclasses.replace(base, regressor=dataclasses.replace(base.regressor, look_alike_runs=True))


@dataclass(frozen=True)
class KidnapStudyConfig:
    """The experiment's size and criteria (keys settable with ``--set``; saved as config.toml).

    Attributes:
        seed: world and session seed.
        strategies: replay strategies compared.
        full_strategies: strategies run on the ``kidnap`` sessions and every kidnap-free session; the
            others run on the ``kidnap-long`` sessions and the first ``baseline_free_sessions``.
        kidnap_sessions: sessions with teleports every ``piece_s`` (the large set).
        kidnaps_per_session: teleports per session (both teleport sets).
        piece_s: driving time between teleports (s) of the large set: an event not recovered before the
            next teleport counts as failed ("interrupted"), which is stricter than the give-up time.
        long_kidnap_sessions: sessions with teleports every ``long_piece_s``, every strategy.
        long_piece_s: ≥ give_up_s + hold_s, so that a slow recovery (``none``) is seen.
        featureless_fraction: share of teleports aimed at the featureless field.
        free_sessions: kidnap-free sessions, replayed by the full strategies with look-alike confusions
            off (gross outliers on).
        free_duration_s: length of a kidnap-free session (s).
        look_alike_free_sessions: how many of them the full strategies also replay with the default
            simulator (look-alike confusions on).
        baseline_free_sessions: kidnap-free sessions of the other strategies (default simulator only).
        position_tolerance_m, heading_tolerance_deg, hold_s, give_up_s: the recovery criterion.
        first_session: sessions take the dates of the synthetic date sequence
            (:func:`relocalize.synth.session.session_dates`) from this index on, so that a second study
            can run on sessions that a first one did not (another study with the same counts and
            ``first_session`` replays the very same sessions).
        workers: worker processes (1: in this process).
        replay: the replay config the strategies start from (final smoothing off: only online
            estimates are judged).
        synth: the synthetic world and session config (``kidnap`` and ``route.duration_s`` are set per
            set; look-alike runs off unless asked for: :func:`study_synth_config`).
    """

    seed: int = 0
    strategies: tuple[str, ...] = ("none", "kernel", "gate", "robust", "detect")
    full_strategies: tuple[str, ...] = ("detect",)
    kidnap_sessions: int = 39
    kidnaps_per_session: int = 10
    piece_s: float = 45.0
    long_kidnap_sessions: int = 2
    long_piece_s: float = 132.0
    featureless_fraction: float = 0.2
    free_sessions: int = 21
    free_duration_s: float = 1450.0
    look_alike_free_sessions: int = 3
    baseline_free_sessions: int = 1
    position_tolerance_m: float = 5.0
    heading_tolerance_deg: float = 10.0
    hold_s: float = 10.0
    give_up_s: float = 120.0
    first_session: int = 0
    workers: int = 2
    replay: ReplayConfig = field(default_factory=lambda: study_replay_config())
    synth: SynthConfig = field(default_factory=SynthConfig)


def check_study(c: KidnapStudyConfig) -> None:
    """Raise :class:`ConfigError` for an inconsistent study config."""
    if not c.strategies:
        raise ConfigError("kidnap study: strategies must not be empty")
    for s in c.strategies:
        dataclasses.replace(c.replay, strategy=s).resolved()
    if min(c.kidnap_sessions, c.long_kidnap_sessions, c.free_sessions) < 0 or c.kidnaps_per_session < 1:
        raise ConfigError("kidnap study: session counts must be >= 0 and kidnaps_per_session >= 1")
    if c.workers < 1:
        raise ConfigError(f"kidnap study: workers must be >= 1, got {c.workers}")
    if c.first_session < 0:
        raise ConfigError(f"kidnap study: first_session must be >= 0, got {c.first_session}")


@dataclass(frozen=True)
class StudyTask:
    """One session of one set, replayed with some strategies."""

    set: str
    index: int
    date: str
    strategies: tuple[str, ...]


def tasks(c: KidnapStudyConfig) -> list[StudyTask]:
    """Every (set, session) task; a kidnap-free session's two passes share one task (one session)."""
    n_free = c.free_sessions
    n_k, n_l = c.kidnap_sessions, c.long_kidnap_sessions
    total = n_k + n_l + n_free
    dates = session_dates(c.synth, c.first_session + total)[c.first_session :] if total else ()
    full = tuple(s for s in c.strategies if s in c.full_strategies)
    out = [StudyTask("kidnap", i, dates[i], full) for i in range(n_k) if full]
    out += [StudyTask("kidnap-long", i, dates[n_k + i], c.strategies) for i in range(n_l)]
    for i in range(n_free):
        chosen = tuple(s for s in c.strategies if s in c.full_strategies or i < c.baseline_free_sessions)
        out.append(StudyTask("free", i, dates[n_k + n_l + i], chosen))
    return out


_WORLD: dict[tuple[int, str], World] = {}


def _world(c: KidnapStudyConfig) -> World:
    """The campus, made once per process."""
    key = (c.seed, repr(c.synth.world))
    if key not in _WORLD:
        _WORLD[key] = make_world(c.synth.world, c.seed)
    return _WORLD[key]


def make_task_session(c: KidnapStudyConfig, task: StudyTask) -> tuple[World, Session]:
    """The task's session (ground truth, odometry, events), without measurements or rendering."""
    world = _world(c)
    if task.set in KIDNAP_SETS:
        kc = dataclasses.replace(
            c.synth.kidnap, count=c.kidnaps_per_session, featureless_fraction=c.featureless_fraction
        )
        piece = c.piece_s if task.set == "kidnap" else c.long_piece_s
        duration = piece * (c.kidnaps_per_session + 1)
    else:
        kc = KidnapConfig(count=0)
        duration = c.free_duration_s
    synth = dataclasses.replace(
        c.synth, kidnap=kc, route=dataclasses.replace(c.synth.route, duration_s=duration)
    )
    return world, make_session(world, task.date, synth, c.seed, measurements=False)


def path_length_km(truth: PoseSeries, events_utime: NDArray[np.int64]) -> float:
    """Driven distance (km) of the ground truth, the teleport jumps left out."""
    step = np.hypot(*np.diff(truth.pose[:, :2], axis=0).T)
    jump = np.zeros(step.shape, dtype=bool)
    for te in events_utime.tolist():
        j = int(np.searchsorted(truth.utime, te))
        if 0 < j <= step.shape[0]:
            jump[j - 1] = True
    return float(np.sum(step[~jump])) / 1000.0


def recovery_windows(
    online: Estimates, events: list[tuple[int, int | None]], give_up_us: int
) -> NDArray[np.bool_]:
    """(N,) rows inside a recovery window: [event, recovery] or, unrecovered, [event, event + give-up]."""
    inside = np.zeros(len(online), dtype=bool)
    for te, tr in events:
        end = tr if tr is not None else te + give_up_us
        inside |= (online.utime >= te) & (online.utime <= end)
    return inside


def evaluate_run(
    c: KidnapStudyConfig, world: World, session: Session, online: Estimates, strategy: str, task: StudyTask
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Event rows and the run row of one replay."""
    truth = session.groundtruth
    assert truth is not None
    ev = session.events
    ev_utime = ev.utime if ev is not None else np.zeros(0, np.int64)
    kinds = ev.kind if ev is not None else ()
    rec = recovery_after_events(
        online, truth, ev_utime, position_tolerance_m=c.position_tolerance_m,
        heading_tolerance_deg=c.heading_tolerance_deg, hold_s=c.hold_s, give_up_s=c.give_up_s,
    )  # fmt: skip
    det = kidnap_detections(online, ev_utime, window_s=c.give_up_s)
    # Where each teleport set the robot down (the region 1 s later: it stands still after a teleport).
    landing_t = np.minimum(ev_utime + 1_000_000, truth.utime[-1])
    landing = (
        world.region_labels(interpolate_poses(truth, landing_t)[:, :2])
        if ev_utime.size
        else np.zeros(0, np.int64)
    )
    event_rows = []
    for i, e in enumerate(rec.events):
        frames = (
            int(np.sum((online.utime > e.event_utime) & (online.utime <= e.recovery_utime)))
            if e.recovery_utime is not None
            else None
        )
        event_rows.append(
            {
                "strategy": strategy, "set": task.set, "session": task.date, "event": i, "kind": kinds[i],
                "recovered": e.recovered, "outcome": e.outcome, "time_to_recover_s": e.time_to_recover_s,
                "distance_to_recover_m": e.distance_to_recover_m, "frames_to_recover": frames,
                "detected": bool(det.detected[i]), "detection_delay_s": float(det.detection_delay_s[i]),
                "landing_region": REGION_NAMES[int(landing[i])],
            }
        )  # fmt: skip
    false_t = det.false_alarm_utime
    regions = {name: 0 for name in REGION_NAMES}
    if false_t.size:
        inside = (false_t >= truth.utime[0]) & (false_t <= truth.utime[-1])
        labels = world.region_labels(interpolate_poses(truth, false_t[inside])[:, :2])
        for lab in labels.tolist():
            regions[REGION_NAMES[int(lab)]] += 1
    windows = recovery_windows(
        online, [(e.event_utime, e.recovery_utime) for e in rec.events], round(c.give_up_s * 1e6)
    )
    gap_us = round(c.replay.max_groundtruth_gap_s * 1e6)  # the replay's gap rule
    errors = frame_errors(truth, online.utime, online.pose, max_gap_us=gap_us)
    judged = online.valid & ~windows & errors.scored
    true_xy, err = errors.truth[judged, :2], errors.position_m[judged]
    ordinary = world.region_labels(true_xy) == REGION_NAMES.index("ordinary")
    run_row = {
        "strategy": strategy, "set": task.set, "session": task.date, "frames": len(online),
        "km": path_length_km(truth, ev_utime), "events": len(rec.events),
        "declared": int(sum(st == "kidnap" for st in online.status)), "false_declarations": det.false_alarms,
        "false_ordinary": regions.get("ordinary", 0), "false_featureless": regions.get("featureless", 0),
        "false_look_alike": regions.get("aliased", 0), "ate_outside_n": int(err.size),
        "ate_outside_sum_m": float(np.sum(err)), "ate_outside_sum_sq_m2": float(np.sum(err**2)),
        "ate_ordinary_n": int(np.sum(ordinary)), "ate_ordinary_sum_m": float(np.sum(err[ordinary])),
    }  # fmt: skip
    return event_rows, run_row


def task_passes(c: KidnapStudyConfig, task: StudyTask) -> list[tuple[str, RegressorSimConfig]]:
    """The (set, simulator) passes of a task: its own set, or, kidnap-free, look-alike confusions off
    and (the first sessions) on."""
    if task.set != "free":
        return [(task.set, c.synth.regressor)]
    passes = [("free-no-look-alike", dataclasses.replace(c.synth.regressor, aliasing=False))]
    if task.index < max(c.look_alike_free_sessions, c.baseline_free_sessions):
        passes.append(("free", c.synth.regressor))
    return passes


def pass_strategies(c: KidnapStudyConfig, task: StudyTask, set_name: str) -> tuple[str, ...]:
    """The strategies a pass replays."""
    out = []
    for strategy in task.strategies:
        full = strategy in c.full_strategies
        if set_name == "free-no-look-alike" and not full:
            continue  # the other strategies never declare: their false declarations are zero
        if set_name == "free" and full and task.index >= c.look_alike_free_sessions:
            continue
        out.append(strategy)
    return tuple(out)


def planned_runs(c: KidnapStudyConfig, task: StudyTask) -> set[tuple[str, str]]:
    """The (set, strategy) of every run row a task writes: a session is done when all are recorded."""
    return {(name, s) for name, _ in task_passes(c, task) for s in pass_strategies(c, task, name)}


def run_task(c: KidnapStudyConfig, task: StudyTask) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Replay one session with each of the task's strategies (and, kidnap-free, both passes)."""
    world, session = make_task_session(c, task)
    events: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    for set_name, regressor in task_passes(c, task):
        # Sessions have no rendered images: the simulator needs only the frame times.
        measurements = simulate_measurements(world, session, regressor, c.seed)
        for strategy in pass_strategies(c, task, set_name):
            config = dataclasses.replace(c.replay, strategy=strategy)
            result = replay(session, measurements, config)
            this = dataclasses.replace(task, set=set_name)
            ev_rows, run_row = evaluate_run(c, world, session, result.online, strategy, this)
            run_row["online_s"] = result.timing_s.get("online", math.nan)
            events += ev_rows
            runs.append(run_row)
    return events, runs


@dataclass(frozen=True)
class StudyRows:
    """What one task gives the study: its typed event and run rows, or why it failed.

    Attributes:
        task: the task.
        events: events.csv rows (:data:`EVENT_SCHEMA`).
        runs: runs.csv rows (:data:`RUN_SCHEMA`).
        failure: None, or the reason the task failed (one line); it then has no rows.
    """

    task: StudyTask
    events: list[dict[str, Cell]]
    runs: list[dict[str, Cell]]
    failure: str | None = None


def _typed_rows(rows: Iterable[Mapping[str, Any]], schema: TableSchema) -> list[dict[str, Cell]]:
    return [{k: typed(r.get(k), tp, k) for k, tp in schema.types.items()} for r in rows]


def task_rows(c: KidnapStudyConfig, task: StudyTask) -> StudyRows:
    """:func:`run_task` with its rows typed as the tables hold them (the study's executor job)."""
    events, runs = run_task(c, task)
    return StudyRows(task, _typed_rows(events, EVENT_SCHEMA), _typed_rows(runs, RUN_SCHEMA))


def failed_task(task: StudyTask, reason: str) -> StudyRows:
    """The result of a task that raised or whose worker died: no rows, the reason."""
    return StudyRows(task, [], [], reason)


def check_resume(c: KidnapStudyConfig, path: Path) -> None:
    """Refuse to resume a study whose saved config (``path``) differs from ``c`` in a key that changes
    rows (every key but :data:`RESUMABLE_KEYS`).

    Raises:
        ConfigError: naming the keys that differ.
    """
    if not path.is_file():
        raise ConfigError(f"{path.parent}: no {CONFIG_TOML}; cannot check the tables are this study's")
    try:
        saved = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    new = tomllib.loads(dumps_toml(to_dict(c)))
    differ = [k for k in new if k not in RESUMABLE_KEYS and saved.get(k) != new[k]]
    if differ:
        raise ConfigError(
            f"{path.parent} holds a kidnap study with another config (differs in {', '.join(differ)}); "
            "resume with the same config or choose another --out"
        )


def recorded_sessions(c: KidnapStudyConfig, out: Path, work: Sequence[StudyTask]) -> set[str]:
    """On resume: the sessions whose run rows are all in runs.csv. The rows of any other session (cut
    short by an interruption) are dropped from both tables, to be written again when it is replayed."""
    tables = [(out / EVENTS_CSV, EVENT_SCHEMA), (out / RUNS_CSV, RUN_SCHEMA)]
    for path, _ in tables:
        if path.is_file() and path.stat().st_size > 0:
            drop_partial_line(path)
    runs = out / RUNS_CSV
    recorded: dict[str, set[tuple[str, str]]] = {}
    if runs.is_file() and runs.stat().st_size > 0:
        for r in read_table(runs, RUN_SCHEMA, owner="kidnap study"):
            recorded.setdefault(str(r["session"]), set()).add((str(r["set"]), str(r["strategy"])))
    done = {t.date for t in work if recorded.get(t.date) == planned_runs(c, t)}
    for path, schema in tables:
        if path.is_file() and path.stat().st_size > 0:
            dropped = keep_rows(path, schema, lambda r: r["session"] in done)
            if dropped:
                logger.warning("%s: dropped %d rows of sessions cut short; they are replayed", path, dropped)
    return done


def read_study(
    out: str | Path, work: Sequence[StudyTask]
) -> tuple[list[dict[str, Cell]], list[dict[str, Cell]]]:
    """The typed rows of a study's events.csv and runs.csv, in task order (each task's rows in the order
    it wrote them), so that a summary does not depend on the workers or on resuming."""
    position = {t.date: i for i, t in enumerate(work)}
    tables = []
    for name, schema in ((EVENTS_CSV, EVENT_SCHEMA), (RUNS_CSV, RUN_SCHEMA)):
        rows = list(read_table(Path(out) / name, schema, owner="kidnap study"))
        stray = next((r for r in rows if r["session"] not in position), None)
        if stray is not None:
            raise InputFormatError(Path(out) / name, f"session {stray['session']} is not one of this study's")
        tables.append(sorted(rows, key=lambda r: position[str(r["session"])]))
    return tables[0], tables[1]


def run_study(
    c: KidnapStudyConfig, out_dir: str | Path, *, progress: bool = False, resume: bool = False
) -> dict[str, Any]:
    """Run every task, write events.csv, runs.csv, summary.json and config.toml into ``out_dir``.

    Without ``resume`` the tables start empty; with it, the sessions already recorded (same config but
    for ``workers``) are kept and only the others run. A session that fails is left out of the tables and
    listed in the summary's ``failed_sessions`` (a resumed study runs it again).

    Returns:
        The summary (see :func:`summarize`).
    """
    check_study(c)
    out = Path(out_dir)
    work = tasks(c)
    if resume:
        check_resume(c, out / CONFIG_TOML)
        done = recorded_sessions(c, out, work)
    else:
        done = set()
        for name in (EVENTS_CSV, RUNS_CSV, SUMMARY_JSON):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / CONFIG_TOML, dumps_toml(to_dict(c)))
    # Longest tasks first (sessions with the most strategies), so that a pool drains evenly.
    todo = sorted((t for t in work if t.date not in done), key=lambda t: -len(t.strategies))
    failed = _run_tasks(c, out, todo, progress=progress, initial=len(done), total=len(work))
    events, runs = read_study(out, work)
    summary = summarize(events, runs, c)
    summary["failed_sessions"] = [
        {"set": r.task.set, "session": r.task.date, "failure": r.failure} for r in failed
    ]
    write_text_atomic(out / SUMMARY_JSON, json.dumps(summary, indent=2) + "\n")
    return summary


def _run_tasks(
    c: KidnapStudyConfig, out: Path, todo: Sequence[StudyTask], *, progress: bool, initial: int, total: int
) -> list[StudyRows]:
    """Run ``todo`` through the study's executor, appending each session's rows (events first: a session
    is recorded once its run rows are); returns the failed tasks."""
    executor: Executor = SerialExecutor() if c.workers == 1 else LocalExecutor(c.workers)
    job: Job[StudyTask, StudyRows] = Job(run=functools.partial(task_rows, c), failed=failed_task)
    events_t, _ = ResultStore.open(out / EVENTS_CSV, EVENT_COLUMNS, owner="kidnap study")
    runs_t, _ = ResultStore.open(out / RUNS_CSV, RUN_COLUMNS, owner="kidnap study")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=initial, unit="session", desc="kidnap study")
    failed: list[StudyRows] = []
    try:
        for result in executor.map_unordered(job, todo):
            if result.failure is not None:
                logger.warning(
                    "kidnap study: %s %s failed: %s", result.task.set, result.task.date, result.failure
                )
                failed.append(result)
            for row in result.events:
                events_t.append(row)
            for row in result.runs:
                runs_t.append(row)
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        executor.terminate()  # the workers ignore SIGINT: stop them instead of awaiting their tasks
        raise
    finally:
        executor.close()
        events_t.close()
        runs_t.close()
        if bar is not None:
            bar.close()
    return failed
