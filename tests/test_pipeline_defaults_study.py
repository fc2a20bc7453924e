"""pipelines/defaults_study.py: the scoring, the leave-one-log-out choice and the candidates, on hand-made
rows with a known answer; one log end to end on the KITTI route (skipped without ../shared)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from _pipelines import load_pipeline

study = load_pipeline("defaults_study")


def _row(log: str, cand: str, online: float, smoothed: float, odometry: float = 10.0) -> dict[str, Any]:
    return {
        "log": log,
        "candidate": cand,
        "online": online,
        "smoothed": smoothed,
        "odometry": odometry,
        "measurements": 5.0,
        "error": "",
    }


def test_score_is_the_ratio_to_the_best_preset_and_to_odometry_on_do_no_harm_logs() -> None:
    rows = [
        _row("a", "gate", 2.0, 1.0),
        _row("a", "detect", 4.0, 1.0),
        _row("a", "detect-inflate", 2.2, 1.21),
        _row("demo-cnn", "gate", 50.0, 40.0, odometry=5.0),
        _row("demo-cnn", "detect", 40.0, 30.0, odometry=5.0),
        _row("demo-cnn", "detect-inflate", 6.0, 6.0, odometry=5.0),
    ]
    score = study.scores(rows)
    assert score["a"]["gate"] == pytest.approx(1.0 / 1.1)
    assert score["a"]["detect"] == pytest.approx(4.0 / 2.2)
    assert score["a"]["detect-inflate"] == pytest.approx(1.1)  # smoothed 1.21 / (1.1 · 1.0)
    # demo-cnn is a do-no-harm log: online within 1.2 × odometry alone as well
    assert score["demo-cnn"]["detect"] == pytest.approx(40.0 / 6.0)
    assert score["demo-cnn"]["detect-inflate"] == pytest.approx(1.0)
    # the worst log decides: gate 50/6 on demo-cnn, detect-inflate 1.1 on a
    assert study.choose(score, ["a", "demo-cnn"], ["gate", "detect", "detect-inflate"]) == "detect-inflate"
    # leave demo-cnn out: on "a" alone gate is best
    assert study.choose(score, ["a"], ["gate", "detect", "detect-inflate"]) == "gate"


def test_second_rule_counts_failed_logs_then_the_geometric_mean() -> None:
    score = {"a": {"x": 0.9, "y": 1.5}, "b": {"x": 3.0, "y": 1.2}, "c": {"x": 0.8, "y": 0.9}}
    assert study._failures(score, ["a", "b", "c"], "x") == (1, pytest.approx((0.9 * 3.0 * 0.8) ** (1 / 3)))
    assert study._failures(score, ["a", "b", "c"], "y")[0] == 2


def test_candidates_are_at_most_twenty_and_each_is_a_valid_replay_config() -> None:
    assert len(study.CANDIDATES) <= 20
    assert set(study.PRESETS) <= set(study.CANDIDATES)
    for name in study.CANDIDATES:
        config = study.replay_config(name, study.FIRST).resolved()
        assert config.outputs == ("metrics",)
    assert set(study.DO_NO_HARM) <= set(study.LOGS)


def test_one_log_end_to_end(tmp_path: Path, shared_fixtures: Path) -> None:
    cfg = study.StudyConfig(
        out=str(tmp_path / "out"),
        logs=("kitti-good",),
        candidates=("gate", "detect"),
        fixtures=str(shared_fixtures),
        workers=1,
    )
    out = study.run(cfg)
    rows = study._read_rows(out / "results.csv")
    assert {r["candidate"] for r in rows} == {"gate", "detect"}
    for r in rows:
        assert r["error"] == "" and r["online"] < 3.0 and r["odometry"] > r["online"]
        assert math.isfinite(r["smoothed"])
    text = (out / "defaults_study.md").read_text(encoding="utf-8")
    assert "Chosen on all 1 scored logs" in text and "| kitti-good |" in text
    assert (out / "config.toml").is_file() and (out / "machine.json").is_file()
    # a rerun resumes: nothing is replayed again, the rows stay
    assert study._read_rows(study.run(cfg) / "results.csv") == rows
