"""The ``relocalize`` command line: one module per subcommand, registered below.

Each subcommand module defines ``register(subparsers)``, which adds its parser and sets
``func=<callable(args) -> int>``. Errors of the project's hierarchy become one line on stderr and
exit code 2; logging is configured here, never in the library.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from relocalize import __version__
from relocalize.errors import RelocalizeError

# Subcommand modules, in the order `relocalize --help` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "relocalize.cli.info",
    "relocalize.cli.convert",
    "relocalize.cli.replay",
    "relocalize.cli.import_predictions",
    "relocalize.cli.report",
    "relocalize.cli.compare",
    "relocalize.cli.sweep",
    "relocalize.cli.kidnap",
    "relocalize.cli.train",
    "relocalize.cli.predict",
    "relocalize.cli.evaluate_regressor",
    "relocalize.cli.ensemble",
    "relocalize.cli.calibrate",
    "relocalize.cli.synth",
    "relocalize.cli.evaluate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="relocalize",
        description="Learned relocalization fused with odometry in a factor graph.",
    )
    parser.add_argument("--version", action="version", version=f"relocalize {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()  # imports every subcommand (a second or so): Ctrl-C may land here
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("relocalize: interrupted", file=sys.stderr)
        return 130
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except RelocalizeError as e:
        print(f"relocalize {args.command}: error: {one_line(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        # A command re-raises it with what it kept ("… kept in DIR"), said on the same line.
        kept = f"; {e}" if str(e) else ""
        print(f"relocalize {args.command}: interrupted{kept}", file=sys.stderr)
        return 130


def one_line(message: str) -> str:
    """``message`` on one line: a message that spans lines (a solver's text) has them joined by spaces."""
    return " ".join(part.strip() for part in message.splitlines() if part.strip())


if __name__ == "__main__":
    sys.exit(main())
