"""The ``relocalize`` command line: one module per subcommand, registered below.

Each subcommand module defines ``register(subparsers)``, which adds its parser and sets
``func=<callable(args) -> int>``; it is imported only when its command is named (start-up stays short:
docs/cli.md). Errors of the project's hierarchy become one line on stderr and
exit code 2; logging is configured here, never in the library.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Collection, Sequence

from relocalize import __version__
from relocalize.cli.common import CommandParser, progress_wanted
from relocalize.errors import RelocalizeError
from relocalize.progress import showing_progress

# The subcommands, in the order `relocalize --help` lists them: (name, module, one-line summary). Only the
# module of the command named on the command line is imported (`relocalize --help` imports none of them);
# each module's `register` gives its parser the same summary (tests/test_cli_help.py checks).
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("info", "relocalize.cli.info", "print what a log holds"),
    ("convert", "relocalize.cli.convert", "convert a log to MCAP (project JSON + Foxglove schemas)"),
    (
        "replay",
        "relocalize.cli.replay",
        "replay a log through the back end (online + smoothed estimates, metrics, report)",
    ),
    (
        "import-predictions",
        "relocalize.cli.import_predictions",
        "turn a predictions CSV (utime,x,y[,theta]) or an hloc pose file into a measurements file with a "
        "fixed σ",
    ),
    ("report", "relocalize.cli.report", "write report.md and PNG figures from a replay's output folder"),
    (
        "compare",
        "relocalize.cli.compare",
        "compare several replay runs: one table (ATE/RPE, NEES, counts) and overlaid figures",
    ),
    (
        "sweep",
        "relocalize.cli.sweep",
        "run a sweep of replays (prior offsets, sigmas, strategies, ...) into one result table",
    ),
    (
        "kidnap",
        "relocalize.cli.kidnap",
        "kidnapped-robot experiment: teleports, recovery and false declarations per strategy",
    ),
    ("train", "relocalize.cli.train", "train the pose regressor"),
    ("predict", "relocalize.cli.predict", "predict measurements from a session's images"),
    (
        "evaluate-regressor",
        "relocalize.cli.evaluate_regressor",
        "evaluate a trained regressor against ground truth",
    ),
    ("ensemble", "relocalize.cli.ensemble", "combine trained checkpoints into one calibrated ensemble"),
    (
        "calibrate",
        "relocalize.cli.calibrate",
        "fit a trained model's (or ensemble's) calibration anew on held-out sessions",
    ),
    ("synth", "relocalize.cli.synth", "write synthetic NCLT-style sessions"),
    (
        "evaluate",
        "relocalize.cli.evaluate",
        "ATE / RPE of a TUM or KITTI trajectory against a reference (evo's definitions)",
    ),
)
# The modules alone, in the same order.
SUBCOMMANDS: tuple[str, ...] = tuple(module for _, module, _ in COMMANDS)


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The ``relocalize`` parser; ``commands`` names the subcommands whose modules are imported and
    registered in full (None: all of them), the others are listed by name and summary only."""
    parser = argparse.ArgumentParser(
        prog="relocalize",
        description="Learned relocalization fused with odometry in a factor graph.",
        epilog="relocalize COMMAND --help prints a command's options (docs/cli.md).",
    )
    parser.add_argument("--version", action="version", version=f"relocalize {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandParser)
    sub.required = True
    for name, module, summary in COMMANDS:
        if commands is None or name in commands:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=summary, add_help=False)
    return parser


def named_command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is not an option (the global options take no
    value), None when there is none or it is no command."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in {name for name, _, _ in COMMANDS} else None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    name = named_command(argv)
    try:
        # Imports the named command's module only (a second at most): Ctrl-C may land here.
        parser = build_parser(commands=() if name is None else (name,))
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("relocalize: interrupted", file=sys.stderr)
        return 130
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        with showing_progress(progress_wanted(args)):
            return int(args.func(args))
    except RelocalizeError as e:
        print(f"relocalize {args.command}: error: {one_line(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        # A command re-raises it with what it kept ("… kept in DIR"), said on the same line.
        kept = f"; {e}" if str(e) else ""
        print(f"relocalize {args.command}: interrupted{kept}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (`relocalize info … | head`): stop quietly, as a pipe's writer
        # killed by SIGPIPE does, and keep Python from failing again on flushing stdout at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141


def one_line(message: str) -> str:
    """``message`` on one line: a message that spans lines (a solver's text) has them joined by spaces."""
    return " ".join(part.strip() for part in message.splitlines() if part.strip())


if __name__ == "__main__":
    sys.exit(main())
