"""``relocalize synth ROOT``: write synthetic NCLT-style sessions (and their simulated measurements)."""

from __future__ import annotations

import argparse
import logging

from relocalize.config import resolve
from relocalize.io.atomic import check_output_dir
from relocalize.synth.config import SynthConfig

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "synth",
        help="write synthetic NCLT-style sessions",
        description="Generate a synthetic campus and write sessions in the NCLT layout under ROOT: ground "
        "truth, 100 Hz odometry with per-step covariances, rendered Ladybug3-style frames, simulated "
        "regressor measurements and teleport events (plus an MCAP copy with --mcap). "
        "Deterministic by --seed.",
    )
    parser.add_argument("root", metavar="ROOT", help="output folder")
    parser.add_argument(
        "--sessions", type=int, default=None, metavar="N", help="number of sessions (default 4)"
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="world and session seed (default 0)")
    parser.add_argument("--dates", metavar="D1,D2,...", help="explicit session dates YYYY-MM-DD")
    parser.add_argument("--config", action="append", default=[], metavar="FILE", help="TOML config file")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a config key, e.g. camera.width_px=128",
    )
    parser.add_argument("--kidnaps", type=int, default=None, metavar="K", help="teleports per session")
    parser.add_argument("--duration-s", type=float, default=None, metavar="T", help="session length, seconds")
    parser.add_argument("--mcap", action="store_true", help="also write ROOT/<date>.mcap per session")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.synth.session import write_synthetic_root

    overrides = list(args.overrides)
    if args.kidnaps is not None:
        overrides.append(f"kidnap.count={int(args.kidnaps)}")
    if args.duration_s is not None:
        overrides.append(f"route.duration_s={float(args.duration_s)}")
    config = resolve(SynthConfig, files=args.config, overrides=overrides)
    check_output_dir(args.root, files=("synthetic.toml",), flag="ROOT")
    sessions: int | list[str] | None = args.sessions
    if args.dates:
        sessions = [d.strip() for d in args.dates.split(",") if d.strip()]
    dates = write_synthetic_root(
        args.root,
        config,
        sessions,
        seed=args.seed,
        progress=not (args.no_progress or args.quiet),
        mcap=args.mcap,
    )
    print(f"wrote {len(dates)} synthetic sessions under {args.root}: {', '.join(dates)}")
    return 0
