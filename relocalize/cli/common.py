"""What every subcommand shares: plain-text help, the data-root and session flags, --no-progress, and
the deprecated spellings of earlier versions (accepted, with a one-line note on stderr).

The convention (docs/cli.md): the data a command reads is its first positional argument (``SOURCE``: a
log, an NCLT root, an MCAP file or a bag; ``ROOT``: a data root), ``--session DATE`` names one session of
it, ``--sessions D1,D2,...`` (and ``--val-sessions``) lists of dates, ``--count N`` a number of sessions.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from typing import Any

from relocalize.errors import ConfigError

# Sphinx / reStructuredText markup that docstrings used as descriptions may hold, shown as plain text.
_ROLE = re.compile(r":(?:func|class|meth|mod|attr|data|obj|exc|const|ref|doc):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str) -> str:
    """``text`` without Sphinx markup: ``:class:`~a.B``` → ``B``, double backticks dropped."""
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1] if "~" in m.group(0) else m.group(1), text)
    return _LITERAL.sub(r"\1", text)


class PlainHelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with Sphinx markup removed from descriptions and option help."""

    def _format_text(self, text: str) -> str:
        return super()._format_text(plain(text))

    def _expand_help(self, action: argparse.Action) -> str:
        text = plain(super()._expand_help(action))
        if action.required and action.option_strings and "required" not in text:
            text = f"{text} (required)"
        return text


class CommandParser(argparse.ArgumentParser):
    """The parser of one subcommand: plain-text help."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", PlainHelpFormatter)
        super().__init__(*args, **kwargs)


def deprecated(old: str, new: str) -> None:
    """The one-line note a deprecated spelling prints (on stderr; the command goes on)."""
    print(f"relocalize: {old} is deprecated; write {new}", file=sys.stderr)


class DeprecatedAlias(argparse.Action):
    """An old flag kept working: stores into ``dest`` like the new spelling and prints a note."""

    def __init__(self, option_strings: Sequence[str], dest: str, *, new: str, **kwargs: Any) -> None:
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        deprecated(f"{option_string} {self.metavar or ''}".strip(), self.new)
        setattr(namespace, self.dest, values)


def add_root_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """The data root as the first positional argument, ``ROOT`` (``--data ROOT``: deprecated)."""
    parser.add_argument("root", nargs="?", metavar="ROOT", help=f"{help} (required)")
    parser.add_argument(
        "--data",
        dest="data_flag",
        action=DeprecatedAlias,
        new="ROOT as the first argument",
        metavar="ROOT",
        default=None,
        help="deprecated spelling of ROOT (default: none)",
    )


def root_from_args(args: argparse.Namespace, command: str) -> str:
    """The data root of :func:`add_root_argument`: ROOT or ``--data ROOT``, exactly one of them.

    Raises:
        ConfigError: neither or both given.
    """
    root, flag = getattr(args, "root", None), getattr(args, "data_flag", None)
    if root is not None and flag is not None and root != flag:
        raise ConfigError(f"{command}: the data root is given twice (ROOT {root!r} and --data {flag!r})")
    if root is None and flag is None:
        raise ConfigError(f"{command}: the data root ROOT is required (relocalize {command} ROOT ...)")
    return str(root if root is not None else flag)


def dates(text: str | None) -> list[str]:
    """``D1,D2,...`` as a list (empty for None or an empty text)."""
    return [d.strip() for d in text.split(",") if d.strip()] if text else []


def add_progress_argument(parser: argparse.ArgumentParser, *, shows_progress: bool = True) -> None:
    """``--no-progress``; progress is shown on stderr by default (plain lines when it is not a terminal)."""
    parser.add_argument(
        "--no-progress",
        action="store_true",
        help="show no progress on stderr (default: shown, as plain lines when stderr is not a terminal)"
        if shows_progress
        else "accepted by every command; this one has no step long enough to show progress",
    )


def progress_wanted(args: argparse.Namespace) -> bool:
    """Whether the command shows progress: not with ``--no-progress`` or ``-q``."""
    return not (getattr(args, "no_progress", False) or getattr(args, "quiet", False))
