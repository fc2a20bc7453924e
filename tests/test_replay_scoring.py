"""What the replay scores against ground truth, and the measurement values it refuses instead of
dropping or trusting them without a word: frames in a ground-truth gap, zero covariances, absurd
coordinates."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from relocalize import report
from relocalize.cli import main
from relocalize.errors import ConfigError, DataError, MissingInputError
from relocalize.experiments.scoring import error_metrics, replay_run
from relocalize.experiments.sweep import RunTask
from relocalize.io.csvfiles import write_measurements
from relocalize.io.nclt import read_session, write_session
from relocalize.replay import ReplayConfig, replay, write_outputs
from relocalize.types import Measurements, PoseSeries, Session
from tests.replay_sessions import small_session

FAST_OUTPUTS = ("tum", "estimates", "metrics")
HOLE_S = (20.0, 35.0)  # the ground truth rows in [20 s, 35 s) are missing: a 15.1 s gap


def _with_hole(session: Session, start_s: float, end_s: float) -> Session:
    gt = session.groundtruth
    assert gt is not None
    t = (gt.utime - gt.utime[0]) / 1e6
    keep = (t < start_s) | (t >= end_s)
    return dataclasses.replace(session, groundtruth=PoseSeries(gt.utime[keep], gt.pose[keep], name=gt.name))


def test_frames_in_a_groundtruth_gap_are_not_scored_but_counted(tmp_path: Path) -> None:
    session, meas = small_session(frames=120)
    holed = _with_hole(session, *HOLE_S)
    full = replay(session, meas, ReplayConfig(outputs=FAST_OUTPUTS))
    res = replay(holed, meas, ReplayConfig(outputs=FAST_OUTPUTS))
    # Ground truth never reaches the back end (prior: first measurement): the estimates are the same.
    np.testing.assert_array_equal(res.online.pose, full.online.pose)
    t = (meas.utime - meas.utime[0]) / 1e6
    inside = (t > HOLE_S[0] - 0.1) & (t < HOLE_S[1])  # between the rows at 19.9 s and 35.0 s
    assert inside.sum() == 30
    m = res.metrics
    assert m["groundtruth_coverage"] == {
        "max_gap_s": 1.0,
        "frames_scored": 90,
        "frames_not_scored": {"groundtruth_gap": 30, "outside_groundtruth": 0},
    }
    assert res.groundtruth is not None and not np.isin(res.groundtruth.utime, meas.utime[inside]).any()
    # ATE equals the ATE of the same estimates over the frames outside the hole, from the full truth.
    assert session.groundtruth is not None
    truth = session.groundtruth.pose[np.isin(session.groundtruth.utime, meas.utime)]
    for name, pose in (
        ("online", full.online.pose),
        ("smoothed", full.smoothed.pose),
        ("measurements", meas.pose),
    ):
        err = np.hypot(*(pose[~inside, :2] - truth[~inside, :2]).T)
        block = m["trajectories"][name]
        assert block["n"] == 90, name
        assert block["ate"]["translation_m"]["rmse"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
        assert block["ate"]["translation_m"]["max"] == pytest.approx(err.max(), rel=1e-12)
    assert m["consistency"]["nees"]["n"] == 90
    assert m["trajectories"]["online"]["rpe"]["translation_m"]["n"] == 88  # two runs: 59 + 29 frame pairs
    # ... and the report says so.
    write_outputs(res, tmp_path)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["groundtruth_coverage"]["frames_not_scored"]["groundtruth_gap"] == 30
    text = report.write_report(tmp_path).read_text()
    assert "**30 of 120 frames are not scored** (left out of every error and NEES below): 30 inside " in text
    assert "ground-truth gaps longer than 1 s, 0 outside the ground truth's time span." in text


def test_the_groundtruth_gap_rule_is_configurable_and_checked() -> None:
    session, meas = small_session(frames=120)
    holed = _with_hole(session, *HOLE_S)
    res = replay(holed, meas, ReplayConfig(outputs=("tum",), max_groundtruth_gap_s=16.0))
    assert res.metrics["groundtruth_coverage"]["frames_scored"] == 120
    assert res.metrics["trajectories"]["online"]["n"] == 120
    for bad in (0.0, -1.0, 1e300):
        with pytest.raises(ConfigError, match="max_groundtruth_gap_s must be > 0 and at most 1e\\+09 s"):
            ReplayConfig(max_groundtruth_gap_s=bad).resolved()


def test_prior_truth_refuses_a_first_frame_in_a_groundtruth_gap() -> None:
    session, meas = small_session(frames=40)
    holed = _with_hole(session, 0.05, 5.0)  # the first frame below (0.5 s) lies in a 5 s gap
    cfg = ReplayConfig(prior=dataclasses.replace(ReplayConfig().prior, mode="truth"), outputs=("tum",))
    with pytest.raises(MissingInputError, match=r"--prior truth: no ground truth at the first frame .*gap"):
        replay(holed, meas.slice(slice(1, None)), cfg)
    replay(session, meas.slice(slice(1, None)), cfg)  # with the whole ground truth it starts


def _degenerate(meas: Measurements) -> Measurements:
    cov = meas.covariance.copy()
    cov[10] = 0.0
    cov[20, :2, :2] = np.diag([0.01, 0.01])
    return dataclasses.replace(meas, covariance=cov)


def test_a_zero_measurement_covariance_is_refused_or_floored_and_counted() -> None:
    session, meas = small_session(frames=60)
    bad = _degenerate(meas)
    # Once the back end floored it to σ = 1 µm unannounced and trusted the measurement above all others.
    with pytest.raises(
        DataError,
        match=r"the covariance of the measurement at frame 10 \(utime \d+\) is not positive definite: "
        r"smallest eigenvalue 0 < 1e-12 \(1 frame\(s\) so\).*floor_position_sigma_m",
    ):
        replay(session, bad, ReplayConfig(outputs=("tum",)))
    floors = dataclasses.replace(
        ReplayConfig().measurements, floor_position_sigma_m=0.4, floor_heading_sigma_rad=0.01
    )
    res = replay(session, bad, ReplayConfig(measurements=floors, outputs=("tum",)))
    # Rows 10 and 20 are below 0.4 m (the others' smallest σ is 0.5 m); only row 10's heading below 0.01.
    assert res.metrics["counts"]["floored_position_sigma"] == 2
    assert res.metrics["counts"]["floored_heading_sigma"] == 1
    np.testing.assert_allclose(np.diag(res.measurements.covariance[10]), [0.16, 0.16, 1e-4], rtol=1e-9)
    plain = replay(session, meas, ReplayConfig(outputs=("tum",)))
    assert plain.metrics["counts"]["floored_position_sigma"] == 0


def test_cli_refuses_absurd_measurement_values_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    session, meas = small_session(frames=30)
    root = tmp_path / "nclt"
    write_session(root, session)
    write_measurements(tmp_path / "good.csv", meas)
    lines = (tmp_path / "good.csv").read_text().splitlines()
    # Each once replayed with exit 0: x = 1e300 left its frame out of the measurements' ATE unannounced,
    # a zero covariance was trusted to a micrometre.
    cases = {
        "x": ({1: "1e300"}, "line 6: column x: 1e+300 m is beyond ±1e+08 m"),
        "zero": (
            {4: "0", 5: "0", 7: "0"},
            "line 6: covariance is not positive definite: smallest eigenvalue 0 ",
        ),
        "negzero": ({4: "-0.0", 5: "0", 7: "-0.0"}, "smallest eigenvalue -0 is below 1e-12"),
        "tiny": ({4: "1e-300", 5: "0", 7: "1e-300"}, "smallest eigenvalue 1e-300 is below 1e-12"),
    }
    for name, (fields, message) in cases.items():
        rows = [line.split(",") for line in lines]
        for col, value in fields.items():
            rows[5][col] = value
        (tmp_path / f"{name}.csv").write_text("\n".join(",".join(r) for r in rows) + "\n")
        rc = main(
            [
                "-q",
                "replay",
                str(root),
                "--measurements",
                str(tmp_path / f"{name}.csv"),
                "--out",
                str(tmp_path / name),
            ]
        )
        err = capsys.readouterr().err
        assert rc == 2, name
        assert f"{name}.csv, " in err and message in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1, err


def test_report_errors_follow_the_gap_rule_the_replay_recorded() -> None:
    t = np.concatenate([np.arange(0, 2_000_001, 100_000), np.arange(5_000_000, 6_000_001, 100_000)])
    gt = PoseSeries(t.astype(np.int64), np.column_stack([t / 1e6, np.zeros((t.size, 2))]))
    utime = np.arange(0, 6_000_001, 500_000, dtype=np.int64)
    pose = np.column_stack([utime / 1e6 + 0.1, np.zeros((utime.size, 2))])
    default = report.errors_against(gt, utime, pose)
    assert default.utime.tolist() == [
        0,
        500_000,
        1_000_000,
        1_500_000,
        2_000_000,
        5_000_000,
        5_500_000,
        6_000_000,
    ]
    assert default.in_groundtruth_gap == 5  # 2.5 … 4.5 s: not compared with a line across the hole
    np.testing.assert_allclose(default.position_error, 0.1)
    recorded = {"groundtruth_coverage": {"max_gap_s": 3.5}}
    assert report.groundtruth_max_gap_us(recorded) == 3_500_000
    assert report.groundtruth_max_gap_us({}) == 1_000_000
    wide = report.errors_against(gt, utime, pose, max_gap_us=report.groundtruth_max_gap_us(recorded))
    assert len(wide.utime) == utime.size and wide.in_groundtruth_gap == 0


def test_metrics_report_and_sweep_row_give_the_same_ate_across_a_groundtruth_gap(tmp_path: Path) -> None:
    session, meas = small_session(frames=120)
    root = tmp_path / "nclt"
    write_session(root, _with_hole(session, *HOLE_S))
    write_measurements(tmp_path / "meas.csv", meas)
    # The replay as the CLI runs it (metrics.json, then report.md from the files) ...
    on_disk = read_session(root)
    res = replay(on_disk, meas, ReplayConfig(outputs=FAST_OUTPUTS))
    write_outputs(res, tmp_path / "replay")
    metrics = json.loads((tmp_path / "replay" / "metrics.json").read_text())
    text = report.write_report(tmp_path / "replay").read_text()
    # ... and as a sweep scores it (one result row).
    task = RunTask("r0", 0, str(root), None, str(tmp_path / "meas.csv"), (), {})
    row = replay_run(task)
    folder = report.read_replay_folder(tmp_path / "replay")
    gt, est, smoothed = folder.groundtruth, folder.estimates, folder.smoothed
    assert gt is not None and est is not None and smoothed is not None
    gap_us = report.groundtruth_max_gap_us(folder.metrics)
    drawn = {  # what the report's figures draw, computed from the files
        "online": report.errors_against(gt, est.utime, est.pose, max_gap_us=gap_us),
        "smoothed": report.errors_against(gt, smoothed.utime, smoothed.pose, max_gap_us=gap_us),
    }
    table = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ATE translation ")}
    for k, series in enumerate(("online", "smoothed")):
        ate = metrics["trajectories"][series]["ate"]["translation_m"]
        assert ate["n"] == 90, series  # the 30 frames in the 15 s hole are not scored
        for stat in ("rmse", "mean", "median", "max", "std"):
            assert row[f"{series}_ate_{stat}_m"] == ate[stat], (series, stat)  # the same error, exactly
        for stat, name in (("rmse", "RMSE"), ("mean", "mean"), ("max", "max")):
            cells = [c.strip() for c in table[f"ATE translation {name} [m]"].strip("|").split("|")]
            assert cells[1 + k] == f"{ate[stat]:.3f}", (series, stat)
        e = drawn[series].position_error
        assert e.size == 90 and drawn[series].in_groundtruth_gap == 30
        assert np.sqrt(np.mean(e**2)) == pytest.approx(ate["rmse"], rel=1e-12)
        assert e.max() == pytest.approx(ate["max"], rel=1e-12)
    # Scored across the hole, the sweep's row once differed from metrics.json.
    full = error_metrics(res.online, on_disk.groundtruth, max_gap_us=None)
    assert full["online_ate_rmse_m"] != metrics["trajectories"]["online"]["ate"]["translation_m"]["rmse"]
