"""Back-end accuracy and consistency on synthetic sessions (the back end's done-when figures).

Two studies, each a chain of library calls:

1. **Monte-Carlo consistency with white errors**: ``--runs`` independent synthetic sessions (different
   routes and noise draws) with only the white parts of the odometry and regressor error models switched
   on, so every stated covariance is the true one. Each session is replayed with the given strategies;
   the online estimate's NEES at frame k is averaged over the runs (ANEES_k, the Monte-Carlo average of
   Bar-Shalom et al.), and compared with its two-sided 95 % χ² bounds for ``runs × 3`` degrees of freedom.
2. **Realistic errors**: sessions with every error source of the simulators on (correlated and heavy-tailed
   regressor errors, gross errors in look-alike and featureless areas, odometry scale bias, heading drift
   and slips); the online and smoothed ATE RMSE against the raw measurements' and odometry alone.

No camera frame is rendered (the measurement simulator works from ground truth at the frame times).

    .venv/bin/python pipelines/backend_consistency.py [--runs 30] [--duration-s 300]
        [--strategies detect,none] [--markdown OUT.md]
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from relocalize.config import from_dict, resolve, to_dict
from relocalize.evaluation import nees
from relocalize.io.atomic import write_text_atomic
from relocalize.provenance import write_run_record
from relocalize.replay import ReplayConfig, replay
from relocalize.synth.config import SynthConfig, white_odometry, white_regressor
from relocalize.synth.regressor_sim import simulate_measurements
from relocalize.synth.session import make_session
from relocalize.synth.world import World, make_world

DATE = "2012-03-31"


@dataclass(frozen=True)
class Study:
    """The studies' size (``--set`` keys; the flags set the same).

    Attributes:
        out: output folder (``backend_consistency.md``, ``config.toml``, ``machine.json``).
        runs: Monte-Carlo sessions with white errors.
        duration_s: length of each session (s).
        strategies: back-end strategies compared.
        realistic_runs: sessions with every error source on.
        workers: worker processes.
    """

    out: str = "out/backend_consistency"
    runs: int = 30
    duration_s: float = 300.0
    strategies: tuple[str, ...] = ("detect", "none")
    realistic_runs: int = 10
    workers: int = 2


def _synth(white: bool, duration_s: float) -> SynthConfig:
    cfg = SynthConfig()
    cfg = replace(cfg, route=replace(cfg.route, duration_s=duration_s))
    if white:
        cfg = replace(cfg, odometry=white_odometry(cfg.odometry), regressor=white_regressor(cfg.regressor))
    return cfg


_WORLD: World | None = None


def _world() -> World:
    global _WORLD
    if _WORLD is None:
        _WORLD = make_world(SynthConfig().world, seed=0)
    return _WORLD


def one_run(args: tuple[int, bool, float, tuple[str, ...]]) -> dict[str, Any]:
    """Replay session ``seed`` with each strategy; per-frame NEES (white) or ATE (realistic)."""
    seed, white, duration_s, strategies = args
    world = _world()
    cfg = _synth(white, duration_s)
    session = make_session(world, DATE, cfg, seed=1000 + seed, measurements=False)
    meas = simulate_measurements(world, session, cfg.regressor, seed=2000 + seed)
    out: dict[str, Any] = {"seed": seed}
    for strategy in strategies:
        config = from_dict(ReplayConfig, {"strategy": strategy, "progress": False})
        result = replay(session, meas, config)
        assert result.groundtruth is not None
        series = result.online.as_series()
        out[strategy] = {
            "nees": nees(series, result.groundtruth, dof=3).values,
            "ate": {k: v["ate"]["translation_m"]["rmse"] for k, v in result.metrics["trajectories"].items()},
        }
    return out


def _map(study: Study, white: bool, n: int) -> list[dict[str, Any]]:
    tasks = [(s, white, study.duration_s, study.strategies) for s in range(n)]
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with ProcessPoolExecutor(max_workers=study.workers) as pool:
        return list(pool.map(one_run, tasks))


def consistency_table(rows: list[dict[str, Any]], strategies: Sequence[str]) -> str:
    m = len(rows)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * m) / m
    lines = [
        f"Monte-Carlo ANEES over {m} runs (dof 3), 95 % bounds [{lo:.2f}, {hi:.2f}]:",
        "",
        "| strategy | frames | mean of ANEES_k | median ANEES_k | frames with ANEES_k inside the bounds |",
        "|---|---:|---:|---:|---:|",
    ]
    for s in strategies:
        n = min(len(r[s]["nees"]) for r in rows)
        anees_k = np.mean(np.stack([r[s]["nees"][:n] for r in rows]), axis=0)
        inside = np.mean((anees_k >= lo) & (anees_k <= hi))
        lines.append(
            f"| {s} | {n} | {np.mean(anees_k):.2f} | {np.median(anees_k):.2f} | {100 * inside:.1f} % |"
        )
    return "\n".join(lines)


def accuracy_table(rows: list[dict[str, Any]], strategies: Sequence[str]) -> str:
    lines = [
        f"ATE RMSE (m), mean over {len(rows)} sessions with realistic errors:",
        "",
        "| strategy | online | smoothed | measurements | odometry alone | online / measurements |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for s in strategies:
        ate = {k: float(np.mean([r[s]["ate"][k] for r in rows])) for k in rows[0][s]["ate"]}
        lines.append(
            f"| {s} | {ate['online']:.2f} | {ate['smoothed']:.2f} | {ate['measurements']:.2f} | "
            f"{ate['odometry']:.2f} | {ate['online'] / ate['measurements']:.2f} |"
        )
    return "\n".join(lines)


def run(study: Study) -> Path:
    """Both studies; the tables in ``OUT/backend_consistency.md`` (printed too); returns the folder."""
    out = Path(study.out)
    write_run_record(out, to_dict(study))
    t0 = time.perf_counter()
    white = _map(study, True, study.runs)
    realistic = _map(study, False, study.realistic_runs)
    wall = time.perf_counter() - t0
    text = "\n\n".join(
        [
            consistency_table(white, study.strategies),
            accuracy_table(realistic, study.strategies),
            f"Sessions of {study.duration_s:.0f} s (5 Hz measurement frames), default world, seed 0; "
            f"wall time {wall:.0f} s with {study.workers} workers.",
        ]
    )
    write_text_atomic(out / "backend_consistency.md", text + "\n")
    print(text)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", help=f"output folder (default {Study.out})")
    parser.add_argument("--runs", type=int)
    parser.add_argument("--realistic-runs", type=int)
    parser.add_argument("--duration-s", type=float)
    parser.add_argument("--strategies", help="comma-separated")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--markdown", help="also write the tables to this file")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    flags: dict[str, Any] = {
        k: v
        for k, v in (("out", args.out), ("runs", args.runs), ("realistic_runs", args.realistic_runs),
                     ("duration_s", args.duration_s), ("workers", args.workers))
        if v is not None
    }  # fmt: skip
    if args.strategies is not None:
        flags["strategies"] = [s for s in args.strategies.split(",") if s]
    study = from_dict(Study, flags, base=resolve(Study, overrides=args.overrides))
    out = run(study)
    if args.markdown:
        write_text_atomic(args.markdown, (out / "backend_consistency.md").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
