"""``relocalize sweep SPEC --out DIR``: run a prior-sensitivity sweep (many replays) into one table."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from relocalize.experiments.runner import RESULTS_NAME, make_executor, run_sweep
from relocalize.experiments.sweep import load_spec


def register(subparsers: Any) -> None:
    """Add the ``sweep`` subcommand to ``subparsers``."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sweep",
        help="run a sweep of replays (prior offsets, sigmas, strategies, ...) into one result table",
        description=(
            "Expand a sweep spec (TOML: [sweep] root/sessions/measurements/mode, [base] replay keys, [axes] "
            "lists or ranges) and run every replay, in parallel, appending one row per run to DIR/"
            f"{RESULTS_NAME}. An interrupted sweep continues with --resume (same spec only)."
        ),
    )
    p.add_argument("spec", type=Path, metavar="SPEC", help="the sweep spec (TOML)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the sweep's folder")
    p.add_argument(
        "--executor",
        choices=("local", "ray", "serial"),
        default="local",
        help="local: a process pool (default); ray: Ray tasks; serial: in this process (debugging)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes / Ray CPUs (default: the number of CPUs)",
    )
    p.add_argument(
        "--address", default=None, metavar="ADDR", help="join this Ray cluster (with --executor ray)"
    )
    p.add_argument("--resume", action="store_true", help="continue the sweep in DIR, skipping finished runs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the sweep and print the table's path and the counts."""
    spec = load_spec(args.spec)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    executor = make_executor(args.executor, workers=workers, address=args.address)
    summary = run_sweep(
        spec, args.out, executor=executor, resume=args.resume, progress=not (args.no_progress or args.quiet)
    )
    if "report" in spec.output_kinds:
        write_run_reports(args.out, spec.output_runs)
    print(summary.results)
    print(
        f"{summary.ran} runs in {summary.wall_s:.1f} s ({summary.failed} failed), "
        f"{summary.skipped} already done, {summary.total} in the sweep"
    )
    return 0


def write_run_reports(out_dir: Path, run_ids: tuple[str, ...]) -> None:
    """``report.md`` and figures for the chosen runs that wrote their files (``[outputs] kinds`` has
    ``report``); a report needs estimates and metrics, so ask for those kinds too."""
    from relocalize.report import write_report

    for rid in run_ids:
        folder = out_dir / "runs" / rid
        if folder.is_dir() and not (folder / "report.md").exists():
            write_report(folder, title=f"sweep run {rid}")
