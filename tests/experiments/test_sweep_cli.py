"""``relocalize sweep``: the command line over the real replay."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from relocalize.cli import main
from relocalize.experiments.runner import RESULTS_NAME, SPEC_NAME, read_results
from relocalize.io.nclt import write_session

try:
    from test_sweep_replay import loop_session
except ImportError:  # tests/experiments imported as a package
    from .test_sweep_replay import loop_session  # type: ignore[no-redef]


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    r = tmp_path_factory.mktemp("loop")
    write_session(r, loop_session(60))
    return r


def write_spec(path: Path, root: Path, axes: str) -> Path:
    path.write_text(
        f'[sweep]\nroot = "{root}"\n[base]\nprior.mode = "truth"\n[axes]\n{axes}\n', encoding="utf-8"
    )
    return path


def test_cli_runs_resumes_and_refuses_a_changed_spec(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = write_spec(
        tmp_path / "s.toml", root, 'strategy = ["none", "robust"]\nprior_offset_m = [0.0, 50.0]'
    )
    out = tmp_path / "out"
    args = ["sweep", str(spec), "--out", str(out), "--executor", "serial", "--no-progress"]
    assert main(args) == 0
    assert "4 runs" in capsys.readouterr().out
    rows = list(read_results(out / RESULTS_NAME))
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert (out / SPEC_NAME).exists()
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    assert "0 runs" in capsys.readouterr().out and len(list(read_results(out / RESULTS_NAME))) == 4
    write_spec(spec, root, 'strategy = ["none", "robust"]\nprior_offset_m = [0.0, 60.0]')
    assert main([*args, "--resume"]) == 2
    assert "differs in axes.prior_offset_m" in capsys.readouterr().err


def test_cli_names_an_unknown_key_before_running(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = write_spec(tmp_path / "s.toml", root, 'strategy = ["none"]\nbackend.kernal = ["huber"]')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "unknown axis backend.kernal" in err
    assert not out.exists()


def test_cli_writes_files_and_a_report_only_for_the_chosen_run(root: Path, tmp_path: Path) -> None:
    from relocalize.experiments.sweep import expand, load_spec

    spec = write_spec(tmp_path / "s.toml", root, "prior_offset_m = [0.0, 20.0]")
    chosen = next(iter(expand(load_spec(spec)))).run_id
    text = spec.read_text(encoding="utf-8")
    spec.write_text(
        text + f'[outputs]\nruns = ["{chosen}"]\nkinds = ["tum", "estimates", "metrics", "report"]\n'
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--executor", "serial", "--no-progress"]) == 0
    assert [p.name for p in (out / "runs").iterdir()] == [chosen]
    files = {p.name for p in (out / "runs" / chosen).iterdir()}
    assert {"estimates.csv", "metrics.json", "trajectory_online.tum", "report.md"} <= files


@pytest.fixture(scope="module")
def mixed_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two sessions: 2012-01-08 with ground truth, 2012-01-15 without (every run on it fails)."""
    r = tmp_path_factory.mktemp("mixed")
    write_session(r, loop_session(40))
    write_session(r, dataclasses.replace(loop_session(40, seed=1), name="2012-01-15", groundtruth=None))
    return r


def test_a_sweep_whose_runs_all_failed_exits_1_and_says_where(
    mixed_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(
        f'[sweep]\nroot = "{mixed_root}"\nsessions = ["2012-01-15"]\n[axes]\nprior_offset_m = [0.0, 5.0]\n'
    )
    out = tmp_path / "out"
    args = ["sweep", str(spec), "--out", str(out), "--executor", "serial", "--no-progress"]
    assert main(args) == 1
    captured = capsys.readouterr()
    table = out / RESULTS_NAME
    assert captured.err.splitlines() == [
        f"relocalize sweep: all 2 runs failed; their reasons are in the failure column of {table}"
    ]
    assert "2 runs in" in captured.out
    assert main([*args, "--resume"]) == 1  # the table is still all failures


def test_a_sweep_with_some_failed_runs_exits_0_and_counts_them(
    mixed_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(
        f'[sweep]\nroot = "{mixed_root}"\nsessions = ["2012-01-08", "2012-01-15"]\n[base]\n'
        'prior.mode = "truth"\n[axes]\nprior_offset_m = [0.0, 5.0]\n'
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--executor", "serial", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[-1] == (
        f"2 of 4 runs failed; their reasons are in the failure column of {out / RESULTS_NAME}"
    )
    assert captured.err == ""


def test_resume_over_a_cut_header_writes_the_header_and_refuses_a_damaged_one(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = write_spec(tmp_path / "s.toml", root, "prior_offset_m = [0.0, 50.0]")
    out = tmp_path / "out"
    args = ["sweep", str(spec), "--out", str(out), "--executor", "serial", "--no-progress"]
    assert main(args) == 0
    table = out / RESULTS_NAME
    header, *body = table.read_text().splitlines(keepends=True)
    table.write_text(header[:17])  # a crash while the header was written: no row recorded yet
    assert main([*args, "--resume"]) == 0
    assert table.read_text().splitlines(keepends=True)[0] == header
    assert sorted(table.read_text().splitlines(keepends=True)[1:]) == sorted(body)
    table.write_text(header[:17] + "\n" + "".join(body))  # line 1 damaged, the rows intact
    before = table.read_text()
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"relocalize sweep: error: {table}, line 1: damaged header, or another sweep's: expected run_id,"
    )
    assert table.read_text() == before  # refused: nothing appended under a header that does not match


def sigint_handled(pid: str) -> bool:
    """Whether process ``pid`` catches or ignores SIGINT (Python has set its handler up)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    fields = dict(line.split(":\t", 1) for line in status.splitlines() if ":\t" in line)
    bits = int(fields.get("SigCgt", "0"), 16) | int(fields.get("SigIgn", "0"), 16)
    return bool(bits & (1 << (signal.SIGINT - 1)))


def interrupt_once_workers_start(argv: list[str], workers: int) -> tuple[int, str]:
    """Run ``relocalize ARGV`` in a child and send SIGINT to its whole process group (as Ctrl-C at a
    terminal) once its ``workers`` worker processes have started and set their SIGINT handling up
    (they are then importing their modules). Returns the exit status and stderr."""
    code = "import sys; from relocalize.cli import main; sys.exit(main(sys.argv[1:]))"
    child = subprocess.Popen(
        [sys.executable, "-c", code, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    children = Path(f"/proc/{child.pid}/task/{child.pid}/children")
    deadline = time.monotonic() + 120
    started: list[str] = []
    while time.monotonic() < deadline and child.poll() is None:
        with contextlib.suppress(OSError):
            started = children.read_text().split()
        # the resource tracker and the workers
        if len(started) > workers and all(sigint_handled(pid) for pid in started):
            break
        time.sleep(0.005)
    if len(started) <= workers:
        child.kill()
        child.communicate()
        pytest.skip("cannot see the child processes (/proc/PID/task/PID/children)")
    os.killpg(child.pid, signal.SIGINT)
    _, err = child.communicate(timeout=120)
    return child.returncode, err


def test_ctrl_c_while_the_workers_start_is_one_line_and_no_worker_traceback(
    root: Path, tmp_path: Path
) -> None:
    spec = write_spec(tmp_path / "s.toml", root, f"prior_offset_m = {[float(i) for i in range(40)]}")
    out = tmp_path / "out"
    argv = ["sweep", str(spec), "--out", str(out), "--workers", "2", "--no-progress"]
    returncode, err = interrupt_once_workers_start(argv, 2)
    assert returncode == 130, err
    assert re.fullmatch(
        rf"relocalize sweep: interrupted; \d+ of 40 runs recorded in {re.escape(str(out / RESULTS_NAME))}; "
        r"continue with --resume\n",
        err,
    ), err
