"""``relocalize info SOURCE``: what a log holds, stream by stream."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from relocalize.cli.common import add_progress_argument

if TYPE_CHECKING:  # the readers are imported when a command runs, not for its --help
    from relocalize.io.nclt import NcltReadConfig
    from relocalize.types import Session


def add_source_arguments(parser: argparse.ArgumentParser) -> None:
    """SOURCE, --session and the MCAP / bag topic options shared by ``info``, ``convert`` and ``replay``."""
    parser.add_argument(
        "source",
        metavar="SOURCE",
        help="an NCLT root folder, a .mcap file or a rosbag2 bag (its folder, metadata.yaml or .db3)",
    )
    parser.add_argument(
        "--session",
        metavar="DATE",
        help="the NCLT session (YYYY-MM-DD), when the folder holds several (default: its only one)",
    )
    parser.add_argument(
        "--odometry-topic", metavar="TOPIC", help="MCAP / bag: the odometry topic to read (default: detected)"
    )
    parser.add_argument(
        "--measurement-topic",
        metavar="TOPIC",
        help="MCAP / bag: the measurement topic to read (default: detected)",
    )
    parser.add_argument(
        "--groundtruth-topic",
        metavar="TOPIC",
        help="MCAP / bag: the ground-truth topic to read (default: detected)",
    )


def open_from_args(args: argparse.Namespace, config: NcltReadConfig | None = None) -> Session:
    """The session named by :func:`add_source_arguments`' options."""
    from relocalize.io.nclt import NcltReadConfig
    from relocalize.io.source import open_source

    return open_source(
        args.source,
        args.session,
        config=config if config is not None else NcltReadConfig(),
        odometry_topic=args.odometry_topic,
        measurement_topic=args.measurement_topic,
        groundtruth_topic=args.groundtruth_topic,
    )


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "info",
        help="print what a log holds",
        description="Print what a log holds: world frame; per stream rows, rate, time span, largest gaps; "
        "odometry covariance kind; ground-truth coverage; images per camera; measurements; events; and "
        "everything the reader skipped or decided.",
    )
    add_source_arguments(parser)
    parser.add_argument("--all-cameras", action="store_true", help="NCLT: count the frames of every camera")
    add_progress_argument(parser, shows_progress=False)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.describe import describe
    from relocalize.io.nclt import NcltReadConfig

    config = NcltReadConfig(cameras=()) if args.all_cameras else NcltReadConfig()
    session = open_from_args(args, config)
    print(describe(session, config.max_gt_gap_s))
    return 0
