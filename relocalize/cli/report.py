"""``relocalize report DIR``: write report.md and its PNG figures from a replay's output folder."""

from __future__ import annotations

import argparse
from typing import Any

from relocalize.cli.common import add_progress_argument


def register(subparsers: Any) -> None:
    """Add the ``report`` subcommand to ``subparsers``."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "report",
        help="write report.md and PNG figures from a replay's output folder",
        description=(
            "Read a replay's output folder (estimates.csv, trajectory_*.tum, groundtruth.tum, metrics.json, "
            "config.toml) and write report.md with its PNG figures beside them."
        ),
    )
    p.add_argument("dir", metavar="DIR", help="the replay's output folder (its --out)")
    p.add_argument("--title", default=None, help="the report's heading (default: the folder's name)")
    add_progress_argument(p, shows_progress=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the report and print its path."""
    from relocalize.io.atomic import check_output_dir
    from relocalize.report import write_report

    check_output_dir(args.dir, files=("report.md",), flag="DIR")
    path = write_report(args.dir, title=args.title)
    print(path)
    return 0
