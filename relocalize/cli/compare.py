"""``relocalize compare RUN_DIR... --out DIR``: several replay runs in one table and overlaid figures.

Reads each replay output folder (its metrics.json, estimates.csv and trajectory files) and writes into
DIR compare.md (a table of ATE/RPE online and smoothed, NEES and measurement counts by status, with the
figures), compare.csv (the same table, one row per run) and PNG figures overlaying the runs'
trajectories, position error over time and error CDF. A value a run's metrics.json lacks shows as "—".
"""

from __future__ import annotations

import argparse
from pathlib import Path

from relocalize.cli.common import add_progress_argument

# relocalize.compare.FIGURE_DPI, here without importing matplotlib for --help (a test checks they agree).
FIGURE_DPI = 110


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``compare`` subcommand to ``subparsers``."""
    parser = subparsers.add_parser(
        "compare",
        help="compare several replay runs: one table (ATE/RPE, NEES, counts) and overlaid figures",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument(
        "runs", nargs="+", type=Path, metavar="RUN_DIR", help="replay output folders (their --out)"
    )
    parser.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="where to write the comparison (required)"
    )
    parser.add_argument(
        "--labels",
        metavar="A,B,...",
        help="comma-separated names of the runs, in order (default: the folders' names)",
    )
    parser.add_argument(
        "--dpi",
        type=int,
        default=FIGURE_DPI,
        metavar="N",
        help=f"resolution of the figures in dots per inch (default: {FIGURE_DPI})",
    )
    add_progress_argument(parser, shows_progress=False)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the comparison and print the path of compare.md."""
    from relocalize.compare import write_comparison

    labels = None if args.labels is None else [s.strip() for s in args.labels.split(",")]
    print(write_comparison(args.runs, args.out, labels=labels, dpi=args.dpi))
    return 0
