"""``relocalize train / predict / evaluate-regressor`` on a tiny NCLT-layout root written by io.nclt."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from relocalize.cli import main
from relocalize.io.csvfiles import read_measurements
from relocalize.io.nclt import write_session
from relocalize.types import ImageStream, Odometry, PoseSeries, Session

from .conftest import HEIGHT, WIDTH, make_set

TINY = [
    "input.per_image_normalisation=false",
    f"input.resize_short={HEIGHT}",
    f"input.crop_height={HEIGHT}",
    f"input.crop_width={WIDTH}",
    "model.width=8",
    "model.feature_dim=32",
    "train.epochs=2",
    "train.batch_size=32",
]


def _write_root(root: Path, date: str, seed: int, n: int = 64) -> None:
    data = make_set(n, seed)
    utime = np.arange(n, dtype=np.int64) * 200_000 + 1_000_000
    gt_t = np.arange(0, n * 2 + 4, dtype=np.int64) * 100_000 + 900_000
    # Ground truth at 10 Hz whose value at the frame times is the frame's pose (held constant between).
    idx = np.clip((gt_t - 1_000_000) // 200_000, 0, n - 1)
    gt = PoseSeries(gt_t, data.pose[idx])
    images = ImageStream(utime, 5, data.loader)
    odo = Odometry(gt_t, np.zeros((gt_t.size, 3)), "absolute")
    write_session(root, Session(date, "NED", {"odometry_100hz": odo}, groundtruth=gt, images={5: images}))


def test_train_predict_evaluate(tmp_path: Path) -> None:
    root = tmp_path / "root"
    _write_root(root, "2012-01-08", seed=1)
    _write_root(root, "2012-01-15", seed=2)
    ckpt = tmp_path / "model.pt"
    sets = [a for kv in TINY for a in ("--set", kv)]
    rc = main(
        [
            "-q",
            "train",
            "--data",
            str(root),
            "--sessions",
            "2012-01-08",
            "--val-sessions",
            "2012-01-15",
            "--head",
            "heteroscedastic",
            "--device",
            "cpu",
            "--out",
            str(ckpt),
            "--no-progress",
            *sets,
        ]
    )
    assert rc == 0 and ckpt.is_file() and ckpt.with_suffix(".config.toml").is_file()
    out = tmp_path / "measurements.csv"
    assert (
        main(
            [
                "-q",
                "predict",
                str(root),
                "--session",
                "2012-01-15",
                "--model",
                str(ckpt),
                "--out",
                str(out),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    meas = read_measurements(out).measurements
    assert len(meas) == 64 and np.all(np.isfinite(meas.covariance))
    report_path = tmp_path / "report.json"
    assert (
        main(
            [
                "-q",
                "evaluate-regressor",
                "--data",
                str(root),
                "--session",
                "2012-01-15",
                "--model",
                str(ckpt),
                "--json",
                str(report_path),
            ]
        )
        == 0
    )
    report = json.loads(report_path.read_text())
    assert report["frames"] == 64 and report["head"] == "heteroscedastic"
    # a second seed, the two as one ensemble, and the ensemble predicting like any model
    ckpt2 = tmp_path / "model-seed1.pt"
    train_args = ["-q", "train", "--data", str(root), "--sessions", "2012-01-08", "--val-sessions",
                  "2012-01-15", "--head", "heteroscedastic", "--device", "cpu", "--no-progress",
                  *sets]  # fmt: skip
    assert main([*train_args, "--out", str(ckpt2), "--set", "train.seed=1"]) == 0
    ens = tmp_path / "ensemble.pt"
    assert main(["-q", "ensemble", "--data", str(root), "--val-sessions", "2012-01-15", "--model", str(ckpt),
                 "--model", str(ckpt2), "--device", "cpu", "--out", str(ens)]) == 0  # fmt: skip
    out_ens = tmp_path / "measurements-ensemble.csv"
    assert main(["-q", "predict", str(root), "--session", "2012-01-15", "--model", str(ens), "--out",
                 str(out_ens), "--device", "cpu"]) == 0  # fmt: skip
    ens_meas = read_measurements(out_ens).measurements
    assert len(ens_meas) == 64 and not np.allclose(ens_meas.pose, meas.pose)
    # without --val-sessions there is nothing to calibrate on
    assert main(["ensemble", "--data", str(root), "--model", str(ckpt), "--out", str(ens)]) == 2
    # calibrated anew with another statistic: same weights, same means, other covariances
    recal = tmp_path / "model-winsorized.pt"
    assert main(["-q", "calibrate", "--data", str(root), "--val-sessions", "2012-01-15", "--model", str(ckpt),
                 "--calibration", "winsorized", "--device", "cpu", "--out", str(recal)]) == 0  # fmt: skip
    out_recal = tmp_path / "measurements-winsorized.csv"
    assert main(["-q", "predict", str(root), "--session", "2012-01-15", "--model", str(recal), "--out",
                 str(out_recal), "--device", "cpu"]) == 0  # fmt: skip
    recal_meas = read_measurements(out_recal).measurements
    np.testing.assert_allclose(recal_meas.pose, meas.pose, atol=1e-6)
    assert not np.allclose(recal_meas.covariance, meas.covariance)
    # a heteroscedastic model has no temperatures to fit
    assert main(["calibrate", "--data", str(root), "--val-sessions", "2012-01-15", "--model", str(ckpt),
                 "--calibration", "likelihood", "--device", "cpu", "--out", str(recal)]) == 2  # fmt: skip


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        ["predict", str(tmp_path), "--model", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "m.csv")]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checkpoint not found" in err[0]
    rc = main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt"), "--set", "train.nope=1"])
    assert rc == 2 and "unknown configuration key train.nope" in capsys.readouterr().err
