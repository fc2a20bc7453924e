"""The demo end to end: synthetic session → replay → report, with accuracy floors on the numbers."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

PIPELINE = Path(__file__).resolve().parents[1] / "pipelines" / "demo.py"


def _demo_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("relocalize_demo_pipeline", PIPELINE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file executes
    spec.loader.exec_module(module)
    return module


def _row(text: str, first_cell: str) -> list[str]:
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == first_cell:
            return cells
    raise AssertionError(f"no table row {first_cell!r} in the report")


@pytest.mark.slow
def test_demo_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    demo = _demo_module()
    out = tmp_path / "demo"
    assert demo.main(["--out", str(out), "--duration-s", "300", "--quiet"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1] == str(out / "report.md")

    for name in (
        "report.md",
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


def test_the_chain_of_steps() -> None:
    demo = _demo_module()
    plain = [name for name, _ in demo.steps_for(demo.DemoConfig())]
    assert plain == ["synthesize", "read", "replay", "report"]
    with_model = [name for name, _ in demo.steps_for(demo.DemoConfig(model=Path("m.pt")))]
    assert with_model == ["synthesize", "read", "predict", "replay", "report"]
    config = demo.parse_args(["--out", "x", "--duration-s", "12", "--model", "m.pt", "-q"])
    assert (config.out_dir, config.duration_s, config.model) == (Path("x"), 12.0, Path("m.pt"))
