"""hloc / COLMAP-style pose files: known planar poses written as world-to-camera lines through a known
extrinsic and similarity come back exactly; malformed input is named by file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from relocalize.cli import main
from relocalize.errors import ConfigError, InputFormatError
from relocalize.geometry import wrap_angle
from relocalize.io.csvfiles import read_measurements
from relocalize.io.hloc import (
    Rigid3,
    Similarity3,
    measurements_from_pose_file,
    read_image_times,
    read_pose_file,
    similarity_from_up_axis,
    utime_from_image_name,
)

FloatArray = NDArray[np.float64]
T0 = 1_326_035_895_000_000


def _truth(n: int = 25, seed: int = 4) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    """Planar base_link poses (x, y, θ), a base height and small roll/pitch (a robot on uneven ground)."""
    rng = np.random.default_rng(seed)
    utime = T0 + np.sort(rng.choice(10_000_000, size=n, replace=False)).astype(np.int64)
    planar = np.column_stack(
        [rng.uniform(-80, 80, n), rng.uniform(-80, 80, n), rng.uniform(-np.pi, np.pi, n)]
    )
    tilt = np.column_stack([rng.uniform(-0.08, 0.08, n), rng.uniform(-0.08, 0.08, n), rng.uniform(-1, 1, n)])
    return utime, planar, tilt


def _world_T_base(planar: FloatArray, tilt: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotations (N, 3, 3) Rz(θ)·Ry(pitch)·Rx(roll) and positions (x, y, z) of base_link in the world."""
    rot = Rotation.from_euler("ZYX", np.column_stack([planar[:, 2], tilt[:, 1], tilt[:, 0]])).as_matrix()
    return rot, np.column_stack([planar[:, :2], tilt[:, 2]])


def _write_hloc(
    path: Path,
    names: list[str],
    planar: FloatArray,
    tilt: FloatArray,
    base_R_cam: FloatArray,
    base_t_cam: FloatArray,
    world_S_model: tuple[float, FloatArray, FloatArray],
) -> None:
    """hloc lines 'name qw qx qy qz tx ty tz' of the camera on each base pose, in the model's frame."""
    rot, pos = _world_T_base(planar, tilt)
    world_R_cam = rot @ base_R_cam
    centre_world = pos + rot @ base_t_cam
    s, r_s, t_s = world_S_model
    model_R_cam = r_s.T @ world_R_cam
    centre_model = (centre_world - t_s) @ r_s / s  # rows: R_sᵀ (c − t) / s
    cam_R_model = np.swapaxes(model_R_cam, 1, 2)
    cam_t_model = -np.einsum("nij,nj->ni", cam_R_model, centre_model)
    quat_xyzw = Rotation.from_matrix(cam_R_model).as_quat()
    with path.open("w", encoding="utf-8") as f:
        for name, q, t in zip(names, quat_xyzw, cam_t_model, strict=True):
            wxyz = (q[3], q[0], q[1], q[2])
            f.write(
                f"{name} {' '.join(repr(float(v)) for v in wxyz)} {' '.join(repr(float(v)) for v in t)}\n"
            )


# A forward-looking camera in ROS optical axes (x right, y down, z forward), 0.3 m ahead and 1.2 m above
# base_link, pitched 5° down; the model is scaled (0.5 model units per metre), turned and shifted.
BASE_R_CAM = Rotation.from_euler("ZYX", [-np.pi / 2, 0.0, -np.pi / 2 - np.radians(5.0)]).as_matrix()
BASE_T_CAM = np.array([0.3, -0.05, 1.2])
SIM = (2.0, Rotation.from_euler("ZYX", [0.7, 0.1, -0.2]).as_matrix(), np.array([310.0, -42.0, 3.5]))


def _assert_recovers(found_pose: FloatArray, planar: FloatArray) -> None:
    np.testing.assert_allclose(found_pose[:, :2], planar[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(found_pose[:, 2] - planar[:, 2]), 0.0, rtol=0, atol=1e-9)


def test_planar_poses_recovered_through_extrinsic_and_similarity(tmp_path: Path) -> None:
    utime, planar, tilt = _truth()
    order = np.random.default_rng(1).permutation(len(utime))  # hloc writes queries in any order
    names = [f"2012-01-08/lb3/Cam5/{int(u)}.tiff" for u in utime[order]]
    path = tmp_path / "results.txt"
    _write_hloc(path, names, planar[order], tilt[order], BASE_R_CAM, BASE_T_CAM, SIM)
    found = measurements_from_pose_file(
        path,
        position_sigma_m=2.0,
        heading_sigma_rad=0.1,
        world_S_model=Similarity3(*SIM),
        base_T_camera=Rigid3(BASE_R_CAM, BASE_T_CAM),
    )
    np.testing.assert_array_equal(found.utime, utime)
    _assert_recovers(found.pose, planar)
    np.testing.assert_array_equal(found.covariance[0], np.diag([2.0**2, 2.0**2, 0.1**2]))
    # Without the extrinsic the camera's own axes give another pose: the extrinsic is applied.
    wrong = measurements_from_pose_file(
        path, position_sigma_m=2.0, heading_sigma_rad=0.1, world_S_model=Similarity3(*SIM)
    )
    assert np.max(np.abs(wrong.pose[:, :2] - planar[:, :2])) > 0.2


def test_cli_imports_with_flags_and_image_times(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    utime, planar, tilt = _truth(n=12, seed=7)
    names = [f"query/img_{i:03d}.jpg" for i in range(len(utime))]
    roll, pitch, yaw = -95.0, 0.0, -90.0  # the same camera, given in degrees on the command line
    base_R_cam = Rotation.from_euler("ZYX", np.radians([yaw, pitch, roll])).as_matrix()
    sim_rpy = (10.0, -5.0, 40.0)
    sim = (
        0.25,
        Rotation.from_euler("ZYX", np.radians(sim_rpy[::-1])).as_matrix(),
        np.array([1.0, 2.0, -3.0]),
    )
    poses = tmp_path / "poses.txt"
    _write_hloc(poses, names, planar, tilt, base_R_cam, BASE_T_CAM, sim)
    times = tmp_path / "times.csv"
    times.write_text("name,utime\n" + "".join(f"{n},{int(u)}\n" for n, u in zip(names, utime, strict=True)))
    out = tmp_path / "meas.csv"
    argv = [
        "import-predictions",
        str(poses),
        "--position-sigma",
        "1.5",
        "--heading-sigma",
        "0.05",
        "--image-times",
        str(times),
        "--similarity=0.25,1,2,-3," + ",".join(str(a) for a in sim_rpy),
        "--camera-to-base=" + ",".join(str(v) for v in (*BASE_T_CAM, roll, pitch, yaw)),
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    assert "wrote 12 full-pose measurements" in capsys.readouterr().out
    meas = read_measurements(out).measurements
    np.testing.assert_array_equal(meas.utime, utime)
    _assert_recovers(meas.pose, planar)
    np.testing.assert_allclose(meas.covariance[:, 2, 2], 0.05**2, rtol=1e-15)
    # The same transforms as 4×4 matrix files.
    m_sim, m_ext = np.eye(4), np.eye(4)
    m_sim[:3, :3], m_sim[:3, 3] = sim[0] * sim[1], sim[2]
    m_ext[:3, :3], m_ext[:3, 3] = base_R_cam, BASE_T_CAM
    np.savetxt(tmp_path / "sim.txt", m_sim)
    np.savetxt(tmp_path / "ext.txt", m_ext, delimiter=",")
    argv[argv.index(next(a for a in argv if a.startswith("--similarity")))] = (
        f"--similarity={tmp_path / 'sim.txt'}"
    )
    argv[argv.index(next(a for a in argv if a.startswith("--camera-to")))] = (
        f"--camera-to-base={tmp_path / 'ext.txt'}"
    )
    assert main(argv) == 0
    _assert_recovers(read_measurements(out).measurements.pose, planar)


def test_up_axis_turns_a_y_up_model_onto_the_log(tmp_path: Path) -> None:
    utime, planar, tilt = _truth(n=10, seed=2)
    rot, pos = _world_T_base(planar, tilt)
    # An ENU log seen by a model whose y is up: model (x, y, z) = world (x, z, −y).
    m = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    cam_R_model = np.swapaxes(m @ rot, 1, 2)  # the camera is base_link
    cam_t_model = -np.einsum("nij,nj->ni", cam_R_model, pos @ m.T)
    q = Rotation.from_matrix(cam_R_model).as_quat()
    path = tmp_path / "poses.txt"
    path.write_text(
        "# image qw qx qy qz tx ty tz\n\n"
        + "".join(
            f"{int(u)}.png " + " ".join(repr(float(v)) for v in (q_[3], q_[0], q_[1], q_[2], *t)) + "\n"
            for u, q_, t in zip(utime, q, cam_t_model, strict=True)
        )
    )
    found = measurements_from_pose_file(
        path, position_sigma_m=1.0, heading_sigma_rad=0.1, world_S_model=similarity_from_up_axis("+y", "ENU")
    )
    _assert_recovers(found.pose, planar)
    # In a NED log a +z-up model is turned half a turn about x: (x, y, z) → (x, −y, −z).
    np.testing.assert_array_equal(similarity_from_up_axis("+z", "NED").rotation, np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(similarity_from_up_axis("-y", "NED").rotation @ [0, -1, 0], [0, 0, -1])
    with pytest.raises(ConfigError, match="up axis"):
        similarity_from_up_axis("y", "ENU")


def test_malformed_lines_are_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.txt"
    good = "1326035895099728.tiff 1 0 0 0 1 2 3"
    cases = {
        "expected 8 whitespace-separated fields": f"{good}\n1326035895299728.tiff 1 0 0 0 1 2\n",
        "column tz: expected a number": f"{good}\n1326035895299728.tiff 1 0 0 0 1 2 x3\n",
        "expected a unit quaternion": f"{good}\n1326035895299728.tiff 0.9 0 0 0 1 2 3\n",
        "again \\(first on line 1\\)": f"{good}\n{good}\n",
    }
    for message, text in cases.items():
        path.write_text(text)
        with pytest.raises(InputFormatError, match=message) as info:
            read_pose_file(path)
        assert str(info.value).startswith(f"{path}, line 2: "), str(info.value)
    path.write_text("# nothing\n")
    with pytest.raises(InputFormatError, match="no pose in the file"):
        read_pose_file(path)


def test_image_without_utime_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "poses.txt"
    path.write_text("a/1326035895099728.tiff 1 0 0 0 1 2 3\nquery/night_042.jpg 1 0 0 0 4 5 6\n")
    with pytest.raises(InputFormatError, match=r"'query/night_042\.jpg' carries no utime") as info:
        measurements_from_pose_file(path, position_sigma_m=1.0, heading_sigma_rad=0.1)
    assert str(info.value).startswith(f"{path}, line 2: ")
    times = tmp_path / "times.txt"
    times.write_text("a/1326035895099728.tiff 1326035895099728\n")
    with pytest.raises(InputFormatError, match=r"'query/night_042\.jpg' is not in the image times file"):
        measurements_from_pose_file(
            path, position_sigma_m=1.0, heading_sigma_rad=0.1, image_times=read_image_times(times)
        )
    # The CLI: one line, status 2, the file and line named.
    rc = main(
        [
            "import-predictions",
            str(path),
            "--position-sigma",
            "1",
            "--heading-sigma",
            "0.1",
            "--out",
            str(tmp_path / "m.csv"),
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert f"{path}, line 2: image 'query/night_042.jpg' carries no utime" in err
    assert not (tmp_path / "m.csv").exists()


def test_stated_covariance_is_required_and_csv_flags_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    poses = tmp_path / "poses.txt"
    poses.write_text("1326035895099728.tiff 1 0 0 0 1 2 3\n")
    out = str(tmp_path / "m.csv")
    assert main(["import-predictions", str(poses), "--position-sigma", "1", "--out", out]) == 2
    assert "give --heading-sigma RAD" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["import-predictions", str(poses), "--heading-sigma", "0.1", "--out", out])
    assert "--position-sigma" in capsys.readouterr().err
    csv = tmp_path / "pred.csv"
    csv.write_text("utime,x,y\n1326035895099728,1.0,2.0\n")
    rc = main(
        [
            "import-predictions",
            str(csv),
            "--position-sigma",
            "1",
            "--camera-to-base=0,0,1,0,0,0",
            "--out",
            out,
        ]
    )
    assert rc == 2
    assert "--camera-to-base apply to hloc pose files only" in capsys.readouterr().err
    rc = main(
        [
            "import-predictions",
            str(poses),
            "--position-sigma",
            "1",
            "--heading-sigma",
            "0.1",
            "--up-axis=-y",
            "--out",
            out,
        ]
    )
    assert rc == 2
    assert "--up-axis needs --world-frame" in capsys.readouterr().err


def test_same_utime_twice_and_duplicate_times_are_errors(tmp_path: Path) -> None:
    poses = tmp_path / "poses.txt"
    poses.write_text("Cam4/1326035895099728.tiff 1 0 0 0 1 2 3\nCam5/1326035895099728.tiff 1 0 0 0 1 2 3\n")
    with pytest.raises(InputFormatError, match="have the same utime 1326035895099728"):
        measurements_from_pose_file(poses, position_sigma_m=1.0, heading_sigma_rad=0.1)
    times = tmp_path / "times.txt"
    times.write_text("a.jpg,1\nb.jpg,2\na.jpg,3\n")
    with pytest.raises(InputFormatError, match=r"line 3: image 'a.jpg' again"):
        read_image_times(times)
    times.write_text("a.jpg,1.5\n")
    with pytest.raises(InputFormatError, match="line 1: column utime: expected an integer"):
        read_image_times(times)


def test_utime_from_image_name() -> None:
    assert utime_from_image_name("images/2012-01-08/lb3/Cam5/1326035895099728.tiff") == 1326035895099728
    assert utime_from_image_name("1326035895099728.tif") == 1326035895099728
    assert utime_from_image_name("img_0001.jpg") is None
    assert utime_from_image_name("1326035895099728_mask.tiff") is None
