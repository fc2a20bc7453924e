"""Kidnapped-robot recovery with a trained regressor: pipelines/kidnap.py's protocol on rendered frames.

    .venv/bin/python pipelines/kidnap_regressor.py --model out/uncertainty-long2/mixture.pt \\
        --root out/synth-kidnap --free-root out/synth-long --out out/kidnap-regressor

pipelines/kidnap.py measures the strategies with the regressor simulator (no images). Here the
measurements come from a trained checkpoint predicting every rendered frame, so the errors are the
network's own: long runs of one confident wrong place, look-alike confusions, frames it has never seen.

Steps, top to bottom:

1. ``ensure_sessions``: the teleport sessions under ``--root`` (a teleport every ``--piece-s`` seconds,
   ``--kidnaps`` per session, the full 120 s give-up of the protocol fits between two) and the
   kidnap-free sessions under ``--free-root``, rendered with ``relocalize.synth`` where missing (same
   world seed as the model's training sessions, dates none of them used).
2. ``cached_predict_session`` (relocalize.regressor.predict): the checkpoint's calibrated measurements
   of every frame, cached in OUT/measurements/ (keyed by the checkpoint's SHA-256 and the frame times).
3. Each session replayed with each strategy (online estimates only, as in pipelines/kidnap.py) and judged
   by ``relocalize.experiments.kidnap.evaluate_run``: recovered = within 5 m and 10° and staying there
   for 10 s, given up after 120 s; false declarations per km on the kidnap-free sessions.
   ``--set KEY=VALUE`` sets a key of the study's config (``relocalize.experiments.kidnap.KidnapStudyConfig``),
   e.g. ``--set replay.backend.kidnap.window=10``.
4. OUT/events.csv, runs.csv, summary.json and kidnap_regressor.md (the tables with the command, date and
   machine, for docs/results.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from relocalize.config import from_dict, resolve, to_dict
from relocalize.experiments.kidnap import (
    EVENT_COLUMNS,
    RUN_COLUMNS,
    KidnapStudyConfig,
    StudyTask,
    evaluate_run,
    markdown_table,
    write_table,
)
from relocalize.experiments.kidnap_summary import summarize
from relocalize.io.atomic import write_text_atomic
from relocalize.io.nclt import read_session
from relocalize.provenance import machine_line, write_run_record
from relocalize.replay import replay
from relocalize.synth import KidnapConfig, SynthConfig, make_world
from relocalize.synth.session import write_synthetic_root

logger = logging.getLogger("kidnap_regressor")

# NCLT dates that none of the regressor studies trains, validates or tests on.
KIDNAP_DATES = "2012-01-15,2012-03-25,2012-08-20,2012-11-16,2013-02-23,2013-04-05"
FREE_DATES = "2012-10-28"


def ensure_sessions(root: Path, dates: Sequence[str], seed: int, *, kidnaps: int, duration_s: float) -> None:
    """Render the sessions of ``dates`` missing under ``root`` (``kidnaps`` teleports each)."""
    missing = [d for d in dates if not (root / f"groundtruth_{d}.csv").is_file()]
    if not missing:
        return
    base = SynthConfig()
    config = dataclasses.replace(
        base,
        kidnap=KidnapConfig(count=kidnaps, featureless_fraction=0.2),
        route=dataclasses.replace(base.route, duration_s=duration_s),
    )
    logger.info("rendering %s under %s (%d teleports each, %.0f s)", missing, root, kidnaps, duration_s)
    write_synthetic_root(root, config, missing, seed, progress=False)


@dataclass(frozen=True)
class KidnapRegressorConfig:
    """The script's settings (the flags; saved as ``OUT/config.toml``).

    Attributes:
        model: a trained checkpoint (``relocalize train``).
        root, free_root: roots of the teleport and the kidnap-free sessions (made when missing).
        out: output folder.
        dates, free_dates: comma-separated session dates of each set.
        kidnaps: teleports per session; piece_s: driving time between them (s).
        free_duration_s: length of each kidnap-free session (s).
        strategies: comma-separated back-end strategies.
        seed: world seed (the model's training world).
        max_modes: a ``mixture`` model's modes per frame given to the back end (0: its single
            moment-matched Gaussian; ``relocalize predict --max-modes``).
        overrides: ``key=value`` settings of the study's config (KidnapStudyConfig), as ``--set`` gives them.
        command: the command line's arguments, quoted in ``kidnap_regressor.md``.
    """

    model: str = ""
    root: str = "out/synth-kidnap"
    free_root: str = "out/synth-long"
    out: str = "out/kidnap-regressor"
    dates: str = KIDNAP_DATES
    free_dates: str = FREE_DATES
    kidnaps: int = 6
    piece_s: float = 132.0
    free_duration_s: float = 900.0
    strategies: str = "none,kernel,gate,robust,detect"
    seed: int = 0
    max_modes: int = 4
    overrides: tuple[str, ...] = ()
    command: tuple[str, ...] = ()


def run(cfg: KidnapRegressorConfig) -> Path:
    """The study with the model's measurements; returns the output folder (events.csv, runs.csv,
    summary.json, kidnap_regressor.md, config.toml, machine.json)."""
    t0 = time.perf_counter()
    machine = write_run_record(cfg.out, to_dict(cfg))
    summary = study(cfg)
    text = markdown(summary, cfg.command, time.perf_counter() - t0, machine)
    write_text_atomic(Path(cfg.out) / "kidnap_regressor.md", text)
    print(text)
    return Path(cfg.out)


def study(args: KidnapRegressorConfig) -> dict[str, Any]:
    """Every session replayed with every strategy; returns summary.json's content."""
    from relocalize.regressor.predict import cached_predict_session  # torch only here

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kidnap_dates = [d for d in args.dates.split(",") if d]
    free_dates = [d for d in args.free_dates.split(",") if d]
    duration_s = args.piece_s * (args.kidnaps + 1)
    ensure_sessions(Path(args.root), kidnap_dates, args.seed, kidnaps=args.kidnaps, duration_s=duration_s)
    ensure_sessions(Path(args.free_root), free_dates, args.seed, kidnaps=0, duration_s=args.free_duration_s)
    strategies = tuple(s for s in args.strategies.split(",") if s)
    names = ",".join(f'"{s}"' for s in strategies)
    chosen = [f"seed={args.seed}", f"strategies=[{names}]", f"full_strategies=[{names}]"]
    c = resolve(KidnapStudyConfig, overrides=[*chosen, *args.overrides])
    world = make_world(c.synth.world, args.seed)
    jobs = [("kidnap-long", Path(args.root), d) for d in kidnap_dates]
    jobs += [("free", Path(args.free_root), d) for d in free_dates]
    events: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    for index, (set_name, root, date) in enumerate(jobs):
        session = read_session(root, date)
        cache = out / "measurements"
        measurements = cached_predict_session(
            session, args.model, cache_dir=cache, device="cpu", max_modes=args.max_modes
        )
        task = StudyTask(set_name, index, date, strategies)
        for strategy in strategies:
            t0 = time.perf_counter()
            result = replay(session, measurements, dataclasses.replace(c.replay, strategy=strategy))
            ev_rows, run_row = evaluate_run(c, world, session, result.online, strategy, task)
            run_row["online_s"] = result.timing_s.get("online", time.perf_counter() - t0)
            events += ev_rows
            runs.append(run_row)
            recovered = sum(bool(r["recovered"]) for r in ev_rows)
            logger.info(
                "%s %s %s: %d/%d teleports recovered, %d declarations, %d false",
                set_name, date, strategy, recovered, len(ev_rows), run_row["declared"],
                run_row["false_declarations"],
            )  # fmt: skip
    write_table(out / "events.csv", EVENT_COLUMNS, events)
    write_table(out / "runs.csv", RUN_COLUMNS, runs)
    summary = summarize(events, runs, c)
    summary["model"] = str(args.model)
    summary["max_modes"] = args.max_modes
    summary["config"] = to_dict(c)
    summary["sessions"] = {"kidnap-long": kidnap_dates, "free": free_dates}
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def markdown(summary: dict[str, Any], argv: Sequence[str], elapsed_s: float, machine: dict[str, Any]) -> str:
    command = ".venv/bin/python pipelines/kidnap_regressor.py " + " ".join(shlex.quote(a) for a in argv)
    when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    s = summary["sessions"]
    return (
        f"### Kidnap recovery with the trained regressor ({when})\n\n"
        f"Command (wall time {elapsed_s / 60:.1f} min):\n\n    {command}\n\n"
        f"Model `{summary['model']}` ({summary.get('max_modes', 0)} modes per frame; 0: its single "
        f"Gaussian); teleport sessions {', '.join(s['kidnap-long'])}; kidnap-free "
        f"{', '.join(s['free'])}. Machine: {machine_line(machine)}.\n\n" + markdown_table(summary)
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="a trained checkpoint (relocalize train)")
    parser.add_argument("--root", default="out/synth-kidnap", help="root of the teleport sessions")
    parser.add_argument("--free-root", default="out/synth-long", help="root of the kidnap-free sessions")
    parser.add_argument("--out", default="out/kidnap-regressor")
    parser.add_argument("--dates", default=KIDNAP_DATES, help="teleport session dates")
    parser.add_argument("--free-dates", default=FREE_DATES, help="kidnap-free session dates")
    parser.add_argument("--kidnaps", type=int, default=6, help="teleports per session")
    parser.add_argument("--piece-s", type=float, default=132.0, help="driving time between teleports (s)")
    parser.add_argument("--free-duration-s", type=float, default=900.0)
    parser.add_argument("--strategies", default="none,kernel,gate,robust,detect")
    parser.add_argument("--seed", type=int, default=0, help="world seed (the model's training world)")
    parser.add_argument(
        "--max-modes", type=int, default=4, help="a mixture model's modes per frame (0: the Gaussian only)"
    )
    parser.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
        help="a key of the kidnap study's config, e.g. replay.backend.kidnap.window=10",
    )  # fmt: skip
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    keys = {f.name for f in dataclasses.fields(KidnapRegressorConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    flags["command"] = list(argv if argv is not None else sys.argv[1:])
    run(from_dict(KidnapRegressorConfig, flags))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
