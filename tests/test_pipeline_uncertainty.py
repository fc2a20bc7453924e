"""pipelines/uncertainty.py end to end on a tiny synthetic root: a mixture and a heteroscedastic head
trained, evaluated (with the other calibrations beside the stored one) and fused in replays."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from _pipelines import load_pipeline


@pytest.mark.slow
def test_uncertainty_study_on_a_tiny_root(tmp_path: Path) -> None:
    from relocalize.synth import SynthConfig
    from relocalize.synth.session import write_synthetic_root

    root, out = tmp_path / "root", tmp_path / "out"
    base = SynthConfig()
    config = dataclasses.replace(base, route=dataclasses.replace(base.route, duration_s=60.0))
    write_synthetic_root(root, config, ["2012-01-08", "2012-04-29", "2012-02-04", "2012-10-28"], 0)
    pipe = load_pipeline("uncertainty")
    args = [
        "--root", str(root), "--out", str(out), "--train", "2012-01-08,2012-04-29", "--val", "2012-02-04",
        "--test", "2012-10-28", "--heads", "mixture,heteroscedastic", "--frame-stride", "2", "--threads", "1",
        "--set", "train.epochs=2", "--set", "input.resize_short=16", "--set", "input.crop_height=16",
        "--set", "input.crop_width=64", "--set", "model.mixture_anchors=32", "--set", "model.width=8",
        "--markdown", str(out / "summary.md"), "--no-progress",
    ]  # fmt: skip
    assert pipe.main(args) == 0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    mixture, hetero = summary["reports"]["mixture"], summary["reports"]["heteroscedastic"]
    # the mixture head is calibrated by its likelihood, and the χ² statistics are reported beside it
    assert set(mixture["other_calibrations"]) == {"median", "winsorized"}
    assert mixture["calibration_scales"] == {"position": 1.0, "heading": 1.0}
    assert set(mixture["mixture_calibration"]) == {"place_temperature", "heading_temperature",
                                                   "within_place_factor"}  # fmt: skip
    assert set(hetero["other_calibrations"]) == {"winsorized"}
    for report in (mixture, hetero):
        assert report["frames"] == summary["frames"]["test"] > 0
        assert set(report["fused"]) == {"detect", "robust"}
    text = (out / "summary.md").read_text(encoding="utf-8")
    assert "| mixture |" in text and "likelihood: T " in text and "median: " in text
    # the run record: the resolved flags read back, the machine described from the machine
    from relocalize.config import resolve
    from relocalize.provenance import machine_line, read_machine

    saved = resolve(pipe.UncertaintyConfig, files=[out / "config.toml"])
    assert (saved.root, saved.heads, saved.frame_stride) == (str(root), "mixture,heteroscedastic", 2)
    assert summary["machine"] == machine_line(read_machine(out / "machine.json"))
