"""``relocalize convert SOURCE OUT.mcap``: a log (NCLT folder, MCAP, rosbag2 bag) as MCAP for Foxglove."""

from __future__ import annotations

import argparse
from pathlib import Path

from relocalize.cli.common import DeprecatedAlias, add_progress_argument
from relocalize.cli.info import add_source_arguments, open_from_args
from relocalize.errors import ConfigError


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "convert",
        help="convert a log to MCAP (project JSON + Foxglove schemas)",
        description="Read a log (NCLT root folder, MCAP file or rosbag2 bag) and write every stream it holds "
        "to an MCAP file, once in the project's JSON schemas (exact round trip) and once in Foxglove's.",
    )
    add_source_arguments(parser)
    parser.add_argument("output", metavar="OUT.mcap", help="the MCAP file to write (atomically)")
    parser.add_argument(
        "--image-format",
        choices=("png", "jpeg"),
        default="png",
        help="encoding of camera frames (default png)",
    )
    parser.add_argument(
        "--foxglove-encoding",
        choices=("protobuf", "json"),
        default="protobuf",
        help="encoding of the Foxglove display channels (default protobuf: compact; json: readable "
        "text); the project's own channels are JSON either way",
    )
    parser.add_argument("--no-images", action="store_true", help="leave camera frames out")
    add_progress_argument(parser)
    parser.add_argument(
        "--progress",
        action=DeprecatedAlias,
        nargs=0,
        new="nothing (progress is shown unless --no-progress)",
        help="deprecated, no effect: progress is shown by default",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if out.suffix.lower() != ".mcap":
        raise ConfigError(f"{out}: the output must be a .mcap file")
    if out.resolve() == Path(args.source).resolve():
        raise ConfigError(f"{out}: the output would overwrite the source")
    session = open_from_args(args)
    from relocalize.io.mcap_write import write_mcap

    write_mcap(
        out,
        session,
        image_format=args.image_format,
        include_images=not args.no_images,
        foxglove_encoding=args.foxglove_encoding,
        progress=None,  # shown unless --no-progress or -q (the command line's progress scope)
    )
    print(out)
    return 0
