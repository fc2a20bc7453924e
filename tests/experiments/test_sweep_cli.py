"""``relocalize sweep``: the command line over the real replay."""

from __future__ import annotations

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
