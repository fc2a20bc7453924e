"""``relocalize sweep SPEC --out DIR``: run a prior-sensitivity sweep (many replays) into one table."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from relocalize.cli.common import add_progress_argument
from relocalize.errors import RelocalizeError
from relocalize.experiments.runner import (
    RESULTS_NAME,
    SPEC_NAME,
    STATUS_FAILED,
    make_executor,
    read_results,
    run_sweep,
)
from relocalize.experiments.sweep import load_spec
from relocalize.io.atomic import check_output_dir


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
    p.add_argument("--out", required=True, metavar="DIR", help="the sweep's folder")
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
        "--address",
        default=None,
        metavar="ADDR",
        help="join this Ray cluster (with --executor ray; default: start a local Ray)",
    )
    p.add_argument("--resume", action="store_true", help="continue the sweep in DIR, skipping finished runs")
    add_progress_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the sweep and print the table's path and the counts.

    Exit status 0 when at least one run of the table succeeded (failed runs are counted on the last
    line), 1 when every recorded run failed.
    """
    out = check_output_dir(args.out, files=(RESULTS_NAME, SPEC_NAME), folders=("runs",))
    spec = load_spec(args.spec)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    executor = make_executor(args.executor, workers=workers, address=args.address)
    try:
        summary = run_sweep(
            spec, out, executor=executor, resume=args.resume, progress=not (args.no_progress or args.quiet)
        )
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_kept_after_interrupt(out / RESULTS_NAME, spec.total_runs())) from None
    if "report" in spec.output_kinds:
        write_run_reports(out, spec.output_runs)
    print(summary.results)
    print(
        f"{summary.ran} runs in {summary.wall_s:.1f} s ({summary.failed} failed), "
        f"{summary.skipped} already done, {summary.total} in the sweep"
    )
    recorded, failed = count_failed(summary.results)
    if failed:
        where = f"their reasons are in the failure column of {summary.results}"
        if failed == recorded:
            print(f"relocalize sweep: all {recorded} runs failed; {where}", file=sys.stderr)
            return 1
        print(f"{failed} of {recorded} runs failed; {where}")
    return 0


def count_failed(results: Path) -> tuple[int, int]:
    """(rows, failed rows) of a result table."""
    recorded = failed = 0
    for row in read_results(results):
        recorded += 1
        failed += row.get("status") == STATUS_FAILED
    return recorded, failed


def _kept_after_interrupt(results: Path, total: int) -> str:
    if not results.is_file():
        return "no run was recorded"
    try:
        recorded = sum(1 for _ in read_results(results))
    except (OSError, UnicodeDecodeError, RelocalizeError):
        return f"the runs recorded so far are in {results}"
    return f"{recorded} of {total} runs recorded in {results}; continue with --resume"


def write_run_reports(out_dir: Path, run_ids: tuple[str, ...]) -> None:
    """``report.md`` and figures for the chosen runs that wrote their files (``[outputs] kinds`` has
    ``report``); a report needs estimates and metrics, so ask for those kinds too."""
    from relocalize.report import write_report

    for rid in run_ids:
        folder = out_dir / "runs" / rid
        if folder.is_dir() and not (folder / "report.md").exists():
            write_report(folder, title=f"sweep run {rid}")
