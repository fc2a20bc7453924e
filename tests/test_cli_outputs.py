"""Output folders: every command that writes a folder checks it first (one clear line, exit status 2,
nothing written), a failed replay leaves the folder as it was, and Ctrl-C is one line and exit 130."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from relocalize.cli import main
from relocalize.errors import ConfigError, DataError
from relocalize.io.atomic import check_output_dir, removing_new_files_on_error
from relocalize.io.nclt import write_session

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "experiments"))
from test_sweep_replay import loop_session  # noqa: E402


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    r = tmp_path_factory.mktemp("loop")
    write_session(r, loop_session(60))
    return r


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ----------------------------------------------------------------------------------------- the helper


def test_check_output_dir_refuses_each_bad_folder_and_creates_nothing(tmp_path: Path) -> None:
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "out" / "estimates.csv").mkdir(parents=True)
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "runs").write_text("x")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    before = listing(tmp_path)
    cases = {
        "": r"^--out: empty path",
        "   ": r"^--out: empty path",
        str(tmp_path / "a-file"): r"a-file: this is a file, not a folder",
        str(tmp_path / "a-file" / "sub" / "deeper"): r"a-file is a file, so no folder can be made under it",
        str(tmp_path / "dangling"): r"a symbolic link to .*nowhere, which does not exist",
        "/proc/relocalize-out": r"cannot create files in /proc \(",
    }
    for path, message in cases.items():
        with pytest.raises(ConfigError, match=message):
            check_output_dir(path)
    with pytest.raises(ConfigError, match=r"out/estimates.csv is a folder, but this command writes a file"):
        check_output_dir(tmp_path / "out", files=("config.toml", "estimates.csv"))
    with pytest.raises(ConfigError, match=r"runs is a file, but this command writes a folder"):
        check_output_dir(tmp_path / "sweep", folders=("runs",), flag="ROOT")
    assert listing(tmp_path) == before
    assert check_output_dir(tmp_path / "new" / "folder") == tmp_path / "new" / "folder"
    assert listing(tmp_path) == before  # nothing created, the probe removed


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in read-only folders")
def test_check_output_dir_refuses_a_read_only_folder(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(ConfigError, match=r"cannot create files in .*ro \(Permission denied"):
            check_output_dir(ro / "out")
    finally:
        ro.chmod(0o755)


@pytest.fixture
def immutable(tmp_path: Path) -> Iterator[Path]:
    """A folder with the immutable attribute (chattr +i: even root cannot create files in it)."""
    folder = tmp_path / "immutable"
    folder.mkdir()
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(folder)], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here (needs root and a file system that supports it)")
    try:
        yield folder
    finally:
        subprocess.run([chattr, "-i", str(folder)], check=True)


def test_check_output_dir_refuses_an_immutable_folder(immutable: Path) -> None:
    with pytest.raises(ConfigError, match=r"cannot create files in .*immutable \(Operation not permitted"):
        check_output_dir(immutable)
    with pytest.raises(ConfigError, match=r"cannot create files in .*immutable"):
        check_output_dir(immutable / "out")


def test_a_failed_block_removes_only_the_files_it_created(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(DataError), removing_new_files_on_error(out):
        out.mkdir()
        (out / "config.toml").write_text("x")
        raise DataError("failed")
    assert not out.exists()
    out.mkdir()
    (out / "mine.txt").write_text("kept")
    with pytest.raises(DataError), removing_new_files_on_error(out):
        (out / "estimates.partial.csv").write_text("x")
        raise DataError("failed")
    assert listing(out) == ["mine.txt"]
    with pytest.raises(KeyboardInterrupt), removing_new_files_on_error(out):
        (out / "estimates.partial.csv").write_text("x")
        raise KeyboardInterrupt
    assert listing(out) == ["estimates.partial.csv", "mine.txt"]  # an interrupted run keeps its results


# ------------------------------------------------------------------------------------ the commands


def test_replay_refuses_a_folder_named_like_an_output_and_leaves_nothing(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    (out / "estimates.csv").mkdir(parents=True)
    assert main(["replay", str(root), "--out", str(out), "--prior", "truth", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"relocalize replay: error: --out {out}: {out}/estimates.csv is a folder, but this command writes a "
        "file of that name; move it or choose another --out"
    ]
    assert listing(out) == ["estimates.csv"]  # no config.toml, no estimates.partial.csv


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ("", "empty path; name a folder"),
        ("{tmp}/file", "this is a file, not a folder"),
        ("{tmp}/file/sub", "is a file, so no folder can be made under it"),
        ("/proc/relocalize-out", "cannot create files in /proc"),
    ],
)
def test_every_folder_command_checks_its_folder_first(
    root: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    out: str,
    message: str,
) -> None:
    monkeypatch.chdir(tmp_path)  # what an empty path would write into
    (tmp_path / "file").write_text("x")
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[sweep]\nroot = "{root}"\n[axes]\nprior_offset_m = [0.0]\n', encoding="utf-8")
    folder = out.format(tmp=tmp_path)
    commands = {
        "replay": ["replay", str(root), "--out", folder, "--no-progress"],
        "sweep": ["sweep", str(spec), "--out", folder, "--executor", "serial", "--no-progress"],
        "kidnap": ["kidnap", "--out", folder, "--no-progress"],
        "synth": ["synth", folder, "--no-progress"],
    }
    for name, argv in commands.items():
        assert main(argv) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"relocalize {name}: error: ") and message in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "spec.toml"]


def test_report_refuses_a_folder_named_report_md(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = ["replay", str(root), "--out", str(out), "--prior", "truth", "--outputs", "tum,estimates,metrics"]
    assert main([*argv, "--no-progress"]) == 0
    (out / "report.md").mkdir()
    assert main(["report", str(out)]) == 2
    assert "report.md is a folder, but this command writes a file" in capsys.readouterr().err


def test_a_replay_that_fails_leaves_the_folder_as_it_was(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from relocalize.replay import outputs

    def broken(*args: object, **kwargs: object) -> None:
        raise DataError("the metrics cannot be written")

    monkeypatch.setattr(outputs, "write_estimates", broken)
    out = tmp_path / "out"
    assert main(["replay", str(root), "--out", str(out), "--prior", "truth", "--no-progress"]) == 2
    assert "the metrics cannot be written" in capsys.readouterr().err
    assert not out.exists()  # no config.toml, trajectories or estimates.partial.csv left behind


# ------------------------------------------------------------------------------------------ Ctrl-C


def run_until(argv: list[str], ready: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    """Run ``relocalize ARGV`` in a child that prints "ready" when the code in ``ready`` runs, and send
    it SIGINT on that line (as Ctrl-C would)."""
    script = tmp_path / "child.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys
            {textwrap.indent(textwrap.dedent(ready), "            ").strip()}
            from relocalize.cli import main
            sys.exit(main({argv!r}))
            """
        )
    )
    child = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert child.stdout is not None
    line = child.stdout.readline()
    assert line == "ready\n", line + (child.stderr.read() if child.stderr else "")
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    return subprocess.CompletedProcess(argv, child.returncode, out, err)


def test_ctrl_c_while_the_commands_load_is_one_line(root: Path, tmp_path: Path) -> None:
    ready = """
        import relocalize.cli as cli
        real = cli.build_parser
        def build_parser(*args, **kwargs):
            print("ready", flush=True)
            return real(*args, **kwargs)  # imports the subcommand: the SIGINT lands here
        cli.build_parser = build_parser
    """
    done = run_until(["info", str(root)], ready, tmp_path)
    assert done.returncode == 130
    assert done.stderr == "relocalize: interrupted\n"


def test_ctrl_c_during_a_replay_keeps_its_online_estimates(root: Path, tmp_path: Path) -> None:
    from relocalize.io.csvfiles import read_estimates

    ready = """
        import time
        from relocalize.backend import Backend
        real = Backend.add_frame
        calls = [0]
        def add_frame(self, *args, **kwargs):
            calls[0] += 1
            if calls[0] == 20:
                print("ready", flush=True)
            if calls[0] >= 20:
                time.sleep(0.05)  # the interrupt arrives long before the replay ends
            return real(self, *args, **kwargs)
        Backend.add_frame = add_frame
    """
    out = tmp_path / "out"
    done = run_until(["-q", "replay", str(root), "--out", str(out), "--prior", "truth"], ready, tmp_path)
    assert done.returncode == 130, done.stderr
    journal = out / "estimates.partial.csv"
    kept = read_estimates(journal)
    assert 19 <= len(kept) < 60
    assert done.stderr == (
        f"relocalize replay: interrupted; the online estimates of {len(kept)} frames kept in {journal}\n"
    )


def test_ctrl_c_while_the_kidnap_workers_start_is_one_line(tmp_path: Path) -> None:
    from test_kidnap_study import TINY
    from test_sweep_cli import interrupt_once_workers_start

    out = tmp_path / "out"
    argv = ["-q", "kidnap", "--out", str(out), "--workers", "2", "--strategies", "robust,detect"]
    for item in TINY:
        argv += ["--set", item]
    returncode, err = interrupt_once_workers_start(argv, 2)
    assert returncode == 130, err
    assert err == (
        f"relocalize kidnap: interrupted; the sessions done so far are in {out / 'events.csv'} and "
        f"{out / 'runs.csv'} (no summary.json)\n"
    )


def test_a_closed_pipe_ends_the_command_quietly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`relocalize info … | head -1`: the reader has closed the pipe before the command writes; the
    command stops without a traceback and with SIGPIPE's status (141), as a pipe's writer does."""
    import io
    import os

    from relocalize.cli import main

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone: every write raises BrokenPipeError (EPIPE)
    stdout = io.TextIOWrapper(io.FileIO(write_end, "w"), write_through=True)
    monkeypatch.setattr("sys.stdout", stdout)
    assert main(["info", "data/sample"]) == 141
    monkeypatch.undo()
    assert "Traceback" not in capsys.readouterr().err
