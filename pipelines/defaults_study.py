"""Defaults chosen by leave-one-log-out: every candidate procedure replayed on every study log.

The logs are of different kinds (:data:`LOGS`): the real NCLT fixture (DSAC* predictions), the nav2 log
(no ground truth: NIS only, and AMCL uses the same /odom, so it is no independent-error test), synthetic
sessions with each simulator error source alone and all together, the small CNN's measurements on an
unseen demo session (the demo trains it when asked: ``pipelines/demo.py --out out/demo-cnn --set
regressor_model="" --set regressor_date="2012-01-08"`` writes out/demo-cnn/regressor/measurements.csv
on out/demo-cnn/regressor/session), a teleport
session of the kidnap protocol and the prior-sweep case (a tight prior 1 km and 180° off, so that no
procedure wins by never recovering), and logs built on the KITTI 00 route with error models of our own
(:mod:`relocalize.synth.route_logs`: short-correlated errors with outliers and honest σ; a useless,
biased regressor with median-calibrated σ; confident look-alike runs).

The candidates (:data:`CANDIDATES`, at most 20, listed before the study ran) are the five presets as they
were at b7fc612 and procedures built from the dof-aware DCS threshold and the measurement-trust modes of
:mod:`relocalize.replay.trust` (scale, inflate, the do-no-harm guard, the warm-up factor).

Score of a candidate on a log with ground truth (lower is better, ≤ 1 meets the targets):
max(online / (1.1 · best preset's online), smoothed / (1.1 · best preset's smoothed), and on a log whose
measurements are no better than odometry alone (:data:`DO_NO_HARM`), online / (1.2 · odometry alone's)) —
ATE RMSE, translation, no alignment; those logs are replayed from the true start, as odometry alone is.
A candidate's score over a set of logs is its worst log's. Leave-one-log-out: for each log, the candidate
with the best score over the *other* logs is scored on it; the all-log choice is the candidate with the
best score over all logs. Because that worst-log rule lets one hopeless log decide, a second rule is
reported beside it: fewest logs with a score above 1, then the geometric mean of the scores.

Usage::

    .venv/bin/python pipelines/defaults_study.py [--out out/defaults_study] [--logs a,b] [--candidates a,b]
        [--workers 2] [--set key=value ...]

Writes ``OUT/results.csv`` (one row per log × candidate), ``OUT/defaults_study.md`` (the tables) and the
run record (config.toml, machine.json). Rows already in results.csv are kept (a rerun resumes).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from relocalize.config import from_dict, resolve, to_dict
from relocalize.io.atomic import write_text_atomic
from relocalize.provenance import write_run_record
from relocalize.replay import ReplayConfig, replay
from relocalize.types import Measurements, Session

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO.parent / "shared" / "fixtures"
PRESETS = ("none", "kernel", "gate", "robust", "detect")

_TRUST: dict[str, Any] = {"min_window_s": 60.0, "update_every_s": 20.0, "max_odometry_scale": 10.0}
_GUARD: dict[str, Any] = {**_TRUST, "guard": True}
_WARM: dict[str, Any] = {**_GUARD, "warmup_factor": 1000.0}
_DOF: dict[str, Any] = {"kernel_probability": 0.99}
#: The candidate procedures (listed before the study ran): ReplayConfig keys on top of the defaults.
CANDIDATES: dict[str, dict[str, Any]] = {
    "none": {"strategy": "none"},
    "kernel": {"strategy": "kernel"},
    "gate": {"strategy": "gate"},
    "robust": {"strategy": "robust"},
    "detect": {"strategy": "detect"},
    "robust-dof": {"strategy": "robust", "backend": _DOF},
    "detect-dof": {"strategy": "detect", "backend": _DOF},
    "gate-inflate": {"strategy": "gate", "trust": {**_TRUST, "mode": "inflate"}},
    "detect-scale": {"strategy": "detect", "trust": {**_TRUST, "mode": "scale"}},
    "detect-inflate": {"strategy": "detect", "trust": {**_TRUST, "mode": "inflate"}},
    "detect-guard": {"strategy": "detect", "trust": _GUARD},
    "detect-guard-warm": {"strategy": "detect", "trust": _WARM},
    "gate-guard-warm": {"strategy": "gate", "trust": _WARM},
    "detect-inflate-guard-warm": {"strategy": "detect", "trust": {**_WARM, "mode": "inflate"}},
    "detect-guard-warm-window1200": {"strategy": "detect", "trust": {**_WARM, "guard_window_s": 1200.0}},
    "detect-guard-warm-ratio10": {"strategy": "detect", "trust": {**_WARM, "guard_ratio": 10.0}},
    "detect-dof-guard-warm": {"strategy": "detect", "backend": _DOF, "trust": _WARM},
    "detect-contained": {
        "strategy": "detect",
        "backend": {"kidnap": {"carry_abandoned_covariance": True, "probation": 250, "history": 250}},
    },
    "detect-guard-mild": {"strategy": "detect", "trust": {**_WARM, "warmup_factor": 30.0}},
    "detect-guard-mild-ratio10": {
        "strategy": "detect",
        "trust": {**_WARM, "warmup_factor": 30.0, "guard_ratio": 10.0},
    },
}


@dataclass(frozen=True)
class StudyConfig:
    """The study (``--set`` keys; the flags set the same).

    Attributes:
        out: output folder.
        logs: the logs to replay (names of :data:`LOGS`).
        candidates: the candidate procedures (names of :data:`CANDIDATES`).
        synth_duration_s: length of each synthetic session, seconds.
        demo: the output folder of the demo run that trained the small CNN (its ``regressor/session``
            and ``regressor/measurements.csv``; module docstring).
        fixtures: the folder of the external fixtures (NCLT, nav2, KITTI).
        workers: worker processes (one log per task).
    """

    out: str = "out/defaults_study"
    logs: tuple[str, ...] = ()
    candidates: tuple[str, ...] = tuple(CANDIDATES)
    synth_duration_s: float = 600.0
    demo: str = "out/demo-cnn"
    fixtures: str = str(FIXTURES)
    workers: int = 2


@dataclass(frozen=True)
class StudyLog:
    """One log of the study: its session and measurements, the prior it is replayed from, and whether its
    measurements are no better than odometry alone (the do-no-harm logs)."""

    session: Session
    measurements: Measurements
    prior: dict[str, Any]
    description: str


def _synth_log(
    c: StudyConfig, seed: int, regressor: dict[str, Any], odometry: dict[str, Any], kidnaps: int = 0
) -> tuple[Session, Measurements]:
    from relocalize.synth.config import KidnapConfig, SynthConfig, white_odometry, white_regressor
    from relocalize.synth.regressor_sim import simulate_measurements
    from relocalize.synth.session import make_session
    from relocalize.synth.world import make_world

    base = SynthConfig()
    reg = dataclasses.replace(white_regressor(base.regressor), **regressor)
    odo = dataclasses.replace(white_odometry(base.odometry), **odometry)
    cfg = dataclasses.replace(
        base,
        regressor=reg,
        odometry=odo,
        route=dataclasses.replace(base.route, duration_s=c.synth_duration_s),
        kidnap=KidnapConfig(count=kidnaps, featureless_fraction=0.0) if kidnaps else base.kidnap,
    )
    world = make_world(cfg.world, seed=0)
    session = make_session(world, "2012-03-31", cfg, seed=100 + seed, measurements=False)
    return session, simulate_measurements(world, session, cfg.regressor, seed=200 + seed)


def _realistic(c: StudyConfig, seed: int, **regressor: Any) -> tuple[Session, Measurements]:
    from relocalize.synth.config import SynthConfig
    from relocalize.synth.regressor_sim import simulate_measurements
    from relocalize.synth.session import make_session
    from relocalize.synth.world import make_world

    base = SynthConfig()
    cfg = dataclasses.replace(
        base,
        regressor=dataclasses.replace(base.regressor, **regressor),
        route=dataclasses.replace(base.route, duration_s=c.synth_duration_s),
    )
    world = make_world(cfg.world, seed=0)
    session = make_session(world, "2012-03-31", cfg, seed=100 + seed, measurements=False)
    return session, simulate_measurements(world, session, cfg.regressor, seed=200 + seed)


def _kitti(c: StudyConfig, kind: str) -> tuple[Session, Measurements]:
    from relocalize.synth.route_logs import RouteLogConfig, route_log, route_truth

    root = Path(c.fixtures)
    truth = route_truth(root / "KITTI_00_gt.txt", root / "KITTI_00_gt_times.txt")
    # At KITTI's ≈ 8 m/s the module's default look-alike runs cover half the drive; these cover about
    # a sixth (runs of 10–30 s, one per km driven outside them).
    cfg = RouteLogConfig(look_alike_runs_per_km=1.0, look_alike_duration_s=(10.0, 30.0))
    return route_log(truth, kind, seed=0, config=cfg)


def _nclt(c: StudyConfig) -> tuple[Session, Measurements]:
    from relocalize.io.csvfiles import read_predictions_csv
    from relocalize.io.nclt import read_session

    root = Path(c.fixtures) / "nclt_2012-01-08"
    meas = read_predictions_csv(root / "dsacstar_predictions_2012-01-08.csv", position_sigma_m=10.0)
    return read_session(root, "2012-01-08"), meas


def _nav2(c: StudyConfig) -> tuple[Session, Measurements]:
    from relocalize.io.source import open_source

    session = open_source(Path(c.fixtures) / "nav2_turtlebot.mcap")
    assert session.measurements is not None
    return session, session.measurements


def _demo_cnn(c: StudyConfig) -> tuple[Session, Measurements]:
    from relocalize.io.csvfiles import read_measurements
    from relocalize.io.nclt import read_session

    demo = Path(c.demo)
    return read_session(demo / "regressor" / "session"), read_measurements(
        demo / "regressor" / "measurements.csv"
    ).measurements


LogBuilder = Callable[[StudyConfig], tuple[Session, Measurements]]
FIRST: dict[str, Any] = {"mode": "first"}
TRUTH: dict[str, Any] = {"mode": "truth"}
#: Every study log: (builder, prior, description).
LOGS: dict[str, tuple[LogBuilder, dict[str, Any], str]] = {
    "nclt-dsac": (_nclt, TRUTH, "NCLT 2012-01-08, real DSAC* predictions, σ 10 m, position only"),
    "nav2": (_nav2, FIRST, "nav2 TurtleBot, AMCL poses on /odom (no ground truth: NIS only)"),
    "synth-white": (lambda c: _synth_log(c, 1, {"place_dependent": False}, {}), FIRST, "white errors"),
    "synth-correlated": (
        lambda c: _synth_log(c, 2, {"correlated": True}, {}),
        FIRST,
        "correlated regressor errors alone (τ 6 s)",
    ),
    "synth-heavy-tails": (lambda c: _synth_log(c, 3, {"heavy_tails": True}, {}), FIRST, "heavy tails alone"),
    "synth-aliasing": (lambda c: _synth_log(c, 4, {"aliasing": True}, {}), FIRST, "look-alike areas alone"),
    "synth-featureless": (
        lambda c: _synth_log(c, 5, {"featureless": True}, {}),
        FIRST,
        "gross errors in featureless areas alone",
    ),
    "synth-odometry": (
        lambda c: _synth_log(c, 6, {"place_dependent": False}, {"systematic": True}),
        FIRST,
        "systematic odometry errors alone",
    ),
    "synth-all": (lambda c: _realistic(c, 7), FIRST, "every simulator error source on"),
    "synth-look-alike-runs": (
        lambda c: _realistic(c, 8, look_alike_runs=True),
        FIRST,
        "every source on, plus confident look-alike runs",
    ),
    "demo-cnn": (
        _demo_cnn,
        TRUTH,
        "the demo's small CNN on an unseen session (demo.py, regressor_model empty)",
    ),
    "kidnap": (
        lambda c: _synth_log(c, 9, {"place_dependent": False}, {}, kidnaps=3),
        TRUTH,
        "3 teleports (kidnap protocol)",
    ),
    "prior-sweep": (
        lambda c: _realistic(c, 10),
        {"mode": "truth", "offset": [707.1, 707.1, math.pi], "sigmas": [1.0, 1.0, 0.17]},
        "tight prior 1 km and 180° off",
    ),
    "kitti-good": (
        lambda c: _kitti(c, "good"),
        FIRST,
        "KITTI 00 route: honest σ, short-correlated, 3 % outliers",
    ),
    "kitti-biased": (lambda c: _kitti(c, "biased"), TRUTH, "KITTI 00 route: useless biased regressor"),
    "kitti-look-alike": (
        lambda c: _kitti(c, "look-alike"),
        FIRST,
        "KITTI 00 route: confident look-alike runs",
    ),
}


#: The logs whose measurements are no better than odometry alone (the "do no harm" logs: the fused
#: estimate should stay within 1.2 × odometry alone from the same start). The prior-sweep and kidnap logs
#: are not among them: their odometry alone starts at the truth and never sees the teleports.
DO_NO_HARM = ("nclt-dsac", "demo-cnn", "kitti-biased")


def replay_config(candidate: str, prior: dict[str, Any]) -> ReplayConfig:
    """The candidate's replay config from the given prior (metrics only, no progress bar)."""
    keys = {**CANDIDATES[candidate], "prior": prior, "outputs": ["metrics"], "progress": False}
    return from_dict(ReplayConfig, keys)


def _rmse(metrics: dict[str, Any], name: str) -> float:
    t = metrics["trajectories"].get(name)
    if not t:
        return math.nan
    block = t.get("ate", t)
    value = block["translation_m"]["rmse"] if "translation_m" in block else math.nan
    return float(value) if value is not None else math.nan


def run_log(args: tuple[StudyConfig, str, tuple[str, ...]]) -> list[dict[str, Any]]:
    """Replay one log with each candidate; one row per candidate."""
    c, name, candidates = args
    builder, prior, _ = LOGS[name]
    session, measurements = builder(c)
    rows: list[dict[str, Any]] = []
    for cand in candidates:
        t0 = time.perf_counter()
        try:
            result = replay(session, measurements, replay_config(cand, prior))
        except Exception as exc:  # a failed replay is a row of the table, not the end of the study
            rows.append({"log": name, "candidate": cand, "error": f"{type(exc).__name__}: {exc}"})
            continue
        m = result.metrics
        nis = m["consistency"]["nis"]
        nis_mean = next((v["mean"] for v in nis.values() if v), math.nan)
        nees = (m["consistency"].get("nees") or {}).get("mean", math.nan)
        trust = m.get("trust") or {}
        rows.append(
            {
                "log": name,
                "candidate": cand,
                "online": _rmse(m, "online"),
                "smoothed": _rmse(m, "smoothed"),
                "odometry": _rmse(m, "odometry"),
                "measurements": _rmse(m, "measurements"),
                "nis_mean": nis_mean,
                "nees_mean": nees if nees is not None else math.nan,
                "kidnaps_declared": len(m["kidnaps_declared"]),
                "frames": m["frames"],
                "frames_guarded": trust.get("frames_guarded", 0),
                "seconds": time.perf_counter() - t0,
                "error": "",
            }
        )
    return rows


FIELDS = (
    "log",
    "candidate",
    "online",
    "smoothed",
    "odometry",
    "measurements",
    "nis_mean",
    "nees_mean",
    "kidnaps_declared",
    "frames",
    "frames_guarded",
    "seconds",
    "error",
)


def _read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    rows = []
    with path.open(encoding="utf-8", newline="") as f:
        for r in csv.DictReader(f):
            row: dict[str, Any] = dict(r)
            for k in FIELDS[2:-1]:
                row[k] = float(row[k]) if row.get(k) not in (None, "") else math.nan
            rows.append(row)
    return rows


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    order = {name: i for i, name in enumerate(CANDIDATES)}
    for r in sorted(rows, key=lambda r: (r["log"], order.get(r["candidate"], len(order)), r["candidate"])):
        w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})
    write_text_atomic(path, buf.getvalue())


def scores(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """score[log][candidate] (module docstring); logs without ground truth have none."""
    by_log: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        if not r.get("error"):
            by_log.setdefault(r["log"], {})[r["candidate"]] = r
    out: dict[str, dict[str, float]] = {}
    for log, cands in by_log.items():
        presets = [cands[p] for p in PRESETS if p in cands]
        if not presets or all(math.isnan(p["online"]) for p in presets):
            continue
        best_online = min(p["online"] for p in presets)
        best_smoothed = min(p["smoothed"] for p in presets)
        any_row = next(iter(cands.values()))
        useless = log in DO_NO_HARM
        out[log] = {}
        for cand, r in cands.items():
            s = max(r["online"] / (1.1 * best_online), r["smoothed"] / (1.1 * best_smoothed))
            if useless:
                s = max(s, r["online"] / (1.2 * any_row["odometry"]))
            out[log][cand] = s
    return out


def choose(score: dict[str, dict[str, float]], logs: Sequence[str], candidates: Sequence[str]) -> str:
    """The candidate whose worst score over ``logs`` is lowest (ties: the earlier candidate)."""

    def worst(cand: str) -> float:
        return max((score[log].get(cand, math.inf) for log in logs), default=math.inf)

    return min(candidates, key=lambda cand: (worst(cand), list(candidates).index(cand)))


def markdown(rows: list[dict[str, Any]], c: StudyConfig) -> str:
    """The tables: every candidate × log (online / smoothed ATE RMSE, m; NIS for nav2), the scores, the
    leave-one-log-out choices and the all-log choice."""
    logs = [log for log in c.logs if any(r["log"] == log for r in rows)]
    cands = [cand for cand in c.candidates if any(r["candidate"] == cand for r in rows)]
    cell = {(r["log"], r["candidate"]): r for r in rows}
    score = scores(rows)
    scored = [log for log in logs if log in score]
    lines = ["| log | what | measurements alone | odometry alone |", "|---|---|---:|---:|"]
    for log in logs:
        r = next(r for r in rows if r["log"] == log and not r.get("error"))
        lines.append(f"| {log} | {LOGS[log][2]} | {r['measurements']:.2f} | {r['odometry']:.2f} |")
    lines += ["", "Online / smoothed ATE RMSE (m, no alignment); nav2: mean NIS (no ground truth).", ""]
    lines.append("| candidate | " + " | ".join(logs) + " |")
    lines.append("|---|" + "---:|" * len(logs))
    for cand in cands:
        cells = []
        for log in logs:
            found = cell.get((log, cand))
            if found is None:
                cells.append("—")
            elif found.get("error"):
                cells.append("failed")
            elif log not in score:
                cells.append(f"NIS {found['nis_mean']:.2f}")
            else:
                cells.append(f"{found['online']:.2f} / {found['smoothed']:.2f}")
        lines.append(f"| {cand} | " + " | ".join(cells) + " |")
    lines += ["", "Scores (≤ 1 meets the targets on that log; the worst log decides):", ""]
    lines.append("| candidate | worst | " + " | ".join(scored) + " |")
    lines.append("|---|---:|" + "---:|" * len(scored))
    for cand in cands:
        vals = [score[log].get(cand, math.inf) for log in scored]
        lines.append(f"| {cand} | {max(vals):.2f} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    lines += [
        "",
        "Leave-one-log-out: the candidate chosen on the other logs, scored on the left-out one:",
        "",
    ]
    lines += [
        "| left out | chosen on the others | its score there | its online / smoothed there |",
        "|---|---|---:|---:|",
    ]
    for log in scored:
        chosen = choose(score, [other for other in scored if other != log], cands)
        r = cell[(log, chosen)]
        lines.append(
            f"| {log} | {chosen} | {score[log][chosen]:.2f} | {r['online']:.2f} / {r['smoothed']:.2f} |"
        )
    best = choose(score, scored, cands)
    worst = max(score[log][best] for log in scored)
    lines += ["", f"Chosen on all {len(scored)} scored logs: **{best}** (worst score {worst:.2f})."]
    lines += [
        "",
        "Second rule (fewest logs with a score above 1, then the geometric mean of the scores):",
        "",
    ]
    lines += ["| candidate | logs above 1 | geometric mean |", "|---|---:|---:|"]
    ranked = sorted(cands, key=lambda cand: _failures(score, scored, cand))
    for cand in ranked:
        n, g = _failures(score, scored, cand)
        lines.append(f"| {cand} | {n} | {g:.2f} |")
    lines += ["", f"Chosen by the second rule: **{ranked[0]}**."]
    return "\n".join(lines)


def _failures(score: dict[str, dict[str, float]], logs: Sequence[str], cand: str) -> tuple[int, float]:
    """(logs where the candidate's score is above 1, geometric mean of its scores) — the second rule."""
    values = [min(score[log].get(cand, math.inf), 1e6) for log in logs]
    return sum(v > 1.0 for v in values), math.exp(sum(math.log(v) for v in values) / len(values))


def run(c: StudyConfig) -> Path:
    """Replay every (log, candidate) not yet in results.csv; write the tables; return the folder."""
    logs = c.logs or tuple(LOGS)
    c = dataclasses.replace(c, logs=logs)
    unknown = [x for x in logs if x not in LOGS] + [x for x in c.candidates if x not in CANDIDATES]
    if unknown:
        raise SystemExit(f"defaults study: unknown log or candidate {unknown[0]!r}")
    out = Path(c.out)
    write_run_record(out, to_dict(c))
    path = out / "results.csv"
    rows = [r for r in _read_rows(path) if not r.get("error")]
    done = {(r["log"], r["candidate"]) for r in rows}
    tasks = []
    for log in logs:
        todo = tuple(cand for cand in c.candidates if (log, cand) not in done)
        if todo:
            tasks.append((c, log, todo))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(max_workers=c.workers) as pool:
        for new in pool.map(run_log, tasks):
            rows.extend(new)
            _write_rows(path, rows)
            print(f"{new[0]['log']}: {len(new)} replays", flush=True)
    text = markdown(rows, c)
    write_text_atomic(out / "defaults_study.md", text + "\n")
    print(text)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", help=f"output folder (default {StudyConfig.out})")
    parser.add_argument("--logs", help="comma-separated names of LOGS (default all)")
    parser.add_argument("--candidates", help="comma-separated names of CANDIDATES (default all)")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    flags: dict[str, Any] = {k: v for k, v in (("out", args.out), ("workers", args.workers)) if v is not None}
    for key in ("logs", "candidates"):
        if getattr(args, key) is not None:
            flags[key] = [s for s in getattr(args, key).split(",") if s]
    run(from_dict(StudyConfig, flags, base=resolve(StudyConfig, overrides=args.overrides)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
