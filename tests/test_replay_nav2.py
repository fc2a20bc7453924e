"""The nav2 ROS 2 log (/odom + /amcl_pose, all-zero odometry covariance) replays end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from relocalize.cli import main
from relocalize.geometry import between, wrap_angle
from relocalize.io.source import open_source
from relocalize.odometry import accumulate
from relocalize.replay import ReplayConfig, replay


def test_nav2_replay_follows_odometry_and_reports_nis(shared_fixtures: Path) -> None:
    session = open_source(shared_fixtures / "nav2_turtlebot.mcap")
    assert session.measurements is not None
    res = replay(session, session.measurements, ReplayConfig(outputs=("tum", "metrics")))
    # All-zero odometry covariance: the configured noise model is used, and said so.
    assert res.metrics["odometry_noise"]["source"] == "model"
    assert "noise model" in res.metrics["odometry_noise"]["detail"]
    # The first /amcl_pose precedes the first /odom: dropped and counted, never placed on the chain.
    assert res.counts["dropped_outside_odometry"] == 1
    n = len(res.online)
    assert n == len(session.measurements) - 1 and len(res.smoothed) == n
    # Smooth: between AMCL updates the smoothed motion is the odometry's, to a few centimetres.
    odo = session.primary_odometry()
    rel = accumulate(odo, res.smoothed.utime, ReplayConfig().accumulator)
    step = between(res.smoothed.pose[:-1], res.smoothed.pose[1:])
    d = step - rel.delta
    d[:, 2] = wrap_angle(d[:, 2])
    assert np.max(np.linalg.norm(d[:, :2], axis=1)) < 0.10
    assert np.max(np.abs(d[:, 2])) < 0.05
    # ... and close to AMCL, which it fuses (AMCL is ~ decimetre-accurate in this simulation).
    gap = np.linalg.norm(res.smoothed.pose[:, :2] - res.measurements.pose[:, :2], axis=1)
    assert np.median(gap) < 0.3
    # NIS against AMCL's own covariances is reported (3-dof, full pose); no ground truth, so no NEES.
    nis = res.metrics["consistency"]["nis"]["full_pose"]
    assert nis["dof"] == 3 and nis["n"] == n - 1 and nis["mean"] > 0
    assert res.metrics["consistency"]["nees"] is None and res.groundtruth is None


def test_nav2_cli_with_topics(shared_fixtures: Path, tmp_path: Path) -> None:
    rc = main(
        [
            "-q", "replay", str(shared_fixtures / "nav2_turtlebot.mcap"), "--out", str(tmp_path),
            "--odometry-topic", "/odom", "--measurement-topic", "/amcl_pose", "--outputs", "tum,metrics",
        ]
    )  # fmt: skip
    assert rc == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["world_frame"] == "ENU" and metrics["groundtruth"] is False
    assert not (tmp_path / "groundtruth.tum").exists()
