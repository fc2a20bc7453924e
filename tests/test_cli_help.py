"""Every subcommand's --help: each option that takes a value states its default (or that it is required),
each physical quantity its unit, no Sphinx markup; the lazy listing agrees with the commands' own."""

from __future__ import annotations

import argparse
import re

import pytest

from relocalize.cli import COMMANDS, build_parser, main
from relocalize.cli.common import PlainHelpFormatter

# An option is a physical quantity when its dest or help says so...
QUANTITY_DEST = re.compile(
    r"sigma|offset|duration|period|radius|distance|delta|t_max|_m$|_s$|_deg$|_rad$|_us$|rate$"
)
QUANTITY_HELP = re.compile(r"metre|meter|second|degree|radian|σ|sigma|duration|period|radius|distance")
# ... and then its help must name a unit.
UNIT = re.compile(
    r"(?<![\w'])(m|s|deg|rad|µs|us|ms|Hz|px)(?![\w'])|metres|seconds|degrees|radians|microseconds"
)
MARKUP = ("``", ":func:", ":class:", ":mod:", ":meth:", ":data:", ":attr:", ":ref:")


def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (action,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The actions that take a value (not flags, not -h)."""
    return [
        a
        for a in parser._actions
        if a.nargs != 0 and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))
    ]


def shown_help(action: argparse.Action) -> str:
    """An option's help as --help prints it (markup removed, "(required)" added)."""
    return PlainHelpFormatter("relocalize")._expand_help(action) if action.help else ""


SUBPARSERS = subparsers()


def test_every_command_is_listed_with_its_own_summary() -> None:
    parser = build_parser()
    (action,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    own = {c.dest: c.help for c in action._choices_actions}
    assert own == {name: summary for name, _, summary in COMMANDS}


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_every_option_states_its_default_or_that_it_is_required(command: str) -> None:
    missing = []
    for action in options(SUBPARSERS[command]):
        text = shown_help(action).lower()
        if not action.option_strings and action.nargs not in ("?", "*"):
            continue  # a positional argument that must be given
        if "default" not in text and "required" not in text:
            missing.append("/".join(action.option_strings) or action.dest)
    assert not missing, f"relocalize {command}: no default stated for {missing}"


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_every_physical_quantity_states_its_unit(command: str) -> None:
    missing = []
    for action in options(SUBPARSERS[command]):
        text = shown_help(action)
        quantity = QUANTITY_DEST.search(action.dest) or QUANTITY_HELP.search(text)
        if quantity and not UNIT.search(text):
            missing.append("/".join(action.option_strings) or action.dest)
    assert not missing, f"relocalize {command}: no unit stated for {missing}"


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_help_is_plain_text(command: str) -> None:
    text = SUBPARSERS[command].format_help()
    found = [m for m in MARKUP if m in text]
    assert not found, f"relocalize {command} --help shows markup {found}"


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_every_command_takes_no_progress(command: str) -> None:
    flags = {s for a in SUBPARSERS[command]._actions for s in a.option_strings}
    assert "--no-progress" in flags


def test_the_unit_check_catches_a_missing_unit() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--lag", type=float, default=1.0, help="duration of the lag (default 1)")
    parser.add_argument("--gap", type=float, default=1.0, help="duration of the gap, s (default 1)")
    flagged = [
        a.dest
        for a in options(parser)
        if QUANTITY_HELP.search(a.help or "") and not UNIT.search(a.help or "")
    ]
    assert flagged == ["lag"]


def test_the_top_level_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for name, _, _ in COMMANDS:
        assert name in out
    assert "relocalize COMMAND --help" in out


def test_an_unknown_command_is_refused_naming_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["replya", "x"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'replya'" in err and "replay" in err


def test_the_compare_dpi_default_is_the_library_s() -> None:
    from relocalize.cli.compare import FIGURE_DPI
    from relocalize.compare import FIGURE_DPI as LIBRARY_DPI

    assert FIGURE_DPI == LIBRARY_DPI
