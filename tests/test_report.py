"""The replay report, from a folder written here in the documented formats (docs/architecture.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from relocalize import report
from relocalize.errors import InputFormatError, MissingInputError
from relocalize.types import PoseSeries

N = 300
UTIME0 = 1_326_000_000_000_000


def _truth(n: int = N) -> tuple[np.ndarray, np.ndarray]:
    utime = UTIME0 + np.arange(n, dtype=np.int64) * 200_000
    a = np.linspace(0.0, 2.0 * np.pi, n)
    pose = np.column_stack([30.0 * np.cos(a), 15.0 * np.sin(2 * a), np.arctan2(np.cos(2 * a), -np.sin(a))])
    return utime, pose


def _tum(path: Path, utime: np.ndarray, pose: np.ndarray) -> None:
    lines = [
        f"{u / 1e6:.6f} {p[0]:.6f} {p[1]:.6f} 0 0 0 {np.sin(p[2] / 2):.9f} {np.cos(p[2] / 2):.9f}"
        for u, p in zip(utime, pose, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _pose_cov_rows(utime: np.ndarray, pose: np.ndarray, cov: np.ndarray) -> list[str]:
    rows = []
    for u, p, c in zip(utime, pose, cov, strict=True):
        vals = [p[0], p[1], p[2], c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2]]
        rows.append(",".join([str(int(u)), *("" if not np.isfinite(v) else repr(float(v)) for v in vals)]))
    return rows


def _write_folder(root: Path, *, groundtruth: bool = True, events: bool = False) -> dict[str, float]:
    """A replay output folder with consistent covariances: online errors drawn from their covariance."""
    rng = np.random.default_rng(7)
    root.mkdir(parents=True, exist_ok=True)
    utime, truth = _truth()
    cov = np.zeros((N, 3, 3))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2] = 0.8, 0.3, 0.002
    cov[:, 0, 1] = cov[:, 1, 0] = 0.2
    online = truth + np.array([rng.multivariate_normal(np.zeros(3), c) for c in cov])
    online[:3] = np.nan  # no estimate yet for the first frames
    cov_est = cov.copy()
    cov_est[:3] = np.nan
    status = ["used"] * N
    status[:3] = ["missing"] * 3
    status[100:110] = ["rejected"] * 10
    status[150:155] = ["down-weighted"] * 5
    if events:
        online[200:230, :2] += 30.0  # a teleport the filter needs 30 frames to recover from
        status[205] = "kidnap"
    header = "utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt"
    rows = _pose_cov_rows(utime, online, cov_est)
    (root / "estimates.csv").write_text(
        "\n".join([header + ",status"] + [r + "," + s for r, s in zip(rows, status, strict=True)]) + "\n",
        encoding="utf-8",
    )
    meas_cov = np.tile(np.diag([16.0, 16.0, 0.05]), (N, 1, 1))
    meas = truth + rng.normal(size=(N, 3)) * np.sqrt([16.0, 16.0, 0.05])
    (root / "measurements.csv").write_text(
        "\n".join([header, *_pose_cov_rows(utime, meas, meas_cov)]) + "\n", encoding="utf-8"
    )
    valid = np.all(np.isfinite(online), axis=1)
    _tum(root / "trajectory_online.tum", utime[valid], online[valid])
    _tum(root / "trajectory_smoothed.tum", utime, truth + 0.1)
    if groundtruth:
        _tum(root / "groundtruth.tum", utime, truth)
    if events:
        (root / "events.csv").write_text(
            "utime,kind,x_from,y_from,theta_from,x_to,y_to,theta_to\n"
            f"{int(utime[200])},teleport,1,2,0.1,31,32,0.2\n"
            f"{int(utime[205])},kidnap-declared,31,32,0.2,1,2,0.1\n",
            encoding="utf-8",
        )
    values = {"online": 0.973, "smoothed": 0.512, "measurements": 5.61, "odometry": 42.0}
    metrics = {
        "world_frame": "NED",
        "ate": {k: {"rmse_m": v, "mean_m": v * 0.9} for k, v in values.items()},
        "rpe": {"online": {"trans_rmse_m": 0.25}, "smoothed": {"trans_rmse_m": 0.125}},
        "frames": N,
        "measurement_noise_model": "predicted per-image covariance (world axes)",
        "odometry": {"covariance_source": "per-step"},
    }
    (root / "metrics.json").write_text(json.dumps(metrics), encoding="utf-8")
    (root / "config.toml").write_text('seed = 3\n\n[backend]\nkernel = "huber"\n', encoding="utf-8")
    return values


def _table_row(text: str, first_cell: str) -> list[str]:
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == first_cell:
            return cells
    raise AssertionError(f"no table row starting with {first_cell!r}")


@pytest.fixture(scope="module")
def written_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, float], str]:
    """A folder with every file (generic metrics.json), and the report written from it once."""
    run = tmp_path_factory.mktemp("written") / "run"
    values = _write_folder(run)
    path = report.write_report(run, title="Test run", dpi=40)
    assert path == run / "report.md"
    return run, values, path.read_text(encoding="utf-8")


def test_report_tabulates_metrics_json_and_draws_every_figure(
    written_run: tuple[Path, dict[str, float], str],
) -> None:
    run, values, text = written_run
    assert text.startswith("# Test run\n")
    header = _table_row(text, "metric")
    assert header[1:] == ["online", "smoothed", "measurements", "odometry"]
    row = _table_row(text, "ate.rmse_m")
    assert [float(c) for c in row[1:]] == pytest.approx([values[k] for k in header[1:]], abs=5e-4)
    rpe = _table_row(text, "rpe.trans_rmse_m")
    assert rpe[1:] == ["0.250", "0.125", "–", "–"]
    # Status counts from estimates.csv.
    assert _table_row(text, "rejected")[1] == "10"
    assert _table_row(text, "down-weighted")[1] == "5"
    assert _table_row(text, "missing")[1] == "3"
    assert _table_row(text, "used")[1] == str(N - 18)
    # The noise model the run announced, and the config verbatim.
    assert "measurement_noise_model: predicted per-image covariance (world axes)" in text
    assert "odometry.covariance_source: per-step" in text
    assert '[backend]\nkernel = "huber"' in text
    for name in ("trajectory", "measurements", "error_over_time", "error_cdf", "consistency"):
        png = run / f"{name}.png"
        assert png.read_bytes()[:4] == b"\x89PNG", name
        assert f"]({name}.png)" in text
    assert not (run / "kidnap.png").exists()


def test_errors_computed_from_the_files_are_right(written_run: tuple[Path, dict[str, float], str]) -> None:
    run, _, text = written_run
    folder = report.read_replay_folder(run)
    assert folder.world_frame == "NED"
    errors = report.errors_by_series(folder)
    # The smoothed trajectory is truth + 0.1 on every axis: its position error is 0.1·√2 everywhere.
    assert np.allclose(errors["smoothed"].position_error, 0.1 * np.sqrt(2), atol=1e-5)
    # Online errors were drawn from the claimed covariance: mean NEES ≈ 3.
    nees = errors["online"].nees()
    assert nees is not None and nees[1] == 3
    assert errors["online"].utime.size == N - 3
    assert 2.5 < float(np.nanmean(nees[0])) < 3.5
    row = _table_row(text, "fused, smoothed")
    assert float(row[2]) == pytest.approx(0.1 * np.sqrt(2), abs=1e-3)  # RMSE column
    assert float(_table_row(text, "measurements only")[2]) > 3 * float(_table_row(text, "fused, online")[2])


def test_sigma_along_the_error_direction() -> None:
    cov = np.array([[[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]] * 3)
    err = np.array([[3.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 0.0]])
    e = report.ErrorSeries(np.arange(3, dtype=np.int64), err, cov)
    sigma = e.position_sigma_along_error()
    assert sigma is not None
    assert np.allclose(sigma, [2.0, 1.0, np.sqrt(2.5)])


def test_absent_ground_truth_is_said_and_no_error_figure_is_drawn(tmp_path: Path) -> None:
    _write_folder(tmp_path / "run", groundtruth=False)
    text = report.write_report(tmp_path / "run", dpi=40).read_text(encoding="utf-8")
    assert "ground truth: **absent**" in text
    assert "Not available: this folder has no ground truth" in text
    assert (tmp_path / "run" / "trajectory.png").is_file()
    for name in ("error_over_time", "error_cdf", "consistency"):
        assert not (tmp_path / "run" / f"{name}.png").exists()
    # metrics.json is still tabulated.
    assert _table_row(text, "ate.rmse_m")[1] == "0.973"


def test_kidnap_figure_when_events_are_present(tmp_path: Path) -> None:
    _write_folder(tmp_path / "run", events=True)
    text = report.write_report(tmp_path / "run", dpi=40).read_text(encoding="utf-8")
    assert (tmp_path / "run" / "kidnap.png").is_file()
    assert "events: 1 (teleport)" in text  # the declared kidnap is the back end's, not a teleport
    # The online error is 30·√2 m from frame 200 (40 s) to frame 229; frame 230 (46 s) is back.
    assert _table_row(text, "40.0") == ["40.0", "teleport", "42.4", "6.0"]
    assert "The back end declared 1 kidnap(s)" in text


def test_a_minimal_folder_and_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(MissingInputError, match="no such folder"):
        report.write_report(tmp_path / "nowhere", dpi=40)
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingInputError, match=r"estimates\.csv"):
        report.write_report(tmp_path / "empty", dpi=40)
    only = tmp_path / "only"
    only.mkdir()
    utime, truth = _truth(50)
    _tum(only / "trajectory_smoothed.tum", utime, truth)
    text = report.write_report(only, dpi=40).read_text(encoding="utf-8")
    assert "metrics.json is absent" in text and "config.toml is absent" in text
    assert "NED assumed" in text
    (only / "trajectory_online.tum").write_text("1.0 2.0 3.0\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match=r"trajectory_online\.tum, line 1: expected 8 fields"):
        report.write_report(only, dpi=40)


def test_metrics_by_series_splits_known_series_and_keeps_the_rest() -> None:
    table, rest = report.metrics_by_series(
        {"online": {"ate_rmse_m": 1.0}, "ate": {"smoothed": 0.5}, "speed": {"fps": 900}, "name": "x"}
    )
    assert table == {"ate_rmse_m": {"online": 1.0}, "ate": {"smoothed": 0.5}}
    assert rest == {"speed.fps": 900, "name": "x"}


def test_cli_subcommand_writes_the_report_and_prints_its_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import argparse

    from relocalize.cli import report as cli_report

    _write_folder(tmp_path / "run", groundtruth=False)
    parser = argparse.ArgumentParser()
    cli_report.register(parser.add_subparsers())
    args = parser.parse_args(["report", str(tmp_path / "run"), "--title", "From the CLI"])
    assert args.func(args) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "run" / "report.md")
    assert (tmp_path / "run" / "report.md").read_text(encoding="utf-8").startswith("# From the CLI\n")


def _stats(rmse: float) -> dict[str, float | int]:
    return {
        "rmse": rmse,
        "mean": rmse * 0.8,
        "median": rmse * 0.7,
        "std": 0.1,
        "min": 0.0,
        "max": rmse * 3,
        "sse": 1.0,
        "n": 297,
    }


def test_replay_metrics_schema_gives_the_error_table_consistency_and_noise(tmp_path: Path) -> None:
    run = tmp_path / "run"
    _write_folder(run)
    errors = {"online": 1.25, "smoothed": 0.5, "measurements": 6.0, "odometry": 20.0}
    metrics = {
        "schema": "relocalize.replay.metrics/1",
        "session": "2012-01-08",
        "world_frame": "ENU",
        "frames": N,
        "counts": {"used": 282, "rejected": 10, "dropped_outside_odometry": 0},
        "odometry_noise": {"source": "per-step", "detail": "odometry covariance from the log (per-step)"},
        "groundtruth": True,
        "trajectories": {
            k: {
                "n": 297,
                "ate": {"translation_m": _stats(v), "heading_rad": _stats(0.01)},
                "rpe": {"delta_frames": 1, "translation_m": _stats(v / 10), "heading_rad": _stats(0.001)},
            }
            for k, v in errors.items()
        },
        "at_groundtruth_nodes": {"n_nodes": 12, "online": {"n": 12, "ate": {"translation_m": _stats(1.5)}}},
        "consistency": {
            "nees": {
                "dof": 3,
                "n": 297,
                "mean": 41.5,
                "mean_bounds_95": [2.7, 3.3],
                "fraction_inside_95": 0.25,
                "fraction_above_95": 0.75,
            },
            "nis": {
                "full_pose": {
                    "dof": 3,
                    "n": 300,
                    "mean": 3.1,
                    "mean_bounds_95": [2.7, 3.3],
                    "fraction_inside_95": 0.95,
                    "fraction_above_95": 0.03,
                }
            },
        },
        "timing_s": {"online": 1.0},
    }
    (run / "metrics.json").write_text(json.dumps(metrics), encoding="utf-8")
    (run / "config.toml").write_text(
        'strategy = "robust"\n\n[backend]\nkernel = "cauchy"\ngate = true\n\n'
        "[measurements]\ncovariance_scale = 2.0\nfloor_position_sigma_m = 0.5\n"
        "floor_heading_sigma_rad = 0.0\n",
        encoding="utf-8",
    )
    text = report.write_report(run, dpi=40).read_text(encoding="utf-8")
    assert "- world frame: ENU" in text
    header = _table_row(text, "metric")
    assert header[1:] == ["fused, online", "fused, smoothed", "measurements only", "odometry only"]
    ate = _table_row(text, "ATE translation RMSE [m]")
    assert [float(c) for c in ate[1:]] == pytest.approx([1.25, 0.5, 6.0, 20.0])
    assert float(_table_row(text, "ATE heading RMSE [deg]")[1]) == pytest.approx(np.degrees(0.01), abs=1e-3)
    assert _table_row(text, "frames evaluated")[1:] == ["297"] * 4
    assert "At the 12 ground-truth graph nodes" in text
    assert "**Position RMSE: online 1.25 m**; fused, smoothed 0.5 m; measurements only 6 m" in text
    assert "online estimate 41.5 (expected 3): the online covariance is over-confident" in text
    nees = _table_row(text, "NEES, online estimate")
    assert nees[3] == "41.500" and nees[5] == "25.0 %"
    assert _table_row(text, "NIS, full pose measurements")[5] == "95.0 %"
    assert _table_row(text, "dropped_outside_odometry")[1] == "0"
    assert "- odometry covariance: odometry covariance from the log (per-step)" in text
    assert "- measurement covariance: each measurement's own (world axes), × 2, floors σ ≥ 0.5 m" in text
    assert "- back end kernel: cauchy" in text and "- strategy: robust" in text
    assert "Position error computed from the files" not in text
    assert '"schema": "relocalize.replay.metrics/1"' in text  # the whole file, folded


def test_measurements_come_from_replay_mcap_when_no_csv_lies_beside_it(tmp_path: Path) -> None:
    from relocalize.io.csvfiles import read_measurements
    from relocalize.io.mcap_write import write_mcap
    from relocalize.types import Events, Odometry, Session

    run = tmp_path / "run"
    _write_folder(run)
    measurements = read_measurements(run / "measurements.csv").measurements
    (run / "measurements.csv").unlink()
    utime, truth = _truth()
    odometry = Odometry(utime, truth, "absolute")
    events = Events(
        utime[[100, 150]], ("teleport-featureless", "kidnap-declared"), truth[[99, 149]], truth[[100, 150]]
    )
    session = Session(
        "2012-01-08", "NED", {"odometry_100hz": odometry}, measurements=measurements, events=events
    )
    write_mcap(run / "replay.mcap", session, include_images=False)
    folder = report.read_replay_folder(run)
    assert folder.measurements is not None
    assert np.allclose(folder.measurements.pose, measurements.pose)
    assert any("Measurements read from replay.mcap" in n for n in folder.notes)
    assert folder.events is not None and folder.events.kind == ("teleport-featureless",)


def test_position_only_measurements_have_a_two_dimensional_nees() -> None:
    utime, truth = _truth(50)
    gt = PoseSeries(utime, truth)
    pose = truth + np.array([1.0, -2.0, 0.0])
    pose[:, 2] = np.nan
    cov = np.full((50, 3, 3), np.nan)
    cov[:, :2, :2] = np.diag([1.0, 4.0])
    e = report.errors_against(gt, utime, pose, cov)
    nees = e.nees()
    assert nees is not None and nees[1] == 2
    assert np.allclose(nees[0], 1.0 + 1.0)  # (1/1)² + (−2/2)²
    assert np.allclose(e.position_error, np.sqrt(5.0))
