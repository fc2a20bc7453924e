"""TUM files in evo's exact format (spec/formats.md §3.1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import DataError, InputFormatError, MissingInputError
from relocalize.geometry import wrap_angle
from relocalize.io.tum import read_tum, write_tum
from relocalize.types import PoseSeries


def _series(n: int = 50, seed: int = 0) -> PoseSeries:
    rng = np.random.default_rng(seed)
    utime = 1_326_031_107_675_146 + np.cumsum(rng.integers(1, 400_000, n)).astype(np.int64)
    pose = np.column_stack([rng.normal(0, 300, n), rng.normal(0, 300, n), rng.uniform(-np.pi, np.pi, n)])
    pose[0, 2] = np.pi  # the end of the range
    return PoseSeries(utime, pose)


def test_round_trip_exact_to_the_microsecond(tmp_path: Path) -> None:
    """§3.1: seconds as float; our writer's <s>.<6 digits> makes times exact to the µs."""
    s = _series()
    write_tum(tmp_path / "a.tum", s)
    r = read_tum(tmp_path / "a.tum")
    np.testing.assert_array_equal(r.utime, s.utime)
    np.testing.assert_array_equal(r.pose[:, :2], s.pose[:, :2])
    np.testing.assert_allclose(wrap_angle(r.pose[:, 2] - s.pose[:, 2]), 0.0, atol=1e-15)


def test_format_is_8_single_spaced_fields_with_z_zero(tmp_path: Path) -> None:
    """§3.1: `t tx ty tz qx qy qz qw`, single spaces; planar: z = 0, rotation by θ about z."""
    s = PoseSeries(
        np.array([1_000_000, 2_500_001], np.int64), np.array([[1.0, 2.0, 0.0], [3.0, -4.0, np.pi / 2]])
    )
    write_tum(tmp_path / "a.tum", s)
    lines = (tmp_path / "a.tum").read_text().splitlines()
    assert lines[0] == "1.000000 1.0 2.0 0.0 0.0 0.0 0.0 1.0"
    f = lines[1].split(" ")
    assert f[:6] == ["2.500001", "3.0", "-4.0", "0.0", "0.0", "0.0"]
    assert float(f[6]) == pytest.approx(np.sqrt(0.5)) and float(f[7]) == pytest.approx(np.sqrt(0.5))


def test_evo_reads_what_we_write(tmp_path: Path) -> None:
    """§3.1: evo's own reader (1.38) accepts the file and sees the same poses and times."""
    file_interface = pytest.importorskip("evo.tools.file_interface")
    s = _series()
    write_tum(tmp_path / "a.tum", s)
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "a.tum"))
    np.testing.assert_allclose(traj.timestamps, s.utime / 1e6, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(traj.positions_xyz[:, :2], s.pose[:, :2])
    np.testing.assert_array_equal(traj.positions_xyz[:, 2], 0.0)
    q = traj.orientations_quat_wxyz
    yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    np.testing.assert_allclose(wrap_angle(yaw - s.pose[:, 2]), 0.0, atol=1e-12)


def test_we_read_what_evo_writes(tmp_path: Path) -> None:
    """§3.1: evo writes %.18e; times round to the nearest µs."""
    file_interface = pytest.importorskip("evo.tools.file_interface")
    trajectory = pytest.importorskip("evo.core.trajectory")
    s = _series(10)
    q = np.column_stack([np.cos(s.pose[:, 2] / 2), np.zeros(10), np.zeros(10), np.sin(s.pose[:, 2] / 2)])
    xyz = np.column_stack([s.pose[:, :2], np.zeros(10)])
    traj = trajectory.PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=q, timestamps=s.utime / 1e6)
    file_interface.write_tum_trajectory_file(str(tmp_path / "evo.tum"), traj)
    r = read_tum(tmp_path / "evo.tum")
    np.testing.assert_array_equal(r.utime, s.utime)
    np.testing.assert_allclose(r.pose[:, :2], s.pose[:, :2], rtol=1e-15)
    np.testing.assert_allclose(wrap_angle(r.pose[:, 2] - s.pose[:, 2]), 0.0, atol=1e-12)


def test_comments_and_bom_are_skipped(tmp_path: Path) -> None:
    (tmp_path / "a.tum").write_bytes(b"\xef\xbb\xbf# t tx ty tz qx qy qz qw\n1.5 1 2 0 0 0 0 1\n# end\n")
    r = read_tum(tmp_path / "a.tum")
    assert r.utime.tolist() == [1_500_000]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("1.0 1 2 0 0 0 0 1\n2.0  1 2 0 0 0 0 1\n", "line 2: a double space"),
        ("1.0\t1 2 0 0 0 0 1\n", "line 1: a tab"),
        ("1.0,1,2,0,0,0,0,1\n", "line 1: a comma"),
        ("1.0 1 2 0 0 0 0 1 \n", "line 1: expected 8 fields"),
        ("1.0 1 2 0 0 0 1\n", "line 1: expected 8 fields"),
        ("1.0 1 x 0 0 0 0 1\n", "line 1: column ty: expected a number, found 'x'"),
        ("1.0 1 nan 0 0 0 0 1\n", "line 1: expected finite numbers"),
        ("1.0 1 2 0 0 0 0 2\n", "line 1: quaternion qx qy qz qw has norm 2"),
        ("2.0 1 2 0 0 0 0 1\n1.0 1 2 0 0 0 0 1\n", "line 2: utime goes back in time"),
        ("# only\n1.0 1 2 0 0 0 0 1\n1.000000 1 2 0 0 0 0 1\n", "line 3: duplicate utime"),
        ("# nothing\n", "no poses"),
        ("", "no poses"),
    ],
)
def test_bad_tum_files(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "a.tum").write_text(text)
    with pytest.raises(InputFormatError, match=message):
        read_tum(tmp_path / "a.tum")


def test_missing_file_and_empty_series(tmp_path: Path) -> None:
    with pytest.raises(MissingInputError):
        read_tum(tmp_path / "none.tum")
    with pytest.raises(DataError, match="empty trajectory"):
        write_tum(tmp_path / "a.tum", PoseSeries(np.zeros(0, np.int64), np.zeros((0, 3))))
    assert not (tmp_path / "a.tum").exists()
