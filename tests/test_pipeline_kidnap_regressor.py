"""pipelines/kidnap_regressor.py end to end: rendered teleport and kidnap-free sessions, a tiny trained
mixture model predicting them, each strategy replayed and judged by the kidnap protocol."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from _pipelines import load_pipeline


@pytest.mark.slow
def test_kidnap_study_with_a_trained_model(tmp_path: Path) -> None:
    from relocalize.regressor.config import InputConfig, ModelConfig, RegressorConfig, TrainConfig
    from relocalize.regressor.datasets import open_dataset
    from relocalize.regressor.train import train_model

    pipe = load_pipeline("kidnap_regressor")
    kroot, froot, out = tmp_path / "kidnap", tmp_path / "free", tmp_path / "out"
    pipe.ensure_sessions(kroot, ["2012-01-15"], 0, kidnaps=1, duration_s=80.0)
    pipe.ensure_sessions(froot, ["2012-10-28"], 0, kidnaps=0, duration_s=60.0)

    def events(path: Path) -> list[dict[str, str]]:
        return list(csv.DictReader(path.open(encoding="utf-8")))

    assert len(events(kroot / "events_2012-01-15.csv")) == 1
    assert events(froot / "events_2012-10-28.csv") == []

    config = RegressorConfig(
        input=InputConfig(resize_short=16, crop_height=16, crop_width=64, grayscale=True),
        model=ModelConfig(head="mixture", width=8, feature_dim=32, mixture_anchors=16, heading_bins=12),
        train=TrainConfig(epochs=1, batch_size=64, device="cpu"),
    )
    data = open_dataset("nclt", kroot, ["2012-01-15"], frame_stride=4)
    train_model(data, None, config, tmp_path / "model.pt", progress=False)

    argv = [
        "--model", str(tmp_path / "model.pt"), "--root", str(kroot), "--free-root", str(froot),
        "--out", str(out), "--dates", "2012-01-15", "--free-dates", "2012-10-28",
        "--kidnaps", "1", "--piece-s", "40", "--strategies", "robust,detect",
        "--set", "replay.backend.kidnap.window=6",
    ]  # fmt: skip
    assert pipe.main(argv) == 0
    cache = out / "measurements" / "2012-01-15_cam5.csv"
    stamp = cache.stat().st_mtime_ns
    rows = list(csv.DictReader((out / "events.csv").open(encoding="utf-8")))
    assert sorted(r["strategy"] for r in rows) == ["detect", "robust"]  # one teleport, two strategies
    runs = list(csv.DictReader((out / "runs.csv").open(encoding="utf-8")))
    assert {(r["set"], r["strategy"]) for r in runs} == {
        ("kidnap-long", "robust"), ("kidnap-long", "detect"), ("free", "robust"), ("free", "detect")
    }  # fmt: skip
    assert all(float(r["km"]) > 0.0 for r in runs)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["config"]["replay"]["backend"]["kidnap"]["window"] == 6
    assert summary["sessions"] == {"kidnap-long": ["2012-01-15"], "free": ["2012-10-28"]}
    assert (
        summary["strategies"]["detect"]["kidnap-long"]["teleport"]["n"]
        + summary["strategies"]["detect"]["kidnap-long"]["teleport_featureless"]["n"]
        == 1
    )
    text = (out / "kidnap_regressor.md").read_text(encoding="utf-8")
    assert "| detect | kidnap-long |" in text and "| robust | free |" in text
    # a second run reads the cached measurements instead of predicting again
    assert pipe.main(argv) == 0
    assert cache.stat().st_mtime_ns == stamp
