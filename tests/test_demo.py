"""The demo end to end: synthetic session → replay → report, the kidnap example and the prior sweep,
with accuracy floors on the numbers."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _pipelines import load_pipeline

from relocalize.experiments.runner import read_results
from relocalize.io.csvfiles import read_estimates, read_events
from relocalize.io.tum import read_tum
from relocalize.types import interpolate_poses


def _row(text: str, first_cell: str) -> list[str]:
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == first_cell:
            return cells
    raise AssertionError(f"no table row {first_cell!r} in the report")


@pytest.mark.slow
def test_demo_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    demo = load_pipeline("demo")
    out = tmp_path / "demo"
    assert demo.main(["--out", str(out), "--duration-s", "300", "--quiet"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1] == str(out / "report.md")

    for name in (
        "report.md",
        "demo.toml",
        "machine.json",
        "replay.mcap",
        "metrics.json",
        "config.toml",
        "estimates.csv",
        "trajectory_online.tum",
        "trajectory_smoothed.tum",
        "groundtruth.tum",
        "session_info.txt",
    ):
        assert (out / name).is_file(), name
    for name in ("trajectory", "measurements", "error_over_time", "error_cdf", "consistency"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:4] == b"\x89PNG", name
        assert png.stat().st_size > 10_000, name  # a drawn figure, not an empty canvas
    assert (out / "synthetic" / "sensor_data" / "2012-01-08" / "odometry_mu_100hz.csv").is_file()

    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    ate = {k: v["ate"]["translation_m"]["rmse"] for k, v in metrics["trajectories"].items()}
    # The fused estimates beat the raw measurements; smoothing beats the online estimate.
    assert ate["online"] < ate["measurements"]
    assert ate["smoothed"] <= ate["online"]
    assert ate["online"] < 10.0 and ate["smoothed"] < 5.0

    text = (out / "report.md").read_text(encoding="utf-8")
    row = _row(text, "ATE translation RMSE [m]")
    header = _row(text, "metric")
    shown = dict(zip(header[1:], (float(c) for c in row[1:]), strict=True))
    assert shown["fused, online"] == pytest.approx(ate["online"], rel=1e-3)
    assert shown["measurements only"] == pytest.approx(ate["measurements"], rel=1e-3)
    assert "ground truth: **absent**" not in text
    counts = metrics["counts"]
    assert int(_row(text, "rejected")[1]) == counts["rejected"]

    config = demo.DemoConfig()
    from relocalize.config import resolve
    from relocalize.provenance import read_machine

    saved = resolve(demo.DemoConfig, files=[out / "demo.toml"])  # the resolved config reads back
    assert saved == demo.DemoConfig(out=str(out), duration_s=300.0)
    assert read_machine(out / "machine.json")["cpu_count"] >= 1
    _check_kidnap(out / "kidnap", config.recovery_tolerance_m)
    _check_prior_sweep(out / "prior_sweep", config)
    _check_extras(out, text)
    _check_regressor(out / "regressor", text)


def _check_regressor(folder: Path, text: str) -> None:
    """The shipped checkpoint's measurements (with their modes) on every frame of an unseen session, the
    replay, and the table showing them: fused online at most 0.7 × the better input alone."""
    from relocalize.io.csvfiles import read_measurements
    from relocalize.io.nclt import read_session

    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    assert summary["source"] == "shipped" and summary["session"] == "2012-10-28"
    frames = read_session(folder / "session", "2012-10-28").images[5]
    measured = read_measurements(folder / "measurements.csv").measurements
    assert np.array_equal(measured.utime, frames.utime)  # one prediction per rendered frame
    assert np.all(np.linalg.eigvalsh(measured.covariance) > 0)  # a usable covariance on every frame
    assert measured.modes is not None and summary["multimodal"]
    metrics = json.loads((folder / "replay" / "metrics.json").read_text(encoding="utf-8"))
    ate = {k: v["ate"]["translation_m"]["rmse"] for k, v in metrics["trajectories"].items()}
    # the PoseNet++ result: fused beats both the regressor alone and odometry alone, by 0.7 at least
    best_input = min(ate["measurements"], ate["odometry"])
    assert ate["online"] <= 0.7 * best_input and ate["smoothed"] <= 0.7 * best_input
    assert summary["online_over_best_input"] == pytest.approx(ate["online"] / best_input)
    assert metrics["counts"]["kidnaps_declared"] == 0  # a kidnap-free session
    extras = text[text.index("## Demo extras") : text.index("## Configuration")]
    row = _row(extras, "regressor alone")
    assert float(row[1]) == pytest.approx(ate["measurements"], abs=0.006)
    assert float(_row(extras, "fused, online")[1]) == pytest.approx(ate["online"], abs=0.006)
    assert "[replay report](regressor/replay/report.md)" in extras


def _online_error(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(utime, online position error) of a replay folder, from its estimates and ground truth files."""
    est = read_estimates(folder / "estimates.csv")
    truth = read_tum(folder / "groundtruth.tum")
    keep = est.valid & (est.utime >= truth.utime[0]) & (est.utime <= truth.utime[-1])
    err = np.linalg.norm(est.pose[keep, :2] - interpolate_poses(truth, est.utime[keep])[:, :2], axis=1)
    return est.utime[keep], err


def _check_kidnap(kidnap: Path, tolerance_m: float) -> None:
    summary = json.loads((kidnap / "summary.json").read_text(encoding="utf-8"))
    by_strategy = {r["strategy"]: r for r in summary["strategies"]}
    assert set(by_strategy) == {"detect", "robust"}
    events = read_events(kidnap / "synthetic" / "events_2012-01-08.csv")
    assert 1 <= len(events) <= 2 and all(k == "teleport" for k in events.kind)  # none featureless
    for strategy in by_strategy:
        folder = kidnap / strategy
        assert "## Kidnaps" in (folder / "report.md").read_text(encoding="utf-8")
        assert (folder / "kidnap.png").read_bytes()[:4] == b"\x89PNG"
    assert (kidnap / "kidnap_recovery.png").stat().st_size > 10_000
    # detect recovers from every teleport and, from the recovery to the next teleport, stays within the
    # tolerance (checked here from its files, not taken from the summary) — except while a provisional
    # declaration in a look-alike place stands before it is retracted (docs/kidnap.md): the online
    # estimates of those few frames stay where they were reported
    t, err = _online_error(kidnap / "detect")
    counts = json.loads((kidnap / "detect" / "metrics.json").read_text(encoding="utf-8"))["counts"]
    ends = [*events.utime[1:].tolist(), int(t[-1]) + 1]
    for e, end in zip(by_strategy["detect"]["events"], ends, strict=True):
        assert e["recovered"] and e["time_to_recover_s"] < 30.0
        after = (t >= e["recovery_utime"]) & (t < end)
        off = err[after] > tolerance_m
        assert after.sum() > 50 and off.mean() <= 0.05 and not off[-10:].any()
        if off.any():
            assert counts["kidnaps_retracted"] >= 1
    # robust never finds the robot again after the first teleport
    assert not any(e["recovered"] for e in by_strategy["robust"]["events"])
    t, err = _online_error(kidnap / "robust")
    assert float(err[t > events.utime[0]].min()) > tolerance_m
    table = (kidnap / "kidnap.md").read_text(encoding="utf-8")
    assert _row(table, "detect (default)")[1].startswith("yes")
    assert _row(table, "robust")[1].startswith("no")


def _check_prior_sweep(sweep: Path, config: Any) -> None:
    rows = list(read_results(sweep / "results.csv"))
    assert len(rows) == config.sweep_runs() == 2 * 3 * 2 * 3
    assert all(r["status"] == "ok" for r in rows), [r["failure"] for r in rows if r["status"] != "ok"]
    assert len({r["run_id"] for r in rows}) == len(rows)
    # the perfect prior converges at once with either strategy; detect converges from more priors
    perfect = [r for r in rows if r["prior_offset_m"] == 0 and r["prior_heading_offset_deg"] == 0]
    assert perfect and all(r["converged"] is True for r in perfect)
    converged = {
        s: sum(r["converged"] is True for r in rows if r["strategy"] == s) for s in ("robust", "detect")
    }
    assert converged["detect"] > converged["robust"]
    png = sweep / "heatmap.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 20_000


def _check_extras(out: Path, text: str) -> None:
    assert text.count("## Demo extras") == 1
    extras = text[text.index("## Demo extras") : text.index("## Configuration")]
    assert _row(extras, "detect (default)")[1].startswith("yes")
    assert _row(extras, "robust")[1].startswith("no")
    links = re.findall(r"\]\(([^)]+)\)", extras)
    for target in ("kidnap/detect/report.md", "kidnap/kidnap_recovery.png", "prior_sweep/heatmap.png"):
        assert target in links, target
    for target in links:
        assert (out / target).is_file(), target


def test_the_chain_of_steps(tmp_path: Path) -> None:
    demo = load_pipeline("demo")
    plain = list(demo.steps_for(demo.DemoConfig()))
    assert plain == [
        "synthesize",
        "read",
        "replay",
        "report",
        "kidnap",
        "prior sweep",
        "regressor",
        "extras",
    ]
    no_train = list(demo.steps_for(demo.DemoConfig(learned=False)))
    assert no_train == [n for n in plain if n != "regressor"]
    trained_here = list(demo.steps_for(demo.DemoConfig(regressor_model="")))
    assert trained_here == [*plain[:-2], "train", "regressor", "extras"]
    with_model = list(demo.steps_for(demo.DemoConfig(model="m.pt")))
    assert with_model == [
        "synthesize",
        "read",
        "predict",
        "replay",
        "report",
        "kidnap",
        "prior sweep",
        "extras",
    ]
    config = demo.parse_args(["--out", "x", "--duration-s", "12", "--model", "m.pt", "-q"])
    assert (config.out, config.duration_s, config.model) == ("x", 12.0, "m.pt")
    assert demo.parse_args(["--no-train"]).learned is False and demo.parse_args([]).learned is True
    # --config and --set reach every key; the flags win over both
    toml = tmp_path / "demo.toml"
    toml.write_text('seed = 4\nsweep_workers = 1\nkidnap_strategies = ["detect"]\n', encoding="utf-8")
    config = demo.parse_args(["--config", str(toml), "--set", "sweep_workers=3", "--seed", "7"])
    assert (config.seed, config.sweep_workers, config.kidnap_strategies) == (7, 3, ("detect",))
    from relocalize.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown configuration key no_such_key"):
        demo.parse_args(["--set", "no_such_key=1"])


def test_sweep_cells_and_kidnap_table() -> None:
    demo = load_pipeline("demo")
    c = demo.DemoConfig(
        sweep_strategies=("robust", "detect"),
        sweep_offsets_m=(0.0, 50.0),
        sweep_sigmas_m=(1.0, 10.0),
        sweep_heading_offsets_deg=(0.0, 90.0),
    )
    row = {"status": "ok", "converged": True, "final_error_m": 2.5, "convergence_time_s": 7.0}
    rows = [
        {**row, "strategy": "detect", "prior_sigma_m": 10.0, "prior_offset_m": 50.0,
         "prior_heading_offset_deg": 0.0},
        {**row, "strategy": "robust", "prior_sigma_m": 1.0, "prior_offset_m": 0.0,
         "prior_heading_offset_deg": 90.0, "converged": False, "convergence_time_s": None},
        {**row, "strategy": "robust", "prior_sigma_m": 10.0, "prior_offset_m": 0.0,
         "prior_heading_offset_deg": 0.0, "status": "failed"},
    ]  # fmt: skip
    err, conv = demo.sweep_matrices(rows, c)
    assert err.shape == conv.shape == (4, 4)  # rows (strategy, σ), columns (offset, heading offset)
    assert np.isfinite(err).sum() == 2 and np.isfinite(conv).sum() == 1
    assert err[3, 2] == 2.5 and conv[3, 2] == 7.0  # detect σ 10, 50 m 0°
    assert err[0, 1] == 2.5 and np.isnan(conv[0, 1])  # robust σ 1, 0 m 90°: never converged
    assert np.isnan(err[1, 0])  # a failed run is no cell

    recovered = {"recovered": True, "time_to_recover_s": 1.34}
    lost = {"recovered": False, "time_to_recover_s": None}
    table = demo.kidnap_table(
        [
            {"strategy": "a", "folder": "a", "events": [recovered, lost], "kidnaps_declared": 1,
             "online_ate_rmse_m": 3.0},
            {"strategy": "b", "folder": "b", "events": [lost], "kidnaps_declared": 0,
             "online_ate_rmse_m": 9.0},
        ],
        "kidnap/",
    )  # fmt: skip
    assert _row("\n".join(table), "a")[1:3] == ["partly (1 / 2)", "1.3, never"]
    assert _row("\n".join(table), "b")[1] == "no (0 / 1)"
    assert _row("\n".join(table), "a")[-1] == "[report](kidnap/a/report.md)"
