"""Start-up: `relocalize --help` and `relocalize replay --help` load none of the heavy dependencies (a
structural check in a fresh interpreter, never a timing); the progress display and the deprecated
spellings of the command line."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from relocalize.cli import main
from relocalize.progress import LineProgress, progress, progress_bar, showing_progress

HEAVY = ("scipy.stats", "matplotlib", "gtsam", "torch")


def loaded_after(argv: list[str]) -> dict[str, bool]:
    """Which of HEAVY are in sys.modules after ``main(argv)`` in a fresh interpreter."""
    code = (
        "import json, sys\n"
        "from relocalize.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print(json.dumps({{m: m in sys.modules for m in {HEAVY!r}}}), file=sys.stderr)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return dict(json.loads(done.stderr.strip().splitlines()[-1]))


@pytest.mark.parametrize("argv", [["--help"], ["replay", "--help"], ["--version"]])
def test_help_loads_no_heavy_dependency(argv: list[str]) -> None:
    loaded = loaded_after(argv)
    assert not any(loaded.values()), (
        f"relocalize {' '.join(argv)} loaded {[m for m, v in loaded.items() if v]}"
    )


def test_the_check_sees_a_heavy_import() -> None:
    # `report --help` is not required to be light; its module imports matplotlib through the report's
    # figures only when it runs, but `compare`'s library does: importing it must show up.
    code = "import sys, relocalize.compare; print('matplotlib' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.strip() == "True"


# ------------------------------------------------------------------------------------------ progress


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_line_progress_prints_a_line_per_tenth_and_no_carriage_returns() -> None:
    out, clock = io.StringIO(), Clock()
    bar = LineProgress(total=100, desc="replay", unit="frame", file=out, clock=clock)
    for _ in range(100):
        clock.t += 0.01
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines[0] == "replay: 0/100 frame (0%), 0.0 s"
    assert lines[-1] == "replay: 100/100 frame (100%), 1.0 s"
    assert [line.split()[1] for line in lines] == [f"{k}/100" for k in range(0, 101, 10)]


def test_line_progress_prints_every_few_seconds_between_tenths() -> None:
    out, clock = io.StringIO(), Clock()
    bar = LineProgress(total=1000, desc="sweep", unit="run", file=out, clock=clock)
    clock.t = 6.0
    bar.update(1)  # 0.1 %: only the period has passed
    bar.set_postfix_str("failed=0")
    clock.t = 7.0
    bar.update(1)  # neither
    bar.close()
    assert out.getvalue().splitlines() == [
        "sweep: 0/1000 run (0%), 0.0 s",
        "sweep: 1/1000 run (0%), 6.0 s",
        "sweep: 2/1000 run (0%), 7.0 s, failed=0",
    ]


def test_progress_follows_the_scope_and_is_silent_by_default() -> None:
    out = io.StringIO()  # not a terminal: plain lines
    bar = progress_bar(total=3, desc="x", unit="item", file=out)
    bar.update(3)
    bar.close()
    assert out.getvalue() == ""
    with showing_progress(True):
        bar = progress_bar(total=3, desc="x", unit="item", file=out)
        bar.update(3)
        bar.close()
    assert out.getvalue().splitlines()[-1].startswith("x: 3/3 item (100%)")
    assert list(progress(range(4), desc="y", unit="item", enabled=False)) == [0, 1, 2, 3]


# ---------------------------------------------------------------------------- deprecated spellings


def test_data_flag_still_works_with_a_note(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # No --sessions for an NCLT root: the same error by either spelling, after the note.
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt")]) == 2
    err = capsys.readouterr().err
    assert "relocalize: --data ROOT is deprecated; write ROOT as the first argument" in err
    assert "--sessions D1,D2 is required for an NCLT-layout ROOT" in err
    assert main(["train", str(tmp_path), "--out", str(tmp_path / "m.pt")]) == 2
    err = capsys.readouterr().err
    assert "deprecated" not in err and "--sessions D1,D2 is required" in err


def test_a_root_given_twice_or_not_at_all_is_one_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", str(tmp_path), "--data", str(tmp_path / "b"), "--out", "m.pt"]) == 2
    assert "the data root is given twice" in capsys.readouterr().err
    assert main(["train", "--sessions", "2012-01-08", "--out", "m.pt"]) == 2
    assert "the data root ROOT is required" in capsys.readouterr().err


def test_synth_sessions_as_a_count_is_the_deprecated_count(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from relocalize.cli.synth import sessions_from_args

    assert sessions_from_args(argparse.Namespace(sessions="3", count=None)) == 3
    assert "--sessions 3 (a count) is deprecated; write --count 3" in capsys.readouterr().err
    names = sessions_from_args(argparse.Namespace(sessions="2012-01-08, 2012-03-17", count=None))
    assert names == ["2012-01-08", "2012-03-17"]
    assert sessions_from_args(argparse.Namespace(sessions=None, count=2)) == 2
    assert capsys.readouterr().err == ""


def test_synth_dates_and_convert_progress_are_accepted_with_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from relocalize.cli import build_parser

    args = build_parser(("synth",)).parse_args(["synth", str(tmp_path), "--dates", "2012-01-08"])
    assert args.sessions == "2012-01-08"
    assert "--dates D1,D2,... is deprecated; write --sessions D1,D2,..." in capsys.readouterr().err
    args = build_parser(("convert",)).parse_args(["convert", "in", "out.mcap", "--progress"])
    assert not args.no_progress
    assert "--progress is deprecated" in capsys.readouterr().err
