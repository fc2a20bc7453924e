"""`relocalize info` and `relocalize convert` (the CLI turns errors into one line and exit code 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from relocalize import geometry as g
from relocalize.cli import main
from relocalize.io.nclt import write_session
from relocalize.types import Events, ImageStream, Measurements, Odometry, PoseSeries, Session

DATE = "2012-01-08"
T0 = 1_326_030_975_726_043


def _session() -> Session:
    n = 201
    utime = T0 + np.arange(n, dtype=np.int64) * 10_000
    pose = np.zeros((n, 3))
    for k in range(1, n):
        pose[k] = g.compose(pose[k - 1], (0.01, 0.0, 0.005))
    step = np.broadcast_to(np.diag([1e-6, 1e-6, 1e-8]), (n, 3, 3)).copy()
    step[0] = 0.0
    odo = Odometry(utime, pose, "absolute", step, "per-step")
    gt_keep = np.r_[0:60, 180:n]  # a 1.21 s hole in the ground truth
    gt = PoseSeries(utime[gt_keep], pose[gt_keep])
    m_u = utime[10::40]
    m_pose = pose[10::40].copy()
    m_cov = np.broadcast_to(np.eye(3), (m_u.size, 3, 3)).copy()
    m_pose[0, 2] = np.nan
    m_cov[0, 2, :] = m_cov[0, :, 2] = np.nan
    frames = [np.full((4, 6, 3), i, np.uint8) for i in range(3)]
    images = {5: ImageStream(utime[[0, 100, 200]], 5, lambda i: frames[i])}
    events = Events(utime[[50]], ("teleport",), pose[[49]], pose[[0]])
    return Session(
        DATE,
        "NED",
        {"odometry_100hz": odo},
        gt,
        measurements=Measurements(m_u, m_pose, m_cov),
        events=events,
        images=images,
    )


def test_info_prints_what_the_log_holds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_session(tmp_path, _session())
    assert main(["info", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "session 2012-01-08" in out and "world frame: NED" in out
    assert "odometry_100hz (absolute): 201 rows, 100 Hz" in out
    assert "covariance: per-step" in out
    assert "ground truth: 81 rows" in out and "largest gaps 1.210" in out
    assert "coverage of odometry_100hz's span: 39.5%" in out
    assert "camera 5: 3 frames" in out
    assert "1 position-only, 4 full pose" in out
    assert "events: 1 (teleport 1)" in out
    assert "notes:" in out and "groundtruth: 81 rows, 0 NaN rows dropped" in out


def test_errors_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("relocalize info: error: ") and "no such file" in err[0]
    bad = tmp_path / "bad" / "sensor_data" / DATE / "odometry_mu.csv"
    bad.parent.mkdir(parents=True)
    bad.write_text("1,2,3\n")
    assert main(["info", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "odometry_mu.csv, line 1: expected 7 comma-separated fields" in err[0]
    assert main(["convert", str(tmp_path / "bad"), str(tmp_path / "out.txt")]) == 2
    assert "must be a .mcap file" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["info", "convert"])
def test_every_subcommand_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    assert "SOURCE" in capsys.readouterr().out


def test_convert_writes_an_mcap_that_reads_back(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mcap_read = pytest.importorskip("relocalize.io.mcap_read")
    s = _session()
    write_session(tmp_path / "log", s)
    out = tmp_path / "log.mcap"
    assert main(["convert", str(tmp_path / "log"), str(out), "--image-format", "png"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    r = mcap_read.read_mcap(out)
    assert r.name == DATE and r.world_frame == "NED"
    odo = r.primary_odometry()
    np.testing.assert_array_equal(odo.utime, s.odometry["odometry_100hz"].utime)
    np.testing.assert_array_equal(odo.pose, s.odometry["odometry_100hz"].pose)
    assert r.groundtruth is not None and len(r.groundtruth) == 81
    assert main(["info", str(out)]) == 0
    assert "world frame: NED" in capsys.readouterr().out
    assert main(["convert", str(tmp_path / "log"), str(tmp_path / "n.mcap"), "--no-images"]) == 0
    assert not mcap_read.read_mcap(tmp_path / "n.mcap").images
