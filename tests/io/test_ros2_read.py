"""ROS 2 logs: the Nav2 fixture, and small CDR logs written here with mcap-ros2-support."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from relocalize.errors import ConfigError, InputFormatError, RelocalizeError
from relocalize.geometry import (
    adjoint,
    between,
    compose,
    covariance_body_to_world,
    inverse,
    is_psd,
    quaternion_from_yaw,
)
from relocalize.io.mcap_read import read_mcap
from relocalize.io.mcap_scan import McapReadConfig
from relocalize.io.mcap_write import encode_image
from relocalize.io.ros2 import ZERO_ODOMETRY_NOTE, per_step_covariance, topic_times
from relocalize.types import interpolate_poses

# --------------------------------------------------------------------------------------------------------
# The Nav2 TurtleBot fixture
# --------------------------------------------------------------------------------------------------------


@pytest.fixture
def nav2(shared_fixtures: Path) -> Path:
    path = shared_fixtures / "nav2_turtlebot.mcap"
    if not path.is_file():
        pytest.skip("nav2_turtlebot.mcap is absent")
    return path


def test_nav2_counts_times_and_covariance_policy(nav2: Path) -> None:
    s = read_mcap(nav2)
    assert s.world_frame == "ENU"
    odo = s.primary_odometry()
    assert list(s.odometry) == ["/odom"] and odo.kind == "absolute"
    assert len(odo) == 2639
    assert odo.step_covariance is None and odo.covariance_source == "zero"
    assert any(ZERO_ODOMETRY_NOTE in n for n in s.notes)
    assert "explicit, configured noise model, never a silent one" in ZERO_ODOMETRY_NOTE
    m = s.measurements
    assert m is not None and len(m) == 135  # every AMCL covariance is valid: none dropped
    assert not any("dropped" in n for n in s.notes)
    assert any(n.startswith("/tf: 5422 messages") and "map->odom 921" in n for n in s.notes)
    # Header stamps (simulation time), not the wall-clock log times.
    assert odo.utime[0] == 928_800_000 and 1.025e9 <= odo.utime[-1] <= 1.026e9
    assert m.utime[0] == 924_102_000 and m.utime[0] < odo.utime[0]
    assert any("1 measurement(s) before the first" in n for n in s.notes)
    stamp, log_time = topic_times(nav2, "/odom")
    np.testing.assert_array_equal(stamp, odo.utime)
    assert np.all(log_time > 1.7e18)  # wall clock, ns
    # Plausible values: a TurtleBot's 97 s drive, PSD planar covariances.
    length = float(np.sum(np.linalg.norm(np.diff(odo.pose[:, :2], axis=0), axis=1)))
    assert 10.0 < length < 100.0
    assert np.all(is_psd(m.covariance)) and np.all(m.covariance[:, [0, 1, 2], [0, 1, 2]] > 0)
    assert m.has_heading.all()


def test_nav2_amcl_lies_on_the_odometry_track_through_tf(nav2: Path) -> None:
    """map_T_body from AMCL ≈ map_T_odom (/tf) ∘ odom_T_body (/odom) at the AMCL stamps."""
    config = McapReadConfig(groundtruth_tf_parent="map", groundtruth_tf_child="odom")
    s = read_mcap(nav2, groundtruth_topic="/tf", config=config)
    map_t_odom = s.groundtruth
    m, odo = s.measurements, s.primary_odometry()
    assert map_t_odom is not None and m is not None and len(map_t_odom) == 921
    from relocalize.types import PoseSeries

    series = PoseSeries(odo.utime, odo.pose)
    inside = (m.utime >= max(odo.utime[0], map_t_odom.utime[0])) & (
        m.utime <= min(odo.utime[-1], map_t_odom.utime[-1])
    )
    assert inside.sum() > 100
    predicted = compose(
        interpolate_poses(map_t_odom, m.utime[inside]), interpolate_poses(series, m.utime[inside])
    )
    err = np.linalg.norm(predicted[:, :2] - m.pose[inside, :2], axis=1)
    assert np.median(err) < 0.1 and np.max(err) < 0.5


def test_nav2_tf_ground_truth_needs_a_pair(nav2: Path) -> None:
    with pytest.raises(ConfigError, match=r"map->odom \(921\)"):
        read_mcap(nav2, groundtruth_topic="/tf")


def test_nav2_wrong_schema_for_role(nav2: Path) -> None:
    with pytest.raises(InputFormatError, match=r"odometry topic /amcl_pose has schema"):
        read_mcap(nav2, odometry_topic="/amcl_pose")


# --------------------------------------------------------------------------------------------------------
# Small ROS 2 logs written here
# --------------------------------------------------------------------------------------------------------

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
POSE = "Point position\nQuaternion orientation\n"
SEP = "=" * 80 + "\n"


def _defs(body: str, *deps: tuple[str, str]) -> str:
    return body + "".join(f"{SEP}MSG: {name}\n{text}" for name, text in deps)


_COMMON = [
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
    ("geometry_msgs/PoseWithCovariance", "Pose pose\nfloat64[36] covariance\n"),
    ("geometry_msgs/Pose", POSE),
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"),
]
ODOMETRY_DEF = _defs(
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n",
    *_COMMON,
    ("geometry_msgs/TwistWithCovariance", "Twist twist\nfloat64[36] covariance\n"),
    ("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
)
POSE_COV_DEF = _defs("std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n", *_COMMON)
IMAGE_DEF = _defs(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
    "uint8[] data\n",
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
)
COMPRESSED_DEF = _defs(
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
)


def _stamp(utime: int) -> dict[str, int]:
    return {"sec": utime // 1_000_000, "nanosec": (utime % 1_000_000) * 1000}


def _pose_cov(x: float, y: float, yaw: float, cov3: NDArray[np.float64]) -> dict[str, Any]:
    q = quaternion_from_yaw(yaw)
    full = np.zeros((6, 6))
    idx = np.array([0, 1, 5])
    full[np.ix_(idx, idx)] = cov3
    full[2, 2] = full[3, 3] = full[4, 4] = 99.0  # non-planar entries are ignored
    return {
        "pose": {
            "position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
        },
        "covariance": full.reshape(-1).tolist(),
    }


def _cumulative_track(
    n: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Absolute poses with a cumulative covariance built from a known per-step Q (body axes)."""
    rng = np.random.default_rng(5)
    steps = np.column_stack([rng.uniform(0.05, 0.2, n), rng.normal(0, 0.01, n), rng.normal(0, 0.2, n)])
    pose = np.zeros((n, 3))
    for k in range(1, n):
        pose[k] = compose(pose[k - 1], steps[k])
    a = rng.normal(size=(3, 3)) * 0.01
    q = a @ a.T + np.diag([1e-4, 4e-5, 1e-4])
    body = np.zeros((n, 3, 3))
    for k in range(1, n):
        f = adjoint(inverse(between(pose[k - 1], pose[k])))
        body[k] = f @ body[k - 1] @ f.T + q
    world = covariance_body_to_world(body, pose[:, 2])
    utime = 5_000_000 + np.arange(n, dtype=np.int64) * 20_000
    return utime, pose, world, q


def _write_log(path: Path, *, second_odometry: bool = False, raw: bool = False) -> dict[str, Any]:
    """A small ROS 2 log; ``raw``: uncompressed chunks without CRCs, so damage reaches the CDR decoder."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    utime, pose, world, q = _cumulative_track(40)
    rng = np.random.default_rng(9)
    rgb = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE, enable_crcs=False) if raw else Writer(f)
        odom = w.register_msgdef("nav_msgs/msg/Odometry", ODOMETRY_DEF)
        pwc = w.register_msgdef("geometry_msgs/msg/PoseWithCovarianceStamped", POSE_COV_DEF)
        img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_DEF)
        cimg = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_DEF)
        stamps = utime.tolist()
        stamps.insert(10, stamps[10])  # a duplicated stamp
        rows = list(range(40))
        rows.insert(10, 10)
        for j, (u, k) in enumerate(zip(stamps, rows, strict=True)):
            msg = {
                "header": {"stamp": _stamp(u), "frame_id": "odom"},
                "child_frame_id": "base_link",
                "pose": _pose_cov(*pose[k], world[k]),
                "twist": {
                    "twist": {
                        "linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0},
                    },
                    "covariance": [0.0] * 36,
                },
            }
            w.write_message("/odom", odom, msg, log_time=10**18 + j * 10**6)
            if second_odometry and j < 3:
                w.write_message("/wheel_odom", odom, msg, log_time=10**18 + j * 10**6)
        covs = [np.diag([0.5, 0.4, 0.1])] * 6
        covs[2] = np.zeros((3, 3))  # all zero
        covs[4] = np.diag([0.5, -0.4, 0.1])  # not PSD
        for i, c in enumerate(covs):
            u = int(utime[5 * i + 2])
            msg = {
                "header": {"stamp": _stamp(u), "frame_id": "map"},
                **{"pose": _pose_cov(1.0 * i, 2.0, 0.3, c)},
            }
            w.write_message("/amcl_pose", pwc, msg, log_time=10**18 + i)
        for i, enc in enumerate(["rgb8", "bgr8", "mono8"]):
            data = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "mono8": rgb[:, :, 0]}[enc]
            step = data.shape[1] * (1 if enc == "mono8" else 3)
            msg = {
                "header": {"stamp": _stamp(int(utime[i])), "frame_id": "cam"},
                "height": 4,
                "width": 5,
                "encoding": enc,
                "is_bigendian": 0,
                "step": step,
                "data": np.ascontiguousarray(data).tobytes(),
            }
            w.write_message("/cam/raw", img, msg, log_time=10**18 + i)
        png = encode_image(rgb, "png")
        msg = {"header": {"stamp": _stamp(int(utime[3])), "frame_id": "cam"}, "format": "png", "data": png}
        w.write_message("/cam/compressed", cimg, msg, log_time=10**18)
        w.finish()
    return {"utime": utime, "pose": pose, "q": q, "rgb": rgb}


def test_synthetic_log_cumulative_covariance_duplicates_images(tmp_path: Path) -> None:
    path = tmp_path / "ros2.mcap"
    truth = _write_log(path)
    s = read_mcap(path)
    odo = s.primary_odometry()
    np.testing.assert_array_equal(odo.utime, truth["utime"])  # the duplicate was dropped
    np.testing.assert_allclose(odo.pose, truth["pose"], atol=1e-12)
    assert any("1 row(s) with a repeated header stamp dropped" in n for n in s.notes)
    assert odo.covariance_source == "cumulative" and odo.step_covariance is not None
    np.testing.assert_array_equal(odo.step_covariance[0], np.zeros((3, 3)))
    np.testing.assert_allclose(odo.step_covariance[1:], np.broadcast_to(truth["q"], (39, 3, 3)), atol=1e-12)
    m = s.measurements
    assert m is not None and len(m) == 4  # the all-zero and the non-PSD rows dropped
    assert any("2 of 6 row(s)" in n and "dropped" in n for n in s.notes)
    np.testing.assert_array_equal(m.pose[:, 0], [0.0, 1.0, 3.0, 5.0])
    assert sorted(s.images) == [0, 1]  # /cam/compressed, /cam/raw in topic order
    raw, comp = s.images[1], s.images[0]
    assert len(raw) == 3 and len(comp) == 1
    rgb = truth["rgb"]
    np.testing.assert_array_equal(raw.load(0), rgb)
    np.testing.assert_array_equal(raw.load(1), rgb)
    np.testing.assert_array_equal(raw.load(2), np.repeat(rgb[:, :, :1], 3, axis=2))
    np.testing.assert_array_equal(comp.load(0), rgb)
    assert comp.utime[0] == truth["utime"][3]


def test_synthetic_log_policies(tmp_path: Path) -> None:
    path = tmp_path / "ros2.mcap"
    _write_log(path)
    with pytest.raises(InputFormatError, match="repeats") as e:
        read_mcap(path, config=McapReadConfig(duplicate_stamps="error"))
    assert e.value.record == 11
    with pytest.raises(InputFormatError, match="invalid_measurement_covariance = error") as e:
        read_mcap(path, config=McapReadConfig(invalid_measurement_covariance="error"))
    assert e.value.record == 2
    kept = read_mcap(path, config=McapReadConfig(invalid_measurement_covariance="keep"))
    assert kept.measurements is not None and len(kept.measurements) == 6
    assert any("kept as they are" in n for n in kept.notes)
    ignored = read_mcap(path, config=McapReadConfig(odometry_covariance="ignore"))
    assert ignored.primary_odometry().step_covariance is None
    assert any("ignored" in n for n in ignored.notes)


def test_ambiguous_odometry_lists_candidates(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    _write_log(path, second_odometry=True)
    with pytest.raises(InputFormatError, match="several odometry topics, choose one: /odom, /wheel_odom"):
        read_mcap(path)
    s = read_mcap(path, odometry_topic="/wheel_odom")
    assert list(s.odometry) == ["/wheel_odom"] and len(s.primary_odometry()) == 3


def test_per_step_covariance_projects_and_counts() -> None:
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    shrinking = np.array([np.eye(3), np.eye(3) * 0.5, np.eye(3) * 0.25])
    q, projected = per_step_covariance(pose, shrinking)
    assert projected == 2 and np.all(is_psd(q))


@pytest.fixture(scope="module")
def raw_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("ros2") / "raw.mcap"
    _write_log(path, raw=True)
    return path.read_bytes()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_cdr_raises_only_relocalize_errors(
    tmp_path: Path, raw_log: bytes, data: st.DataObject
) -> None:
    buf = bytearray(raw_log)
    for _ in range(data.draw(st.integers(1, 6))):
        buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.integers(0, 255))
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(buf))
    try:
        s = read_mcap(path)
        for stream in s.images.values():
            for i in range(len(stream)):
                stream.load(i)
    except RelocalizeError:
        pass
