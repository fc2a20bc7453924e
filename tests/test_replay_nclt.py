"""Real data: NCLT 2012-01-08 relative odometry + DSAC* position-only predictions (σ = 10 m) + real ground
truth, replayed with every default through the documented commands. Published on exactly this input:
predictions alone 12.32 m mean, GODSAC* 8.99 m, the PoseNet++ solver 20.4 m."""

from __future__ import annotations

import json
from pathlib import Path

from relocalize.cli import main

# Floors: measured with the defaults (docs/results.md) plus a small margin, so a regression fails.
ONLINE_MEAN_M = 4.0
SMOOTHED_MEAN_M = 1.5


def test_nclt_fixture_replay_with_defaults(shared_fixtures: Path, tmp_path: Path) -> None:
    root = shared_fixtures / "nclt_2012-01-08"
    meas = tmp_path / "dsacstar_measurements.csv"
    pred = root / "dsacstar_predictions_2012-01-08.csv"
    assert main(["-q", "import-predictions", str(pred), "--position-sigma", "10", "--out", str(meas)]) == 0
    out = tmp_path / "out"
    args = ["-q", "replay", str(root), "--measurements", str(meas), "--out", str(out), "--outputs", "metrics"]
    assert main(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    t = m["trajectories"]
    assert m["frames"] == 1500 and m["counts"]["dropped_outside_odometry"] == 0
    assert m["odometry_noise"]["source"] == "model"  # no odometry_cov.csv: the noise model, announced
    assert abs(t["measurements"]["ate"]["translation_m"]["mean"] - 12.32) < 0.01  # the published figure
    assert t["online"]["ate"]["translation_m"]["mean"] <= ONLINE_MEAN_M
    assert t["smoothed"]["ate"]["translation_m"]["mean"] <= SMOOTHED_MEAN_M
    assert t["smoothed"]["ate"]["translation_m"]["mean"] < t["odometry"]["ate"]["translation_m"]["mean"]
    assert m["counts"]["rejected"] > 0  # the gross outliers are gated, and counted
    assert m["consistency"]["nis"]["position_only"]["dof"] == 2
