"""``relocalize kidnap --out DIR``: the kidnapped-robot experiment (random teleports, recovery per strategy).

Synthetic sessions with teleports and kidnap-free sessions, made in memory (no rendering), replayed with
each strategy; writes DIR/events.csv, DIR/runs.csv, DIR/summary.json, DIR/config.toml and prints the
per-strategy table. Keys of :class:`~relocalize.experiments.kidnap.KidnapStudyConfig` are set with
``--config FILE`` and ``--set key=value`` (e.g. ``--set kidnap_sessions=4``,
``--set replay.backend.kidnap.window=6``).
"""

from __future__ import annotations

import argparse
import logging
import sys

from relocalize.cli.common import add_progress_argument

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``kidnap`` subcommand to ``subparsers``."""
    parser = subparsers.add_parser(
        "kidnap",
        help="kidnapped-robot experiment: teleports, recovery and false declarations per strategy",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--config", metavar="FILE", action="append", default=[], help="TOML config file(s) (default: none)"
    )
    parser.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
        help="override a key of KidnapStudyConfig, repeatable (default: none)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=None, metavar="N",
        help="worker processes (default: the config's workers, 2)",
    )  # fmt: skip
    parser.add_argument(
        "--strategies", metavar="LIST",
        help="comma-separated strategies to compare (default: the config's strategies, "
        "none,kernel,gate,robust,detect)",
    )  # fmt: skip
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the study in DIR (same config, any --workers): keep its sessions, run the rest",
    )
    add_progress_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.config import resolve
    from relocalize.experiments.kidnap import (
        CONFIG_TOML,
        EVENTS_CSV,
        RUNS_CSV,
        SUMMARY_JSON,
        KidnapStudyConfig,
        markdown_table,
        run_study,
    )
    from relocalize.io.atomic import check_output_dir

    overrides = list(args.overrides)
    if args.workers is not None:
        overrides.insert(0, f"workers={int(args.workers)}")
    if args.strategies:
        names = [n.strip() for n in args.strategies.split(",") if n.strip()]
        overrides.insert(0, "strategies=[" + ",".join(f'"{n}"' for n in names) + "]")
    config = resolve(KidnapStudyConfig, files=args.config, overrides=overrides)
    out = check_output_dir(args.out, files=(CONFIG_TOML, EVENTS_CSV, RUNS_CSV, SUMMARY_JSON))
    try:
        summary = run_study(config, out, progress=not (args.no_progress or args.quiet), resume=args.resume)
    except KeyboardInterrupt:
        if not (out / RUNS_CSV).is_file():
            raise
        kept = f"the sessions done so far are in {out / EVENTS_CSV} and {out / RUNS_CSV} (no {SUMMARY_JSON})"
        raise KeyboardInterrupt(kept) from None
    print(markdown_table(summary), end="")
    print(f"kidnap study written to {args.out}")
    failed = summary["failed_sessions"]
    if failed:
        first = failed[0]
        print(
            f"relocalize kidnap: {len(failed)} sessions failed and are left out of the tables and the "
            f"summary (first: {first['set']} {first['session']}: {first['failure']}); "
            "run them again with --resume",
            file=sys.stderr,
        )
        return 1
    return 0
