"""KITTI pose files: camera axes to the plane and back, round trips, evo reading our files, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import ConfigError, InputFormatError
from relocalize.geometry import wrap_angle
from relocalize.io.kitti import (
    detect_format,
    kitti_from_planar,
    planar_from_kitti,
    read_kitti,
    read_kitti_matrices,
    read_kitti_times,
    read_pose_file,
    write_kitti,
)
from relocalize.io.tum import write_tum
from relocalize.types import PoseSeries

IDENTITY_ROW = "1 0 0 {x} 0 1 0 {y} 0 0 1 {z}"


def _series(n: int = 50, seed: int = 0) -> PoseSeries:
    rng = np.random.default_rng(seed)
    utime = 1_317_000_000_000_000 + np.cumsum(rng.integers(90_000, 110_000, n)).astype(np.int64)
    pose = np.column_stack([rng.normal(0, 50, n), rng.normal(0, 50, n), rng.uniform(-np.pi, np.pi, n)])
    return PoseSeries(utime, pose, name="s")


def test_camera_axes_to_the_plane_by_hand(tmp_path: Path) -> None:
    # Camera 5 m forward (z) and 1 m right (x), turned to face its right (+x): the planar pose is
    # (5, -1) heading -90 degrees (right of forward is -Y in the X-forward, Y-left plane).
    c, s = 0.0, 1.0  # R_y(+90 deg): the camera z axis points along world +x
    line = f"{c} 0 {s} 1.0 0 1 0 0.25 {-s} 0 {c} 5.0"
    (tmp_path / "p.txt").write_text(line + "\n" + IDENTITY_ROW.format(x=0, y=0, z=6) + "\n")
    (tmp_path / "t.txt").write_text("0.000000e+00\n1.036224e-01\n")
    got = read_kitti(tmp_path / "p.txt", times=tmp_path / "t.txt")
    np.testing.assert_allclose(got.pose, [[5.0, -1.0, -np.pi / 2], [6.0, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_array_equal(got.utime, [0, 103_622])


def test_round_trip_is_exact_and_evo_reads_the_file(tmp_path: Path) -> None:
    from evo.tools import file_interface

    s = _series()
    write_kitti(tmp_path / "a.txt", s, times=tmp_path / "a_times.txt")
    back = read_kitti(tmp_path / "a.txt", times=tmp_path / "a_times.txt")
    np.testing.assert_array_equal(back.utime, s.utime)
    np.testing.assert_allclose(back.pose[:, :2], s.pose[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(back.pose[:, 2] - s.pose[:, 2]), 0.0, atol=1e-12)
    # evo reads the 12 numbers as the matrices written: camera at height 0, level, t = (-Y, 0, X).
    evo = file_interface.read_kitti_poses_file(str(tmp_path / "a.txt"))
    mats = np.stack(evo.poses_se3)[:, :3, :]
    np.testing.assert_array_equal(mats, kitti_from_planar(s.pose))
    np.testing.assert_allclose(evo.positions_xyz[:, [2, 0]] * [1, -1], s.pose[:, :2], atol=1e-12)


def test_planar_projection_of_a_tilted_camera_keeps_the_forward_heading() -> None:
    rng = np.random.default_rng(1)
    planar = np.column_stack([rng.normal(size=20), rng.normal(size=20), rng.uniform(-np.pi, np.pi, 20)])
    m = kitti_from_planar(planar)
    pitch = np.radians(10.0)  # about the camera x axis: the forward axis tilts, its azimuth does not change
    rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    m[:, :, :3] = m[:, :, :3] @ rx
    m[:, 1, 3] = 1.5  # height is dropped
    np.testing.assert_allclose(planar_from_kitti(m), planar, atol=1e-12)


def test_fixture_reads_with_its_times(shared_fixtures: Path) -> None:
    from evo.tools import file_interface

    gt = read_kitti(shared_fixtures / "KITTI_00_gt.txt", times=shared_fixtures / "KITTI_00_gt_times.txt")
    assert len(gt) == 4541 and gt.utime[0] == 0 and gt.utime[1] == 103_736
    assert gt.utime[-1] == 470_581_600
    np.testing.assert_allclose(gt.pose[0], 0.0, atol=1e-9)
    evo = file_interface.read_kitti_poses_file(str(shared_fixtures / "KITTI_00_gt.txt"))
    np.testing.assert_allclose(gt.pose[:, 0], evo.positions_xyz[:, 2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(gt.pose[:, 1], -evo.positions_xyz[:, 0], rtol=0, atol=1e-12)
    # A 3.7 km drive: the planar path length is that of evo's x-z path.
    planar_m = float(np.sum(np.linalg.norm(np.diff(gt.pose[:, :2], axis=0), axis=1)))
    xz = evo.positions_xyz[:, [0, 2]]
    assert planar_m == pytest.approx(float(np.sum(np.linalg.norm(np.diff(xz, axis=0), axis=1))), abs=1e-6)
    assert 3700 < planar_m < 3750
    assert detect_format(shared_fixtures / "KITTI_00_gt.txt") == "kitti"


def test_period_instead_of_a_times_file(tmp_path: Path) -> None:
    write_kitti(tmp_path / "a.txt", _series(5))
    got = read_kitti(tmp_path / "a.txt", period_s=0.1)
    np.testing.assert_array_equal(got.utime, [0, 100_000, 200_000, 300_000, 400_000])
    with pytest.raises(ConfigError, match=r"no times; give its times file \(--times FILE"):
        read_kitti(tmp_path / "a.txt")
    with pytest.raises(ConfigError, match="not both"):
        read_kitti(tmp_path / "a.txt", times=tmp_path / "t.txt", period_s=0.1)
    with pytest.raises(ConfigError, match="positive number of seconds"):
        read_kitti(tmp_path / "a.txt", period_s=0.0)


def test_format_detected_by_shape(tmp_path: Path) -> None:
    s = _series(4)
    write_tum(tmp_path / "a.tum", s)
    write_kitti(tmp_path / "a.txt", s, times=tmp_path / "t.txt")
    assert detect_format(tmp_path / "a.tum") == "tum" and detect_format(tmp_path / "a.txt") == "kitti"
    tum = read_pose_file(tmp_path / "a.tum")
    kitti = read_pose_file(tmp_path / "a.txt", times=tmp_path / "t.txt")
    np.testing.assert_array_equal(tum.utime, kitti.utime)
    np.testing.assert_allclose(tum.pose, kitti.pose, atol=1e-9)
    (tmp_path / "b.txt").write_text("# comment\n\n1 2 3 4 5 6 7\n")
    with pytest.raises(InputFormatError, match=r"b\.txt, line 3: expected a TUM line .* found 7 fields"):
        detect_format(tmp_path / "b.txt")
    with pytest.raises(InputFormatError, match=r"expected 8 fields"):
        read_pose_file(tmp_path / "a.txt", "tum")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1 0 0 0 0 1 0 0 0 0 1\n", r"line 1: expected 12 numbers .* found 11"),
        ("1 0 0 0  0 1 0 0 0 0 1 0\n", r"line 1: a double space"),
        ("1 0 0 0 0 1 0 0 0 0 1 x\n", r"line 1: column tz: expected a number, found 'x'"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", r"line 1: expected finite numbers"),
        ("# c\n2 0 0 0 0 1 0 0 0 0 1 0\n", r"line 2: the 3x3 block is not a rotation"),
        ("1 0 0 0 0 1 0 0 0 0 -1 0\n", r"line 1: the 3x3 block is not a rotation"),
        ("1 0 0 0 0 0 -1 0 0 1 0 0\n", r"line 1: the camera's forward axis is 90.0 degrees out of"),
        ("# only a comment\n", r"no poses"),
    ],
)
def test_bad_pose_files_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "bad.txt").write_text(text)
    with pytest.raises(InputFormatError, match=message):
        read_kitti_matrices(tmp_path / "bad.txt")


def test_bad_times_files(tmp_path: Path) -> None:
    write_kitti(tmp_path / "a.txt", _series(3))
    (tmp_path / "t.txt").write_text("0.0\n0.1\n0.1\n")
    with pytest.raises(InputFormatError, match=r"t\.txt, line 3: duplicate utime"):
        read_kitti_times(tmp_path / "t.txt")
    (tmp_path / "t.txt").write_text("0.0\n0.1 0.2\n")
    with pytest.raises(InputFormatError, match=r"line 2: expected one time in seconds per line"):
        read_kitti_times(tmp_path / "t.txt")
    (tmp_path / "t.txt").write_text("0.0\n0.1\n")
    with pytest.raises(InputFormatError, match=r"t\.txt: 2 times for the 3 poses of a\.txt"):
        read_kitti(tmp_path / "a.txt", times=tmp_path / "t.txt")
