"""The replay: outputs and their schemas, config round trip, determinism, priors, the CLI end to end."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from relocalize.cli import main
from relocalize.config import resolve
from relocalize.errors import ConfigError, MissingInputError
from relocalize.io.csvfiles import read_estimates, read_measurements, write_measurements
from relocalize.io.nclt import write_session
from relocalize.io.tum import read_tum
from relocalize.replay import ReplayConfig, replay, write_outputs
from tests.replay_sessions import small_session

FAST_OUTPUTS = ("tum", "estimates", "metrics")


def test_replay_outputs_and_schemas(tmp_path: Path) -> None:
    session, meas = small_session()
    result = replay(session, meas, ReplayConfig(outputs=FAST_OUTPUTS))
    write_outputs(result, tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert {
        "config.toml",
        "trajectory_online.tum",
        "trajectory_smoothed.tum",
        "trajectory_odometry.tum",
        "groundtruth.tum",
        "estimates.csv",
        "measurements.csv",
        "metrics.json",
    } <= names
    header = (tmp_path / "estimates.csv").read_text().splitlines()[0]
    assert header == "utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt,status,mode"
    est = read_estimates(tmp_path / "estimates.csv")
    assert len(est) == len(meas) and set(est.status) <= {"used", "down-weighted", "rejected"}
    assert est.status[len(meas) // 2] == "rejected"  # the gross outlier
    line = (tmp_path / "trajectory_online.tum").read_text().splitlines()[0].split(" ")
    assert len(line) == 8 and line[3] == "0.0"
    online = read_tum(tmp_path / "trajectory_online.tum")
    np.testing.assert_allclose(online.pose, result.online.pose, atol=1e-9)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["schema"] == "relocalize.replay.metrics/1"
    assert m["counts"]["rejected"] >= 1 and m["counts"]["frames"] == len(meas)
    assert m["odometry_noise"]["source"] == "log"
    for series in ("online", "smoothed", "measurements", "odometry"):
        assert m["trajectories"][series]["ate"]["translation_m"]["mean"] >= 0
    assert m["trajectories"]["smoothed"]["ate"]["translation_m"]["mean"] < 0.5
    assert m["trajectories"]["online"]["ate"]["translation_m"]["mean"] < 1.0
    assert m["consistency"]["nees"]["dof"] == 3 and m["consistency"]["nis"]["full_pose"]["dof"] == 3
    assert "NaN" not in (tmp_path / "metrics.json").read_text()
    # The saved config reproduces itself; what the strategy resolved to is recorded, not read back.
    again = resolve(ReplayConfig, files=[tmp_path / "config.toml"])
    assert again == result.config
    assert again.backend.kernel is None and again.backend_config() == result.config.backend_config()
    saved = tomllib.loads((tmp_path / "config.toml").read_text())
    assert saved["resolved"]["backend"] == {
        "kernel": "dcs",
        "kernel_threshold": 1.0,
        "gate": True,
        "gate_probability": 0.9999,
        "detect_kidnaps": True,
    }


def test_same_inputs_give_identical_outputs(tmp_path: Path) -> None:
    session, meas = small_session(seed=3)
    for d in ("a", "b"):
        write_outputs(replay(session, meas, ReplayConfig(outputs=FAST_OUTPUTS)), tmp_path / d)
    for name in ("estimates.csv", "trajectory_smoothed.tum", "trajectory_online.tum"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_outputs_subset_and_config_always(tmp_path: Path) -> None:
    session, meas = small_session(frames=40)
    write_outputs(replay(session, meas, ReplayConfig(outputs=("tum",))), tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert "config.toml" in names and "trajectory_smoothed.tum" in names
    assert "estimates.csv" not in names and "metrics.json" not in names
    with pytest.raises(ConfigError, match="unknown output"):
        ReplayConfig(outputs=("tum", "pdf")).resolved()


def test_prior_modes_offset_and_sigmas() -> None:
    session, meas = small_session(frames=60, seed=1)
    truth0 = session.groundtruth.pose[0]  # type: ignore[union-attr]
    for mode in ("first", "truth", "0.5,-0.5,0.1"):
        res = replay(session, meas, ReplayConfig(prior=dataclasses.replace(ReplayConfig().prior, mode=mode)))
        assert np.all(res.online.valid)
        assert res.metrics["trajectories"]["smoothed"]["ate"]["translation_m"]["mean"] < 0.6
    off = ReplayConfig(
        prior=dataclasses.replace(
            ReplayConfig().prior, mode="truth", offset=(30.0, 0.0, 0.0), sigmas=(0.01, 0.01, 0.001)
        )
    )
    res = replay(session, meas, off)
    assert abs(res.online.pose[0, 0] - (truth0[0] + 30.0)) < 0.1  # a tight, wrong prior is obeyed
    no_gt = dataclasses.replace(session, groundtruth=None)
    with pytest.raises(MissingInputError, match="prior truth"):
        replay(no_gt, meas, ReplayConfig(prior=dataclasses.replace(ReplayConfig().prior, mode="truth")))


def test_prior_none_global_localization_position_only() -> None:
    session, meas = small_session(frames=120, seed=2, position_only=True)
    res = replay(session, meas, ReplayConfig(prior=dataclasses.replace(ReplayConfig().prior, mode="none")))
    first = res.counts["initialized_at_frame"]
    assert first is not None and 0 < first < 60
    assert not np.any(res.online.valid[:first]) and np.all(res.online.valid[first:])
    assert len(res.smoothed) == len(meas)  # the smoothed trajectory covers every frame
    assert res.metrics["trajectories"]["smoothed"]["ate"]["translation_m"]["mean"] < 1.0


def test_measurements_outside_odometry_are_dropped_and_counted() -> None:
    session, meas = small_session(frames=40)
    late = meas.utime[-1] + 10_000_000
    extra = dataclasses.replace(
        meas,
        utime=np.append(meas.utime, late),
        pose=np.vstack([meas.pose, meas.pose[-1]]),
        covariance=np.concatenate([meas.covariance, meas.covariance[-1:]]),
    )
    res = replay(session, extra, ReplayConfig(outputs=("tum",)))
    assert res.counts["dropped_outside_odometry"] == 1 and len(res.online) == len(meas)


def test_cli_replay_end_to_end_on_nclt_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session, meas = small_session(frames=60, position_only=True)
    root = tmp_path / "nclt"
    write_session(root, session)
    write_measurements(tmp_path / "meas.csv", meas)
    out = tmp_path / "out"
    rc = main(
        [
            "-q", "replay", str(root), "--measurements", str(tmp_path / "meas.csv"), "--out", str(out),
            "--strategy", "gate", "--prior-offset=1,-1,0", "--set", "backend.lag_frames=20",
            "--outputs", "tum,estimates,metrics,report",
        ]
    )  # fmt: skip
    assert rc == 0
    assert (out / "report.md").is_file() and (out / "metrics.json").is_file()
    text = (out / "config.toml").read_text()
    assert 'strategy = "gate"' in text and "lag_frames = 20" in text and "offset = [1.0, -1.0, 0.0]" in text
    assert "replay written to" in capsys.readouterr().out
    assert main(["-q", "replay", str(root), "--out", str(tmp_path / "x"), "--strategy", "nope"]) == 2


def test_cli_import_predictions(tmp_path: Path) -> None:
    pred = tmp_path / "pred.csv"
    pred.write_text("utime,x,y\n1000,1.5,-2.0\n2000,3.0,4.0\n")
    out = tmp_path / "measurements.csv"
    assert main(["-q", "import-predictions", str(pred), "--position-sigma", "10", "--out", str(out)]) == 0
    m = read_measurements(out).measurements
    assert len(m) == 2 and not m.has_heading.any()
    np.testing.assert_allclose(m.covariance[:, :2, :2], np.broadcast_to(np.eye(2) * 100.0, (2, 2, 2)))


def test_metrics_at_groundtruth_nodes_and_against_evaluation() -> None:
    from relocalize.evaluation import ape

    session, meas = small_session(frames=80, seed=4)
    gt = session.groundtruth
    assert gt is not None
    nodes = gt.utime[::7]
    session = dataclasses.replace(session, groundtruth_node_utimes=nodes)
    res = replay(session, meas, ReplayConfig(outputs=("metrics",)))
    at = res.metrics["at_groundtruth_nodes"]
    assert at is not None and at["n_nodes"] > 0 and at["online"]["n"] > 0
    # The replay's ATE is relocalize.evaluation's APE (evo's definition) of the same series.
    assert res.groundtruth is not None
    ref = ape(res.smoothed, res.groundtruth).statistics.mean
    assert res.metrics["trajectories"]["smoothed"]["ate"]["translation_m"]["mean"] == pytest.approx(ref)


def test_real_indeterminate_system_is_recovered_not_raised(caplog: pytest.LogCaptureFixture) -> None:
    """A very tight odometry next to an uninformative heading (position-only ``--prior first``) makes
    GTSAM's Cholesky declare the system indeterminate at frame 1; the replay re-anchors on QR and goes on."""
    session, meas = small_session(frames=60, seed=0, position_only=True)
    config = resolve(ReplayConfig, overrides=["accumulator.covariance_scale=1e-4", 'outputs=["metrics"]'])
    res = replay(session, meas, config)
    assert res.counts["recoveries"] == 1
    assert any("re-anchoring" in r.getMessage() for r in caplog.records)
    assert np.all(res.online.valid) and len(res.smoothed) == len(meas)
    assert res.metrics["trajectories"]["smoothed"]["ate"]["translation_m"]["mean"] < 2.0
