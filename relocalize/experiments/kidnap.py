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
runs finish; :func:`summarize` turns them into the per-strategy table (``summary.json``).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import beta, chi2

from relocalize.config import dumps_toml, to_dict
from relocalize.errors import ConfigError
from relocalize.evaluation import kidnap_detections, recovery_after_events
from relocalize.io.atomic import write_text_atomic
from relocalize.replay import ReplayConfig, replay
from relocalize.synth import KidnapConfig, SynthConfig, World, make_session, make_world, simulate_measurements
from relocalize.synth.kidnap import TELEPORT_FEATURELESS
from relocalize.synth.session import session_dates
from relocalize.synth.world import REGION_NAMES
from relocalize.types import Estimates, PoseSeries, Session, interpolate_poses

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

EVENTS_CSV = "events.csv"
RUNS_CSV = "runs.csv"
SUMMARY_JSON = "summary.json"
CONFIG_TOML = "config.toml"

#: Session sets: teleports (default simulator), kidnap-free (default simulator: gross outliers and
#: look-alike confusions on), kidnap-free with look-alike confusions off (gross outliers only).
SETS: tuple[str, ...] = ("kidnap", "kidnap-long", "free", "free-no-look-alike")
#: The teleport sets: short pieces (many teleports; an event not recovered before the next teleport
#: counts as failed, stricter than the give-up time) and long pieces (the full 120 s give-up).
KIDNAP_SETS: tuple[str, ...] = ("kidnap", "kidnap-long")
EVENT_COLUMNS = (
    "strategy", "set", "session", "event", "kind", "recovered", "outcome", "time_to_recover_s",
    "distance_to_recover_m", "frames_to_recover", "detected", "detection_delay_s", "landing_region",
)  # fmt: skip
RUN_COLUMNS = (
    "strategy", "set", "session", "frames", "km", "events", "declared", "false_declarations",
    "false_ordinary", "false_featureless", "false_look_alike", "ate_outside_n", "ate_outside_sum_m",
    "ate_outside_sum_sq_m2", "ate_ordinary_n", "ate_ordinary_sum_m", "online_s",
)  # fmt: skip


def study_replay_config() -> ReplayConfig:
    """The replay defaults of the study: only metrics, no final smoothing (online estimates are judged)."""
    base = ReplayConfig()
    return dataclasses.replace(
        base, outputs=("metrics",), backend=dataclasses.replace(base.backend, final_smoothing="none")
    )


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
            set).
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
    judged = online.valid & ~windows & (online.utime >= truth.utime[0]) & (online.utime <= truth.utime[-1])
    true_xy = interpolate_poses(truth, online.utime[judged])[:, :2]
    err = np.linalg.norm(online.pose[judged, :2] - true_xy, axis=1)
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


def run_task(c: KidnapStudyConfig, task: StudyTask) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Replay one session with each of the task's strategies (and, kidnap-free, both passes)."""
    world, session = make_task_session(c, task)
    passes = [(task.set, c.synth.regressor)]
    if task.set == "free":
        passes = [("free-no-look-alike", dataclasses.replace(c.synth.regressor, aliasing=False))]
        if task.index < max(c.look_alike_free_sessions, c.baseline_free_sessions):
            passes.append(("free", c.synth.regressor))
    events: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    for set_name, regressor in passes:
        # Sessions have no rendered images: the simulator needs only the frame times.
        measurements = simulate_measurements(world, session, regressor, c.seed)
        for strategy in task.strategies:
            full = strategy in c.full_strategies
            if set_name == "free-no-look-alike" and not full:
                continue  # the other strategies never declare: their false declarations are zero
            if set_name == "free" and full and task.index >= c.look_alike_free_sessions:
                continue
            config = dataclasses.replace(c.replay, strategy=strategy)
            result = replay(session, measurements, config)
            this = dataclasses.replace(task, set=set_name)
            ev_rows, run_row = evaluate_run(c, world, session, result.online, strategy, this)
            run_row["online_s"] = result.timing_s.get("online", math.nan)
            events += ev_rows
            runs.append(run_row)
    return events, runs


def _run_task_star(
    args: tuple[KidnapStudyConfig, StudyTask],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    return run_task(*args)


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _cells(row: dict[str, Any], columns: Sequence[str]) -> list[str]:
    return [_cell(row.get(k)) for k in columns]


def write_table(path: str | Path, columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> None:
    """``rows`` as one CSV written atomically, cells as the study's own events.csv and runs.csv have them
    (for a study that writes its table at the end, e.g. pipelines/kidnap_regressor.py)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(_cells(r, columns) for r in rows)
    write_text_atomic(path, buffer.getvalue())


class _Table:
    """A CSV appended row by row (flushed), header first."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.columns = tuple(columns)
        self._f = path.open("w", encoding="utf-8", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")
        self._w.writerow(self.columns)

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        self._w.writerows(_cells(r, self.columns) for r in rows)
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _map(
    c: KidnapStudyConfig, work: list[StudyTask]
) -> Iterator[tuple[list[dict[str, Any]], list[dict[str, Any]]]]:
    if c.workers == 1:
        for t in work:
            yield run_task(c, t)
        return
    from relocalize.experiments.runner import (
        single_thread_environment,
        spawn_pool,
        submit,
        terminate_pool,
    )

    # Longest tasks first (sessions with the most strategies), so the pool drains evenly.
    ordered = sorted(work, key=lambda t: -len(t.strategies))
    with single_thread_environment():
        pool = spawn_pool(c.workers)
        try:
            futures = [submit(pool, _run_task_star, (c, t)) for t in ordered]
            for fut in futures:
                yield fut.result()
        except BaseException:  # Ctrl-C (here, or in the caller, which closes this generator), a failure
            terminate_pool(pool)  # the workers ignore SIGINT: stop them instead of awaiting their tasks
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def run_study(c: KidnapStudyConfig, out_dir: str | Path, *, progress: bool = False) -> dict[str, Any]:
    """Run every task, write events.csv, runs.csv, summary.json and config.toml into ``out_dir``.

    Returns:
        The summary (see :func:`summarize`).
    """
    check_study(c)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / CONFIG_TOML, dumps_toml(to_dict(c)))
    work = tasks(c)
    events_t, runs_t = _Table(out / EVENTS_CSV, EVENT_COLUMNS), _Table(out / RUNS_CSV, RUN_COLUMNS)
    all_events: list[dict[str, Any]] = []
    all_runs: list[dict[str, Any]] = []
    it = _map(c, work)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=len(work), unit="session", desc="kidnap study")
    try:
        for ev_rows, run_rows in it:
            events_t.append(ev_rows)
            runs_t.append(run_rows)
            all_events += ev_rows
            all_runs += run_rows
    finally:
        events_t.close()
        runs_t.close()
    summary = summarize(all_events, all_runs, c)
    write_text_atomic(out / SUMMARY_JSON, json.dumps(summary, indent=2) + "\n")
    return summary


def _quantiles(values: list[float]) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"median": None, "p95": None}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}


def success_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float | None, float | None]:
    """Two-sided Clopper–Pearson interval of a success rate k / n."""
    if n == 0:
        return None, None
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def rate_upper_bound(count: int, exposure: float, confidence: float = 0.95) -> float | None:
    """One-sided upper bound of a Poisson rate (count per unit of exposure)."""
    if exposure <= 0:
        return None
    return float(chi2.ppf(confidence, 2 * (count + 1)) / 2.0 / exposure)


def _recovery_block(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    k = sum(1 for r in rows if r["recovered"])
    lo, hi = success_interval(k, n)
    ok = [r for r in rows if r["recovered"]]
    return {
        "n": n,
        "recovered": k,
        "success_rate": k / n if n else None,
        "success_95": [lo, hi],
        "time_to_recover_s": _quantiles([r["time_to_recover_s"] for r in ok]),
        "distance_to_recover_m": _quantiles([r["distance_to_recover_m"] for r in ok]),
        "frames_to_recover": _quantiles([float(r["frames_to_recover"]) for r in ok]),
        "outcomes": {
            o: sum(1 for r in rows if r["outcome"] == o) for o in ("recovered", "gave up", "interrupted")
        },
    }


def _ate(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    n = sum(int(r["ate_outside_n"]) for r in rows)
    if n == 0:
        return {"mean_m": None, "rmse_m": None, "frames": 0, "ordinary_mean_m": None}
    s = sum(float(r["ate_outside_sum_m"]) for r in rows)
    sq = sum(float(r["ate_outside_sum_sq_m2"]) for r in rows)
    n_o = sum(int(r["ate_ordinary_n"]) for r in rows)
    s_o = sum(float(r["ate_ordinary_sum_m"]) for r in rows)
    ordinary = s_o / n_o if n_o else None
    return {"mean_m": s / n, "rmse_m": math.sqrt(sq / n), "frames": n, "ordinary_mean_m": ordinary}


def _false_block(rows: list[dict[str, Any]]) -> dict[str, Any]:
    km = sum(float(r["km"]) for r in rows)
    count = sum(int(r["false_declarations"]) for r in rows)
    return {
        "km": km,
        "false_declarations": count,
        "per_km": count / km if km else None,
        "per_km_upper_95": rate_upper_bound(count, km),
        "by_region": {
            "ordinary": sum(int(r["false_ordinary"]) for r in rows),
            "featureless": sum(int(r["false_featureless"]) for r in rows),
            "look_alike": sum(int(r["false_look_alike"]) for r in rows),
        },
    }


def summarize(
    events: list[dict[str, Any]], runs: list[dict[str, Any]], c: KidnapStudyConfig
) -> dict[str, Any]:
    """Per strategy: recovery (ordinary and featureless teleports), false declarations per km on the
    kidnap-free sets, ATE outside the recovery windows (kidnap set) and on the kidnap-free sets."""
    out: dict[str, Any] = {"criteria": {
        "position_tolerance_m": c.position_tolerance_m, "heading_tolerance_deg": c.heading_tolerance_deg,
        "hold_s": c.hold_s, "give_up_s": c.give_up_s,
    }, "strategies": {}}  # fmt: skip
    for s in c.strategies:
        block: dict[str, Any] = {}
        for kset in KIDNAP_SETS:
            ev = [r for r in events if r["strategy"] == s and r["set"] == kset]
            rows = [r for r in runs if r["strategy"] == s and r["set"] == kset]
            if not rows:
                continue
            block[kset] = {
                "sessions": len(rows),
                "teleport": _recovery_block([r for r in ev if r["kind"] != TELEPORT_FEATURELESS]),
                "teleport_featureless": _recovery_block([r for r in ev if r["kind"] == TELEPORT_FEATURELESS]),
                # The ordinary teleports by the region they landed in (a look-alike place is ambiguous
                # to the regressor for as long as the robot stays in it).
                "teleport_by_landing_region": {
                    name: _recovery_block(
                        [r for r in ev if r["kind"] != TELEPORT_FEATURELESS and r["landing_region"] == name]
                    )
                    for name in REGION_NAMES
                },
                "ate_outside_recovery": _ate(rows),
                "false_declarations": sum(int(r["false_declarations"]) for r in rows),
            }
        for set_name in ("free", "free-no-look-alike"):
            rows = [r for r in runs if r["strategy"] == s and r["set"] == set_name]
            if rows:
                block[set_name] = {"sessions": len(rows), **_false_block(rows), "ate": _ate(rows)}
        frames = sum(int(r["frames"]) for r in runs if r["strategy"] == s)
        secs = sum(float(r.get("online_s") or 0.0) for r in runs if r["strategy"] == s)
        block["frames_per_s"] = frames / secs if secs > 0 else None
        out["strategies"][s] = block
    return out


def _pct(v: float | None) -> float | None:
    return None if v is None else 100.0 * v


def _fmt(v: Any, pattern: str = "{:.1f}") -> str:
    return "–" if v is None else pattern.format(v)


def markdown_table(summary: dict[str, Any]) -> str:
    """The per-strategy tables of a summary, as Markdown: teleports (per teleport set), kidnap-free."""
    head = (
        "| strategy | teleport set | teleports recovered | 95 % interval | "
        "time to recover median / p95 [s] | frames median / p95 | distance median / p95 [m] | "
        "featureless recovered | ATE outside recovery [m]: all / ordinary areas |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for name, b in summary["strategies"].items():
        for kset in KIDNAP_SETS:
            if kset not in b:
                continue
            t, f = b[kset]["teleport"], b[kset]["teleport_featureless"]
            frames, times, dist = t["frames_to_recover"], t["time_to_recover_s"], t["distance_to_recover_m"]
            lo, hi = t["success_95"]
            lines.append(
                f"| {name} | {kset} | {t['recovered']}/{t['n']} ({_fmt(_pct(t['success_rate']))} %) | "
                f"{_fmt(_pct(lo))}–{_fmt(_pct(hi))} % | {_fmt(times['median'])} / {_fmt(times['p95'])} | "
                f"{_fmt(frames['median'], '{:.0f}')} / {_fmt(frames['p95'], '{:.0f}')} | "
                f"{_fmt(dist['median'])} / {_fmt(dist['p95'])} | {f['recovered']}/{f['n']} | "
                f"{_fmt(b[kset]['ate_outside_recovery']['mean_m'], '{:.2f}')} / "
                f"{_fmt(b[kset]['ate_outside_recovery']['ordinary_mean_m'], '{:.2f}')} |"
            )
    free_head = (
        "\n| strategy | kidnap-free set | km | false declarations | per km (95 % upper bound) | "
        "in look-alike / featureless / ordinary areas | ATE mean [m]: all / ordinary areas |\n"
        "|---|---|---|---|---|---|---|\n"
    )
    free_lines = []
    for name, b in summary["strategies"].items():
        for fset in ("free-no-look-alike", "free"):
            if fset not in b:
                continue
            x = b[fset]
            r = x["by_region"]
            free_lines.append(
                f"| {name} | {fset} | {x['km']:.1f} | {x['false_declarations']} | "
                f"{_fmt(x['per_km'], '{:.3f}')} (≤ {_fmt(x['per_km_upper_95'], '{:.3f}')}) | "
                f"{r['look_alike']} / {r['featureless']} / {r['ordinary']} | "
                f"{_fmt(x['ate']['mean_m'], '{:.2f}')} / {_fmt(x['ate']['ordinary_mean_m'], '{:.2f}')} |"
            )
    return head + "\n".join(lines) + "\n" + free_head + "\n".join(free_lines) + "\n"
