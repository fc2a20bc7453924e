"""The sweep runner: result table, resume, failures, executors (with tiny run functions)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from relocalize.errors import ConfigError, DataError, InputFormatError
from relocalize.experiments.executors import LocalExecutor, SerialExecutor
from relocalize.experiments.results import Cell
from relocalize.experiments.runner import (
    RESULTS_NAME,
    SPEC_NAME,
    make_executor,
    read_results,
    run_sweep,
)
from relocalize.experiments.scoring import error_metrics
from relocalize.experiments.sweep import RunTask, SweepSpec, parse_spec
from relocalize.types import Estimates, PoseSeries

try:
    from test_sweep_spec import FakeReplayConfig
except ImportError:  # tests/experiments imported as a package
    from .test_sweep_spec import FakeReplayConfig  # type: ignore[no-redef]

HERE = Path(__file__).resolve().parent


# Run functions: module level, so that worker processes can import them.
def fake_run(task: RunTask) -> dict[str, Any]:
    """Deterministic metrics from the run's config; fails for one strategy."""
    cfg = task.config
    if cfg.get("strategy") == "broken":
        raise DataError("the broken strategy cannot run")
    dx, dy, _ = cfg.get("prior", {}).get("offset", (0.0, 0.0, 0.0))
    err = math.hypot(dx, dy) / 100.0 + float(cfg.get("seed", 0))
    return {"frames": 10, "online_ate_rmse_m": err, "final_error_m": err / 3, "converged": err < 5}


def interrupting_run(task: RunTask) -> dict[str, Any]:
    """Raises KeyboardInterrupt once the counter file says k runs were done."""
    counter = Path(os.environ["SWEEP_TEST_COUNTER"])
    n = int(counter.read_text()) if counter.exists() else 0
    if n >= int(os.environ["SWEEP_TEST_LIMIT"]):
        raise KeyboardInterrupt
    counter.write_text(str(n + 1))
    return fake_run(task)


def crashing_run(task: RunTask) -> dict[str, Any]:
    """Kills its worker process for seed 13 (a crash in native code)."""
    if task.config.get("seed") == 13:
        os._exit(3)
    return fake_run(task)


def make_spec(tmp_path: Path, axes: Mapping[str, Any], **sweep: Any) -> SweepSpec:
    doc = {"sweep": {"root": str(tmp_path), **sweep}, "axes": dict(axes)}
    return parse_spec(doc, base_dir=tmp_path, config_cls=FakeReplayConfig)


def rows(out: Path) -> list[dict[str, Cell]]:
    return list(read_results(out / RESULTS_NAME))


def by_id(rs: list[dict[str, Cell]]) -> dict[Cell, dict[str, Cell]]:
    ids = [r["run_id"] for r in rs]
    assert len(ids) == len(set(ids)), "a run is recorded twice"
    return {r["run_id"]: r for r in rs}


AXES = {"prior_offset_m": [0.0, 100.0, 1000.0], "prior_bearing_deg": [0.0, 90.0], "seed": [0, 1]}


def test_serial_sweep_writes_one_row_per_run_and_the_spec(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, AXES)
    out = tmp_path / "out"
    s = run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    assert (s.total, s.ran, s.failed, s.skipped) == (12, 12, 0, 0)
    rs = rows(out)
    assert len(by_id(rs)) == 12
    header = (out / RESULTS_NAME).read_text().splitlines()[0].split(",")
    assert header[:5] == ["run_id", "session", "prior_offset_m", "prior_bearing_deg", "seed"]
    r = next(r for r in rs if r["prior_offset_m"] == 1000.0 and r["seed"] == 1)
    assert r["status"] == "ok" and r["online_ate_rmse_m"] == pytest.approx(11.0)
    assert r["converged"] is False and r["convergence_time_s"] is None
    assert r["frames"] == 10 and r["session"] is None and r["failure"] is None
    assert (out / SPEC_NAME).exists()
    assert sorted(p.name for p in out.iterdir()) == [RESULTS_NAME, SPEC_NAME]


def test_failed_run_is_recorded_not_fatal(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, {"strategy": ["none", "broken", "robust"]})
    out = tmp_path / "out"
    s = run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    assert (s.ran, s.failed) == (3, 1)
    bad = [r for r in rows(out) if r["status"] == "failed"]
    assert len(bad) == 1 and bad[0]["strategy"] == "broken"
    assert bad[0]["failure"] == "the broken strategy cannot run"
    assert bad[0]["online_ate_rmse_m"] is None


def test_existing_results_need_resume_and_the_same_spec(tmp_path: Path) -> None:
    out = tmp_path / "out"
    spec = make_spec(tmp_path, AXES)
    run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    with pytest.raises(ConfigError, match="--resume"):
        run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    other = make_spec(tmp_path, {**AXES, "seed": [0, 1, 2]})
    with pytest.raises(ConfigError, match=r"different sweep spec \(differs in axes.seed\)"):
        run_sweep(
            other, out, resume=True, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig
        )
    s = run_sweep(
        spec, out, resume=True, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig
    )
    assert (s.skipped, s.ran) == (12, 0)
    assert len(rows(out)) == 12


def test_resume_after_keyboard_interrupt_records_every_run_once(tmp_path: Path, monkeypatch: Any) -> None:
    spec = make_spec(tmp_path, AXES)
    out = tmp_path / "out"
    monkeypatch.setenv("SWEEP_TEST_COUNTER", str(tmp_path / "count"))
    monkeypatch.setenv("SWEEP_TEST_LIMIT", "5")
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, executor=SerialExecutor(), run_fn=interrupting_run, config_cls=FakeReplayConfig)
    assert len(rows(out)) == 5
    monkeypatch.setenv("SWEEP_TEST_LIMIT", "1000")
    s = run_sweep(
        spec,
        out,
        resume=True,
        executor=SerialExecutor(),
        run_fn=interrupting_run,
        config_cls=FakeReplayConfig,
    )
    assert (s.skipped, s.ran) == (5, 7)
    full = tmp_path / "full"
    run_sweep(spec, full, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    assert by_id(rows(out)) == by_id(rows(full))


def test_partial_last_line_is_dropped_on_resume(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, AXES)
    out = tmp_path / "out"
    run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    table = out / RESULTS_NAME
    lines = table.read_text().splitlines(keepends=True)
    # A crash in the middle of writing the 9th row: 8 complete rows and half of the next.
    table.write_text("".join(lines[:9]) + lines[9][: len(lines[9]) // 2])
    s = run_sweep(
        spec, out, resume=True, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig
    )
    assert (s.skipped, s.ran) == (8, 4)
    assert table.read_text().endswith("\n")
    assert len(by_id(rows(out))) == 12


def test_a_corrupt_row_in_the_middle_is_an_error(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, AXES)
    out = tmp_path / "out"
    run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    table = out / RESULTS_NAME
    lines = table.read_text().splitlines(keepends=True)
    lines[3] = "garbage,row\n"
    table.write_text("".join(lines))
    with pytest.raises(InputFormatError, match="line 4"):
        run_sweep(
            spec, out, resume=True, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig
        )


def test_resume_after_the_process_is_killed(tmp_path: Path) -> None:
    """SIGKILL a sweep mid-way; the resumed sweep completes with every run exactly once."""
    out = tmp_path / "out"
    script = tmp_path / "sweep_child.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import sys, time
            sys.path.insert(0, {str(HERE)!r})
            from test_sweep_runner import make_spec, AXES, slow_run, FakeReplayConfig
            from pathlib import Path
            from relocalize.experiments.runner import run_sweep
            from relocalize.experiments.executors import SerialExecutor
            tmp = Path({str(tmp_path)!r})
            spec = make_spec(tmp, {{**AXES, "strategy": ["a", "b", "c", "d", "e"]}})
            run_sweep(spec, tmp / "out", executor=SerialExecutor(), run_fn=slow_run,
                      config_cls=FakeReplayConfig, resume=len(sys.argv) > 1)
            """
        )
    )
    child = subprocess.Popen([sys.executable, str(script)])
    table = out / RESULTS_NAME
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if table.exists() and len(table.read_text().splitlines()) > 6:
            break
        time.sleep(0.02)
    child.send_signal(signal.SIGKILL)
    child.wait()
    n_before = len(rows(out))
    assert 5 <= n_before < 60
    subprocess.run([sys.executable, str(script), "resume"], check=True, timeout=60)
    assert len(by_id(rows(out))) == 60


def slow_run(task: RunTask) -> dict[str, Any]:
    time.sleep(0.01)
    return fake_run(task)


def test_local_pool_of_two_gives_the_same_rows_as_one(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, {**AXES, "strategy": ["none", "broken"]})
    one, two = tmp_path / "one", tmp_path / "two"
    run_sweep(spec, one, executor=LocalExecutor(1), run_fn=fake_run, config_cls=FakeReplayConfig)
    s = run_sweep(spec, two, executor=LocalExecutor(2), run_fn=fake_run, config_cls=FakeReplayConfig)
    assert (s.ran, s.failed) == (24, 12)
    serial = tmp_path / "serial"
    run_sweep(spec, serial, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    assert by_id(rows(one)) == by_id(rows(two)) == by_id(rows(serial))


def test_a_worker_that_dies_fails_only_its_own_run(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, {"seed": [1, 2, 13, 4, 5]})
    out = tmp_path / "out"
    s = run_sweep(spec, out, executor=LocalExecutor(2), run_fn=crashing_run, config_cls=FakeReplayConfig)
    assert (s.ran, s.failed) == (5, 1)
    r = by_id(rows(out))
    dead = [x for x in r.values() if x["status"] == "failed"]
    assert [x["seed"] for x in dead] == [13] and "worker process died" in str(dead[0]["failure"])


@pytest.mark.ray
def test_ray_executor_gives_the_same_rows_as_the_local_one(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    from relocalize.experiments.ray_executor import RayExecutor

    spec = make_spec(tmp_path, {**AXES, "strategy": ["none", "broken"]})
    local, ray_out = tmp_path / "local", tmp_path / "ray"
    run_sweep(spec, local, executor=LocalExecutor(2), run_fn=fake_run, config_cls=FakeReplayConfig)
    s = run_sweep(spec, ray_out, executor=RayExecutor(2), run_fn=fake_run, config_cls=FakeReplayConfig)
    assert (s.ran, s.failed) == (24, 12)
    assert by_id(rows(local)) == by_id(rows(ray_out))


def test_error_metrics_convergence_and_statistics() -> None:
    t = np.arange(0, 11, dtype=np.int64) * 1_000_000
    truth = PoseSeries(t, np.zeros((11, 3)))
    err = np.array([np.nan, 50.0, 20.0, 4.0, 6.0, 3.0, 2.0, 1.0, 1.0, 1.0, 1.0])
    pose = np.stack([err, np.zeros(11), np.full(11, 0.1)], axis=1)
    cov = np.tile(np.eye(3), (11, 1, 1))
    online = Estimates(t, pose, cov, ("used",) * 11)
    m = error_metrics(online, truth, smoothed=PoseSeries(t, np.zeros((11, 3))), threshold_m=5.0)
    assert m["converged"] is True
    assert m["convergence_time_s"] == pytest.approx(5.0)  # stays below 5 m from row 5 on
    finite = err[1:]
    assert m["online_ate_rmse_m"] == pytest.approx(np.sqrt(np.mean(finite**2)))
    assert m["online_ate_max_m"] == 50.0 and m["online_ate_median_m"] == pytest.approx(np.median(finite))
    assert m["smoothed_ate_max_m"] == 0.0
    assert m["final_error_m"] == 1.0 and m["final_heading_error_deg"] == pytest.approx(np.degrees(0.1))
    m2 = error_metrics(online, truth, threshold_m=0.5, start_utime=-2_000_000)
    assert m2["converged"] is False and "convergence_time_s" not in m2
    m3 = error_metrics(online, truth, threshold_m=100.0, start_utime=-2_000_000)
    assert m3["convergence_time_s"] == pytest.approx(3.0)  # the first row has no estimate


def writing_run(task: RunTask) -> dict[str, Any]:
    """fake_run that also writes a file when the task asks for outputs."""
    if task.outputs and task.out_dir is not None:
        Path(task.out_dir).mkdir(parents=True)
        (Path(task.out_dir) / "estimates.csv").write_text("x\n")
    return fake_run(task)


def test_outputs_added_on_resume_are_written_without_new_rows(tmp_path: Path) -> None:
    doc = {"sweep": {"root": str(tmp_path)}, "axes": dict(AXES)}
    out = tmp_path / "out"
    spec = parse_spec(doc, base_dir=tmp_path, config_cls=FakeReplayConfig)
    run_sweep(spec, out, executor=SerialExecutor(), run_fn=writing_run, config_cls=FakeReplayConfig)
    before = (out / RESULTS_NAME).read_text()
    chosen = sorted(r["run_id"] for r in rows(out))[:2]
    doc["outputs"] = {"runs": chosen, "kinds": ["estimates"]}
    spec = parse_spec(doc, base_dir=tmp_path, config_cls=FakeReplayConfig)
    s = run_sweep(
        spec, out, resume=True, executor=SerialExecutor(), run_fn=writing_run, config_cls=FakeReplayConfig
    )
    assert s.ran == 0 and (out / RESULTS_NAME).read_text() == before
    assert sorted(p.name for p in (out / "runs").iterdir()) == chosen


def test_ray_executor_without_ray_says_how_to_install_it(monkeypatch: Any) -> None:
    from relocalize.errors import RelocalizeError
    from relocalize.experiments import ray_executor

    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    with pytest.raises(RelocalizeError, match=r"relocalize\[distributed\]"):
        ray_executor.RayExecutor(2)
    with pytest.raises(ConfigError, match="--address goes with --executor ray"):
        make_executor("local", workers=2, address="auto")


def sigint_state_run(task: RunTask) -> dict[str, Any]:
    """frames = 1 when this worker ignores SIGINT."""
    return {"frames": int(signal.getsignal(signal.SIGINT) == signal.SIG_IGN)}


def sleeping_run(task: RunTask) -> dict[str, Any]:
    """Quick for seed 0, a minute for the others."""
    if task.config.get("seed") != 0:
        time.sleep(60)
    return fake_run(task)


def test_workers_ignore_sigint(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, {"seed": [0, 1]})
    run_sweep(
        spec,
        tmp_path / "out",
        executor=LocalExecutor(1),
        run_fn=sigint_state_run,
        config_cls=FakeReplayConfig,
    )
    assert [r["frames"] for r in rows(tmp_path / "out")] == [1, 1]


def test_ctrl_c_stops_the_workers_without_waiting_for_their_runs(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, {"seed": [0, 1, 2, 3]})
    out = tmp_path / "out"

    def interrupt(row: Mapping[str, Cell]) -> None:
        raise KeyboardInterrupt  # Ctrl-C while the runner records the first row

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_sweep(
            spec,
            out,
            executor=LocalExecutor(2),
            run_fn=sleeping_run,
            config_cls=FakeReplayConfig,
            on_row=interrupt,
        )
    assert time.monotonic() - t0 < 45  # the sleeping runs (60 s) were stopped, not awaited
    assert [r["seed"] for r in rows(out)] == [0]


def test_a_header_cut_before_its_end_is_written_again(tmp_path: Path) -> None:
    spec = make_spec(tmp_path, AXES)
    out = tmp_path / "out"
    run_sweep(spec, out, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig)
    table = out / RESULTS_NAME
    header = table.read_text().splitlines(keepends=True)[0]
    table.write_text(header[: len(header) // 2])
    s = run_sweep(
        spec, out, resume=True, executor=SerialExecutor(), run_fn=fake_run, config_cls=FakeReplayConfig
    )
    assert (s.skipped, s.ran) == (0, 12)
    assert table.read_text().startswith(header) and len(by_id(rows(out))) == 12
