"""The Foxglove side of write_mcap: protobuf channels (the default) that decode and equal the JSON option,
JPEG frames within a stated error, and the REP-105 transform tree map → odom → base_link."""

from __future__ import annotations

import base64
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from test_mcap_roundtrip import make_results, make_session

from relocalize.errors import DataError, InputFormatError
from relocalize.io import foxglove as fg
from relocalize.io.mcap_display import PATH_MAX_POSES, path_indices, period_rows
from relocalize.io.mcap_format import SESSION_METADATA
from relocalize.io.mcap_read import read_mcap
from relocalize.io.mcap_scan import decode_image
from relocalize.io.mcap_write import encode_image, write_mcap
from relocalize.types import ImageStream, Odometry, PoseSeries, Session

FloatArray = NDArray[np.float64]


def _messages(path: Path) -> list[tuple[Any, Any, Any]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


def _decode(schema: Any, data: bytes) -> Any:
    """A Foxglove protobuf payload decoded with the foxglove_schemas_protobuf class of its schema."""
    msg = fg.protobuf_class(schema.name)()
    msg.ParseFromString(data)
    return msg


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same replay written with protobuf (the default) and with JSON Foxglove channels."""
    session, _ = make_session()
    est, smoothed = make_results(session)
    root = tmp_path_factory.mktemp("fox")
    out = {"protobuf": root / "pb.mcap", "json": root / "json.mcap"}
    write_mcap(out["protobuf"], session, estimates=est, smoothed=smoothed)
    write_mcap(out["json"], session, estimates=est, smoothed=smoothed, foxglove_encoding="json")
    return out


def test_foxglove_channels_are_protobuf_and_decode_with_their_own_descriptors(files: dict[str, Path]) -> None:
    from google.protobuf import descriptor_pool, message_factory
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    seen: set[str] = set()
    for schema, channel, message in _messages(files["protobuf"]):
        if not schema.name.startswith("foxglove."):
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json"), channel.topic
            continue
        assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf"), channel.topic
        # As a viewer does: a message class built from the schema record alone.
        pool = descriptor_pool.DescriptorPool()
        for file in FileDescriptorSet.FromString(schema.data).file:
            pool.Add(file)
        own = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))()
        own.ParseFromString(message.data)
        decoded = _decode(schema, message.data)
        assert own.SerializeToString() == decoded.SerializeToString() == message.data, channel.topic
        if schema.name != "foxglove.SceneUpdate":
            stamp = decoded.timestamp
            assert stamp.seconds * 1_000_000_000 + stamp.nanos == message.log_time, channel.topic
        seen.add(schema.name)
    assert seen == set(fg.SCHEMAS)


def _same_content(expected: dict[str, Any], got: Any, where: str) -> None:
    """A JSON Foxglove message equals a decoded protobuf one, field by field (exact numbers)."""
    for key, value in expected.items():
        field = getattr(got, key)
        if key in ("timestamp", "lifetime"):
            assert (field.seconds, field.nanos) == (value["sec"], value["nsec"]), f"{where}.{key}"
        elif isinstance(value, dict):
            _same_content(value, field, f"{where}.{key}")
        elif isinstance(value, list):
            assert len(field) == len(value), f"{where}.{key}"
            for i, (a, b) in enumerate(zip(value, field, strict=True)):
                if isinstance(a, dict):
                    _same_content(a, b, f"{where}.{key}[{i}]")
                else:
                    assert a == b, f"{where}.{key}[{i}]"
        elif key == "data":
            assert bytes(field) == base64.b64decode(value), where
        else:
            assert field == value, f"{where}.{key}"


def test_protobuf_copies_equal_the_json_copies(files: dict[str, Path]) -> None:
    import json

    def by_topic(path: Path) -> dict[str, list[tuple[Any, bytes]]]:
        out: dict[str, list[tuple[Any, bytes]]] = {}
        for schema, channel, message in _messages(path):
            out.setdefault(channel.topic, []).append((schema, message.data))
        return out

    pb, js = by_topic(files["protobuf"]), by_topic(files["json"])
    assert sorted(pb) == sorted(js)
    for topic, rows in js.items():
        assert len(pb[topic]) == len(rows), topic
        for i, ((schema, data), (pb_schema, pb_data)) in enumerate(zip(rows, pb[topic], strict=True)):
            assert schema.name == pb_schema.name
            if schema.name.startswith("foxglove."):
                _same_content(json.loads(data), _decode(pb_schema, pb_data), f"{topic}[{i}]")
            else:
                assert data == pb_data, f"{topic}[{i}]"  # the project's own streams: the same JSON bytes


def test_protobuf_payloads_are_under_two_fifths_of_the_json_ones(files: dict[str, Path]) -> None:
    def payload_bytes(path: Path) -> int:
        return sum(
            len(m.data)
            for s, _, m in _messages(path)
            if s.name.startswith("foxglove.") and s.name != "foxglove.CompressedImage"
        )

    assert payload_bytes(files["protobuf"]) < 0.4 * payload_bytes(files["json"])  # images aside


def test_unknown_encoding_is_refused(tmp_path: Path) -> None:
    session, _ = make_session()
    with pytest.raises(DataError, match=r"foxglove_encoding must be 'protobuf' or 'json', got 'cbor'"):
        write_mcap(tmp_path / "x.mcap", session, foxglove_encoding="cbor")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_jpeg_frames_decode_within_a_few_levels(tmp_path: Path) -> None:
    """A smooth frame through JPEG (quality 90): mean error ≤ 1.5 levels, none above 8; PNG stays exact."""
    yy, xx = np.mgrid[0:48, 0:64]
    frame = np.stack([xx * 4, yy * 5, (xx + yy) * 2], axis=-1).astype(np.uint8)
    session, _ = make_session()
    images = {0: ImageStream(session.primary_odometry().utime[[10, 20]], 0, lambda i: frame, source="smooth")}
    session = Session(session.name, session.world_frame, session.odometry, images=images)
    for encoding in ("protobuf", "json"):
        path = tmp_path / f"{encoding}.mcap"
        write_mcap(path, session, image_format="jpeg", foxglove_encoding=encoding)  # type: ignore[arg-type]
        if encoding == "protobuf":
            fmt = [_decode(s, m.data).format for s, c, m in _messages(path) if c.topic == "/camera/0"]
            assert fmt == ["jpeg", "jpeg"]
        back = read_mcap(path).images[0].load(1)
        err = np.abs(back.astype(np.int64) - frame.astype(np.int64))
        assert back.shape == frame.shape and err.mean() <= 1.5 and err.max() <= 8, encoding
    assert np.array_equal(decode_image(encode_image(frame, "png"), "png"), frame)


def test_undecodable_protobuf_image_names_topic_and_record(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "bad_image.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata(SESSION_METADATA, {"format": "relocalize-mcap", "world_frame": "ENU", "name": "x"})
        sid = w.register_schema(
            "foxglove.CompressedImage", "protobuf", fg.schema_bytes("foxglove.CompressedImage", "protobuf")
        )
        cid = w.register_channel("/camera/0", "protobuf", sid)
        w.add_message(cid, log_time=1000, data=b"\xff\xff\xff", publish_time=1000)
        w.finish()
    image = read_mcap(path).images[0]
    with pytest.raises(
        InputFormatError, match=r"record 0: /camera/0: not a protobuf foxglove.CompressedImage"
    ):
        image.load(0)


# --------------------------------------------------------------------------------------------------------
# REP-105 frames
# --------------------------------------------------------------------------------------------------------


def _transforms(path: Path) -> list[tuple[int, str, str, float, float, float]]:
    """(log time µs, parent, child, x, y, yaw) of every FrameTransform, in file order (either encoding)."""
    import json

    out = []
    for schema, channel, message in _messages(path):
        if schema.name != "foxglove.FrameTransform":
            continue
        assert channel.topic == "/foxglove/tf"
        if channel.message_encoding == "json":
            t = json.loads(message.data)
            parent, child = t["parent_frame_id"], t["child_frame_id"]
            x, y, z = (t["translation"][k] for k in "xyz")
            q = [t["rotation"][k] for k in "xyzw"]
        else:
            m = _decode(schema, message.data)
            parent, child = m.parent_frame_id, m.child_frame_id
            x, y, z = m.translation.x, m.translation.y, m.translation.z
            q = [getattr(m.rotation, k) for k in "xyzw"]
        if child != "world_ned":
            assert q[0] == 0.0 and q[1] == 0.0 and z == 0.0
        out.append((message.log_time // 1000, parent, child, x, y, 2.0 * math.atan2(q[2], q[3])))
    return out


def _parents(path: Path) -> dict[str, set[str]]:
    parents: dict[str, set[str]] = {}
    for _, parent, child, *_ in _transforms(path):
        parents.setdefault(child, set()).add(parent)
    return parents


def _viewer_pose(
    transforms: list[tuple[int, str, str, float, float, float]], child: str, u: int
) -> FloatArray:
    """parent_T_child at time u as a viewer interpolates it: linear translation, slerp rotation."""
    rows = [(t, x, y, yaw) for t, _, c, x, y, yaw in transforms if c == child]
    times = np.array([r[0] for r in rows])
    k = int(np.searchsorted(times, u, side="right")) - 1
    assert 0 <= k < len(rows), f"{child}: no transform at or before {u}"
    if times[k] == u or k == len(rows) - 1:
        return np.array(rows[k][1:])
    (t0, x0, y0, a0), (t1, x1, y1, a1) = rows[k], rows[k + 1]
    s = (u - t0) / (t1 - t0)
    q0 = np.array([math.sin(a0 / 2), math.cos(a0 / 2)])
    q1 = np.array([math.sin(a1 / 2), math.cos(a1 / 2)])
    if q0 @ q1 < 0:
        q1 = -q1
    omega = math.acos(min(1.0, float(q0 @ q1)))
    q = q0 if omega < 1e-12 else (math.sin((1 - s) * omega) * q0 + math.sin(s * omega) * q1) / math.sin(omega)
    return np.array([x0 + s * (x1 - x0), y0 + s * (y1 - y0), 2.0 * math.atan2(q[0], q[1])])


def _compose(a: FloatArray, b: FloatArray) -> FloatArray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def _enu(ned: FloatArray) -> FloatArray:
    return np.array([ned[1], ned[0], math.pi / 2 - ned[2]])


def _angle_error(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def test_every_frame_has_exactly_one_parent(files: dict[str, Path]) -> None:
    for path in files.values():
        parents = _parents(path)
        assert parents == {"odom": {"map"}, "base_link": {"odom"}, "world_ned": {"map"}}


def test_map_odom_then_odometry_is_the_estimate_in_the_viewer(files: dict[str, Path]) -> None:
    session, _ = make_session()
    est, _ = make_results(session)
    tf = _transforms(files["protobuf"])
    map_odom = [row for row in tf if row[2] == "odom"]
    assert [r[0] for r in map_odom] == est.utime[est.valid].tolist()  # one per estimate, none before
    for i in np.flatnonzero(est.valid).tolist():
        u = int(est.utime[i])
        map_T_base = _compose(_viewer_pose(tf, "odom", u), _viewer_pose(tf, "base_link", u))
        expected = _enu(est.pose[i])
        np.testing.assert_allclose(map_T_base[:2], expected[:2], rtol=0, atol=1e-9)
        assert _angle_error(map_T_base[2], expected[2]) < 1e-9


def test_stream_frames(files: dict[str, Path]) -> None:
    frames: dict[str, set[str]] = {}
    for schema, channel, message in _messages(files["protobuf"]):
        if schema.name in ("foxglove.PoseInFrame", "foxglove.PosesInFrame"):
            frames.setdefault(channel.topic, set()).add(_decode(schema, message.data).frame_id)
        elif schema.name == "foxglove.SceneUpdate":
            for entity in _decode(schema, message.data).entities:
                frames.setdefault(channel.topic, set()).add(entity.frame_id)
    for topic, ids in frames.items():
        odometry = topic.startswith(("/foxglove/relocalize/odometry", "/foxglove/path/relocalize/odometry"))
        assert ids == {"odom" if odometry else "map"}, topic
    assert len(frames) == 14


def test_without_estimates_map_odom_follows_the_ground_truth(tmp_path: Path) -> None:
    session, _ = make_session()
    path = tmp_path / "gt.mcap"
    write_mcap(path, session, include_images=False)
    gt = session.groundtruth
    assert gt is not None
    assert _parents(path) == {"odom": {"map"}, "base_link": {"odom"}, "world_ned": {"map"}}
    tf = _transforms(path)
    odo_u = session.primary_odometry().utime
    inside = (gt.utime >= odo_u[0]) & (gt.utime <= odo_u[-1])
    assert [r[0] for r in tf if r[2] == "odom"] == gt.utime[inside].tolist()
    for i in np.flatnonzero(inside)[::7].tolist():
        u = int(gt.utime[i])
        map_T_base = _compose(_viewer_pose(tf, "odom", u), _viewer_pose(tf, "base_link", u))
        np.testing.assert_allclose(map_T_base[:2], _enu(gt.pose[i])[:2], rtol=0, atol=1e-9)
        assert _angle_error(map_T_base[2], _enu(gt.pose[i])[2]) < 1e-9


def test_odometry_alone_gets_a_static_identity_map_odom(tmp_path: Path) -> None:
    utime = 1_000_000 + np.arange(50, dtype=np.int64) * 10_000
    pose = np.column_stack([np.arange(50) * 0.1, np.zeros(50), np.zeros(50)])
    session = Session("odo", "ENU", {"odometry_100hz": Odometry(utime, pose, "absolute")})
    path = tmp_path / "odo.mcap"
    write_mcap(path, session)
    tf = _transforms(path)
    assert _parents(path) == {"odom": {"map"}, "base_link": {"odom"}}
    assert [r for r in tf if r[2] == "odom"] == [(1_000_000, "map", "odom", 0.0, 0.0, 0.0)]
    # ENU: odom → base_link is the odometry itself.
    last = [r for r in tf if r[2] == "base_link"][-1]
    assert last[0] == int(utime[-1]) and last[3] == pytest.approx(4.9) and last[4] == 0.0


def test_ground_truth_outside_the_odometry_gives_no_map_odom_there(tmp_path: Path) -> None:
    utime = 2_000_000 + np.arange(100, dtype=np.int64) * 10_000
    odo = Odometry(utime, np.column_stack([np.arange(100) * 0.1, np.zeros(100), np.zeros(100)]), "absolute")
    gt_u = np.array([1_000_000, 2_500_000, 2_990_000, 4_000_000])
    gt = PoseSeries(gt_u, np.array([[0.0, 0.0, 0.0], [10.0, 5.0, 0.5], [20.0, 5.0, 0.5], [0.0, 0.0, 0.0]]))
    path = tmp_path / "gap.mcap"
    write_mcap(path, Session("gap", "ENU", {"odometry_100hz": odo}, groundtruth=gt))
    assert [r[0] for r in _transforms(path) if r[2] == "odom"] == [2_500_000, 2_990_000]


@pytest.mark.parametrize("flags", [[], ["--foxglove-encoding", "json"]])
def test_convert_chooses_the_foxglove_encoding(
    tmp_path: Path, flags: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    from relocalize.cli import main

    session, _ = make_session()
    src = tmp_path / "src.mcap"
    write_mcap(src, session, include_images=False)
    out = tmp_path / "out.mcap"
    assert main(["convert", str(src), str(out), *flags]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    encodings = {c.message_encoding for s, c, _ in _messages(out) if s.name.startswith("foxglove.")}
    assert encodings == ({"json"} if flags else {"protobuf"})
    np.testing.assert_array_equal(read_mcap(out).primary_odometry().pose, session.primary_odometry().pose)


def test_display_positions_are_rounded_to_a_millimetre_power_of_two() -> None:
    p = fg.pose_dict(1.00031, -2.00049, 0.1)["position"]
    for got, value in ((p["x"], 1.00031), (p["y"], -2.00049)):
        assert got * 1024 == round(got * 1024) and abs(got - value) <= 2.0**-11
    assert math.isnan(fg.pose_dict(float("nan"), 0.0, 0.0)["position"]["x"])


def test_path_decimation_keeps_successive_paths_alike() -> None:
    for n in (0, 1, 498, 499, 500, 997, 998, 999, 47_998):
        idx = path_indices(n)
        assert idx[0] == 0 and idx[-1] == n and idx.size <= PATH_MAX_POSES and np.all(np.diff(idx) > 0), n
    # Two paths 200 rows apart with the same stride share every pose but the newest of the first.
    a, b = path_indices(30_000), path_indices(30_200)
    assert np.array_equal(a[:-1], b[: a.size - 1])
    utime = np.array([0, 10, 49_999, 50_000, 50_001, 120_000, 130_000], dtype=np.int64)
    assert period_rows(utime, 50_000).tolist() == [0, 3, 5, 6]
    assert period_rows(np.zeros(0, np.int64), 50_000).size == 0
