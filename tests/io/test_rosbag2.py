"""rosbag2 bags (SQLite storage): the fixture bag reads and replays exactly as the same log in MCAP; image
topics of a bag the test writes with ``rosbags`` decode to the frames written; damaged bags fail clearly."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from relocalize.cli import main
from relocalize.errors import InputFormatError, MissingInputError
from relocalize.io.mcap_read import read_mcap
from relocalize.io.rosbag2 import bag_folder, read_bag
from relocalize.io.source import open_source, source_kind
from relocalize.io.tum import read_tum
from relocalize.types import ImageStream, Session

BAG = "nav2_turtlebot_sqlite3"


def _same_session(a: Session, b: Session) -> None:
    oa, ob = a.primary_odometry(), b.primary_odometry()
    np.testing.assert_array_equal(oa.utime, ob.utime)
    np.testing.assert_array_equal(oa.pose, ob.pose)
    assert oa.covariance_source == ob.covariance_source == "zero"
    assert a.measurements is not None and b.measurements is not None
    np.testing.assert_array_equal(a.measurements.utime, b.measurements.utime)
    np.testing.assert_array_equal(a.measurements.pose, b.measurements.pose)
    np.testing.assert_array_equal(a.measurements.covariance, b.measurements.covariance)


def test_fixture_bag_reads_as_the_mcap_log(shared_fixtures: Path) -> None:
    mcap = read_mcap(shared_fixtures / "nav2_turtlebot.mcap")
    folder = shared_fixtures / BAG
    # A bag is named by its folder, its metadata.yaml or its .db3: all three are the same bag.
    for name in (folder, folder / "metadata.yaml", folder / f"{BAG}.db3"):
        assert source_kind(name) == "rosbag2" and bag_folder(name) == folder
        bag = open_source(name)
        assert bag.name == BAG and bag.world_frame == "ENU"
        _same_session(bag, mcap)
    assert len(bag.primary_odometry()) == 2639 and bag.measurements is not None
    assert len(bag.measurements) == 135 and not bag.images


def test_fixture_bag_replays_to_the_mcap_trajectory(shared_fixtures: Path, tmp_path: Path) -> None:
    outs = {}
    for key, source in (("mcap", shared_fixtures / "nav2_turtlebot.mcap"), ("bag", shared_fixtures / BAG)):
        outs[key] = tmp_path / key
        rc = main(
            [
                "-q", "replay", str(source), "--out", str(outs[key]),
                "--odometry-topic", "/odom", "--measurement-topic", "/amcl_pose", "--outputs", "tum,metrics",
            ]
        )  # fmt: skip
        assert rc == 0
    for name in ("trajectory_online.tum", "trajectory_smoothed.tum", "trajectory_odometry.tum"):
        a, b = read_tum(outs["mcap"] / name), read_tum(outs["bag"] / name)
        assert len(a) > 100
        np.testing.assert_array_equal(a.utime, b.utime)
        np.testing.assert_array_equal(a.pose, b.pose)


def test_info_lists_the_bag_topics(shared_fixtures: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(shared_fixtures / BAG)]) == 0
    text = capsys.readouterr().out
    assert f"session {BAG}" in text and "sqlite3 storage" in text
    for topic in (
        "/odom (nav_msgs/msg/Odometry, 2639)",
        "/amcl_pose (geometry_msgs/msg/PoseWithCovarianceStamped, 135)",
        "/tf (tf2_msgs/msg/TFMessage, 5422)",
    ):
        assert topic in text


# --------------------------------------------------------------------------------------------------------
# A bag written here with rosbags: odometry and two image topics (raw bgr8 and PNG).


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _header(ts: Any, utime: int, frame: str) -> Any:
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](sec=utime // 1_000_000, nanosec=(utime % 1_000_000) * 1000)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _odometry(ts: Any, utime: int, x: float) -> Any:
    t = ts.types
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return t["nav_msgs/msg/Odometry"](
        header=_header(ts, utime, "odom"),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )


def _raw_image(ts: Any, utime: int, rgb: NDArray[np.uint8]) -> Any:
    h, w, _ = rgb.shape
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, utime, "camera"),
        height=h,
        width=w,
        encoding="bgr8",
        is_bigendian=0,
        step=w * 3,
        data=bgr.reshape(-1),
    )


def _png_image(ts: Any, utime: int, rgb: NDArray[np.uint8]) -> Any:
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    assert ok
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, utime, "camera"), format="png", data=png.reshape(-1)
    )


def write_image_bag(path: Path, frames: NDArray[np.uint8], utime: NDArray[np.int64]) -> None:
    """A SQLite bag: /odom at every frame time, the frames on /camera/image_raw (bgr8) and on
    /camera/image/compressed (PNG); bag timestamps 1 ms after the header stamps."""
    from rosbags.rosbag2 import Writer

    ts = _typestore()
    with Writer(path, version=9) as writer:
        topics = {
            "/odom": ("nav_msgs/msg/Odometry", _odometry),
            "/camera/image_raw": ("sensor_msgs/msg/Image", _raw_image),
            "/camera/image/compressed": ("sensor_msgs/msg/CompressedImage", _png_image),
        }
        conns = {
            name: writer.add_connection(name, msgtype, typestore=ts) for name, (msgtype, _) in topics.items()
        }
        for k, u in enumerate(utime.tolist()):
            for name, (msgtype, make) in topics.items():
                arg = 0.1 * k if name == "/odom" else frames[k]
                data = ts.serialize_cdr(make(ts, u, arg), msgtype)
                writer.write(conns[name], (u + 1000) * 1000, data)


@pytest.fixture
def image_bag(tmp_path: Path) -> tuple[Path, NDArray[np.uint8], NDArray[np.int64]]:
    rng = np.random.default_rng(7)
    frames = rng.integers(0, 256, size=(6, 16, 64, 3), dtype=np.uint8)
    utime = 1_700_000_000_000_000 + np.arange(6, dtype=np.int64) * 100_000
    write_image_bag(tmp_path / "cam_bag", frames, utime)
    return tmp_path / "cam_bag", frames, utime


def test_bag_image_topics_decode_to_the_frames_written(
    image_bag: tuple[Path, NDArray[np.uint8], NDArray[np.int64]],
) -> None:
    path, frames, utime = image_bag
    session = open_source(path)
    # Image topics are cameras in topic order: /camera/image/compressed 0, /camera/image_raw 1.
    assert sorted(session.images) == [0, 1]
    for stream in session.images.values():
        np.testing.assert_array_equal(stream.utime, utime)
        for i in (4, 0, 5):  # out of order: each frame is re-read from the bag on demand
            np.testing.assert_array_equal(stream.load(i), frames[i])
    chosen = read_bag(path / "metadata.yaml", image_topics=["/camera/image_raw"])
    assert sorted(chosen.images) == [0] and chosen.images[0].source.endswith(":/camera/image_raw")
    np.testing.assert_array_equal(chosen.images[0].load(2), frames[2])


def test_predict_reads_a_bag_image_topic(
    image_bag: tuple[Path, NDArray[np.uint8], NDArray[np.int64]], tmp_path: Path
) -> None:
    pytest.importorskip("torch")
    from relocalize.io.csvfiles import read_measurements
    from relocalize.regressor.config import InputConfig, ModelConfig, RegressorConfig, TrainConfig
    from relocalize.regressor.datasets import PoseImageSet
    from relocalize.regressor.predict import predict_session
    from relocalize.regressor.train import train_model

    path, frames, utime = image_bag
    rng = np.random.default_rng(3)
    pose = np.column_stack([rng.uniform(0, 20, 32), rng.uniform(0, 10, 32), rng.uniform(-3, 3, 32)])
    train = rng.integers(0, 256, size=(32, 16, 64, 3), dtype=np.uint8)
    config = RegressorConfig(
        input=InputConfig(resize_short=16, crop_height=16, crop_width=64, per_image_normalisation=False),
        model=ModelConfig(head="fixed", width=8, feature_dim=32),
        train=TrainConfig(epochs=1, batch_size=16, device="cpu"),
    )
    data = PoseImageSet("toy", lambda i: train[i], pose, 1_000_000 + np.arange(32, dtype=np.int64) * 100_000)
    ckpt = tmp_path / "model.pt"
    train_model(data, None, config, ckpt, progress=False)
    out = tmp_path / "measurements.csv"
    args = ["-q", "predict", str(path), "--model", str(ckpt), "--out", str(out), "--camera", "1"]
    assert main([*args, "--device", "cpu"]) == 0
    got = read_measurements(out).measurements
    # The same frames from memory give the same measurements: the bag's images are the frames written.
    memory = Session(
        "mem", "ENU", open_source(path).odometry, images={1: ImageStream(utime, 1, lambda i: frames[i])}
    )
    want = predict_session(memory, ckpt, device="cpu", camera=1)
    np.testing.assert_array_equal(got.utime, utime)
    np.testing.assert_allclose(got.pose, want.pose, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------------------------
# Damaged bags: one clear error naming the file.


def _copy_bag(shared_fixtures: Path, tmp_path: Path) -> Path:
    dst = tmp_path / BAG
    shutil.copytree(shared_fixtures / BAG, dst)
    for p in dst.iterdir():
        p.chmod(0o644)
    return dst


def test_truncated_storage_file_is_named(shared_fixtures: Path, tmp_path: Path) -> None:
    bag = _copy_bag(shared_fixtures, tmp_path)
    db3 = bag / f"{BAG}.db3"
    db3.write_bytes(db3.read_bytes()[: db3.stat().st_size // 2])
    with pytest.raises(InputFormatError, match=rf"{BAG}\.db3.*malformed"):
        open_source(bag)


def test_missing_metadata_is_named(
    shared_fixtures: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = _copy_bag(shared_fixtures, tmp_path)
    (bag / "metadata.yaml").unlink()
    for name in (bag, bag / f"{BAG}.db3"):
        with pytest.raises(MissingInputError, match=r"metadata\.yaml: no such file.*ros2 bag reindex"):
            open_source(name)
    assert main(["info", str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "metadata.yaml: no such file" in err[0]


def test_malformed_metadata_is_named(shared_fixtures: Path, tmp_path: Path) -> None:
    bag = _copy_bag(shared_fixtures, tmp_path)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: sqlite3", "storage_id: sqlite3"))
    with pytest.raises(
        InputFormatError, match=r"metadata\.yaml: not a usable rosbag2 metadata file.*storage_identifier"
    ):
        open_source(bag)
    meta.write_text("rosbag2_bagfile_information: [\n")
    with pytest.raises(InputFormatError, match=r"metadata\.yaml: not a usable rosbag2 metadata file") as e:
        open_source(bag)
    assert "\n" not in str(e.value)


def test_topic_of_the_wrong_type(shared_fixtures: Path, tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match=r"\.db3: odometry topic /amcl_pose has schema"):
        open_source(shared_fixtures / BAG, odometry_topic="/amcl_pose")
    with pytest.raises(
        MissingInputError, match=r"no messages on topic /scan; topics with messages: /amcl_pose"
    ):
        open_source(shared_fixtures / BAG, measurement_topic="/scan")
    # A connection that declares Odometry but holds other bytes: the record that does not decode is named.
    from rosbags.rosbag2 import Writer

    ts = _typestore()
    path = tmp_path / "liar"
    with Writer(path, version=9) as writer:
        conn = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        writer.write(conn, 1000, ts.serialize_cdr(_odometry(ts, 1, 0.0), "nav_msgs/msg/Odometry"))
        writer.write(conn, 2000, ts.serialize_cdr(_header(ts, 2, "odom"), "std_msgs/msg/Header"))
    with pytest.raises(InputFormatError, match=r"liar\.db3, record 1: /odom: message does not decode"):
        open_source(path)
