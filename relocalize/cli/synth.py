"""``relocalize synth ROOT``: write synthetic NCLT-style sessions (and their simulated measurements)."""

from __future__ import annotations

import argparse
import logging

from relocalize.cli.common import DeprecatedAlias, add_progress_argument, dates, deprecated
from relocalize.errors import ConfigError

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
    which = parser.add_mutually_exclusive_group()
    which.add_argument(
        "--sessions",
        metavar="D1,D2,...",
        help="the session dates, YYYY-MM-DD (default: the first --count NCLT dates)",
    )
    which.add_argument(
        "--count",
        type=int,
        default=None,
        metavar="N",
        help="the number of sessions: the first N NCLT dates (default 4)",
    )
    which.add_argument(
        "--dates",
        dest="sessions",
        action=DeprecatedAlias,
        new="--sessions D1,D2,...",
        metavar="D1,D2,...",
        help="deprecated spelling of --sessions D1,D2,... (default: none)",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="world and session seed (default 0)")
    parser.add_argument(
        "--config", action="append", default=[], metavar="FILE", help="TOML config file(s) (default: none)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a config key, e.g. camera.width_px=128, repeatable (default: none)",
    )
    parser.add_argument(
        "--kidnaps",
        type=int,
        default=None,
        metavar="K",
        help="teleports per session (default: the config's kidnap.count, 0)",
    )
    parser.add_argument(
        "--duration-s",
        type=float,
        default=None,
        metavar="T",
        help="session length in seconds (default: the config's route.duration_s, 900 s)",
    )
    parser.add_argument("--mcap", action="store_true", help="also write ROOT/<date>.mcap per session")
    add_progress_argument(parser)
    parser.set_defaults(func=run)


def sessions_from_args(args: argparse.Namespace) -> int | list[str] | None:
    """The sessions --sessions / --count name: a list of dates, a count, or None (the default count).
    ``--sessions N`` (a number, its meaning before --count) is the deprecated spelling of ``--count N``."""
    if args.sessions is not None and args.sessions.strip().isdigit():
        deprecated(f"--sessions {args.sessions.strip()} (a count)", f"--count {args.sessions.strip()}")
        return int(args.sessions)
    if args.sessions is not None:
        names = dates(args.sessions)
        if not names:
            raise ConfigError(f"--sessions: expected dates D1,D2,... (YYYY-MM-DD), found {args.sessions!r}")
        return names
    return None if args.count is None else int(args.count)


def run(args: argparse.Namespace) -> int:
    from relocalize.config import resolve
    from relocalize.io.atomic import check_output_dir
    from relocalize.synth.config import SynthConfig
    from relocalize.synth.session import write_synthetic_root

    sessions = sessions_from_args(args)
    overrides = list(args.overrides)
    if args.kidnaps is not None:
        overrides.append(f"kidnap.count={int(args.kidnaps)}")
    if args.duration_s is not None:
        overrides.append(f"route.duration_s={float(args.duration_s)}")
    config = resolve(SynthConfig, files=args.config, overrides=overrides)
    check_output_dir(args.root, files=("synthetic.toml",), flag="ROOT")
    written = write_synthetic_root(
        args.root,
        config,
        sessions,
        seed=args.seed,
        progress=not (args.no_progress or args.quiet),
        mcap=args.mcap,
    )
    print(f"wrote {len(written)} synthetic sessions under {args.root}: {', '.join(written)}")
    return 0
