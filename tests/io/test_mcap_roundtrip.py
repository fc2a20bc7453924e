"""write_mcap → read_mcap is exact for the project's streams in either Foxglove encoding; the Foxglove copies
are well formed (JSON: against their JSON Schemas; protobuf: decoded with foxglove_schemas_protobuf and with
the file's own descriptors, equal to the JSON copies) and ENU."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.io import foxglove as fg
from relocalize.io.mcap_display import DISPLAY_PERIOD_US
from relocalize.io.mcap_format import SESSION_METADATA
from relocalize.io.mcap_read import read_mcap, read_mcap_results
from relocalize.io.mcap_write import write_mcap
from relocalize.types import Estimates, Events, ImageStream, Measurements, Odometry, PoseSeries, Session

T0 = 1_326_044_265_000_000  # an NCLT-like epoch in µs


def _psd(rng: np.random.Generator, n: int, scale: float = 0.1) -> NDArray[np.float64]:
    a = rng.normal(scale=scale, size=(n, 3, 3))
    return np.asarray(a @ np.swapaxes(a, 1, 2) + 1e-6 * np.eye(3))


def _frames(rng: np.random.Generator, n: int) -> list[NDArray[np.uint8]]:
    return [rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8) for _ in range(n)]


def make_session(world_frame: str = "NED") -> tuple[Session, dict[int, list[NDArray[np.uint8]]]]:
    rng = np.random.default_rng(7)
    n = 300
    utime = T0 + np.arange(n, dtype=np.int64) * 10_000 + rng.integers(0, 3, n)  # 100 Hz, irregular µs
    heading = np.cumsum(rng.normal(0.0, 0.05, n))
    pose = np.column_stack(
        [
            np.cumsum(np.cos(heading)) * 0.1,
            np.cumsum(np.sin(heading)) * 0.1,
            np.mod(heading + np.pi, 2 * np.pi) - np.pi,
        ]
    )
    step = _psd(rng, n, 0.01)
    step[0] = 0.0
    absolute = Odometry(
        utime, pose, "absolute", step_covariance=step, covariance_source="cumulative", name="odometry_100hz"
    )
    rel_u = utime[::20]
    relative = Odometry(rel_u, rng.normal(0.0, 0.3, (rel_u.size, 3)), "relative", name="odometry_rel")
    gt_u = utime[::3]
    gt = PoseSeries(
        gt_u, pose[::3] + rng.normal(0, 0.01, (gt_u.size, 3)), _psd(rng, gt_u.size), name="groundtruth"
    )
    m_u = utime[5::15]
    m_pose = gt.pose[::5][: m_u.size] + rng.normal(0, 0.5, (m_u.size, 3))
    m_cov = _psd(rng, m_u.size, 1.0)
    position_only = np.arange(m_u.size) % 3 == 1
    m_pose[position_only, 2] = np.nan
    m_cov[position_only, 2, :] = np.nan
    m_cov[position_only, :, 2] = np.nan
    meas = Measurements(m_u, m_pose, m_cov)
    events = Events(
        np.array([utime[100], utime[100], utime[250]]),
        ("teleport", "teleport-featureless", "kidnap"),
        rng.normal(size=(3, 3)),
        rng.normal(size=(3, 3)),
    )
    frames = {5: _frames(rng, 4), 1: _frames(rng, 3)}
    images = {
        k: ImageStream(utime[10::40][: len(f)], k, (lambda i, f=f: f[i]), source=f"cam{k}")
        for k, f in frames.items()
    }
    session = Session(
        name="2012-01-08",
        world_frame=world_frame,  # type: ignore[arg-type]
        odometry={"odometry_100hz": absolute, "odometry_rel": relative},
        groundtruth=gt,
        groundtruth_node_utimes=gt_u[::10],
        groundtruth_node_covariance=_psd(rng, gt_u[::10].size),
        measurements=meas,
        events=events,
        images=images,
        notes=("dropped 3 NaN ground-truth rows", "odometry covariance from odometry_cov_100hz.csv"),
    )
    return session, frames


def make_results(session: Session) -> tuple[Estimates, PoseSeries]:
    rng = np.random.default_rng(3)
    m = session.measurements
    assert m is not None
    n = len(m)
    pose = m.pose.copy()
    pose[:, 2] = rng.uniform(-3, 3, n)
    cov = _psd(rng, n)
    pose[0] = np.nan
    cov[0] = np.nan
    status = tuple(["missing"] + ["used", "rejected", "down-weighted", "kidnap"] * n)[:n]
    est = Estimates(m.utime, pose, cov, status)
    smoothed = PoseSeries(m.utime[1:], pose[1:], cov[1:], name="smoothed")
    return est, smoothed


def _same(a: NDArray[Any] | None, b: NDArray[Any] | None) -> None:
    assert (a is None) == (b is None)
    if a is not None and b is not None:
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)  # exact, NaN == NaN


Written = tuple[Path, Session, dict[int, list[NDArray[np.uint8]]]]


def _write_replay(path: Path, **options: Any) -> Written:
    session, frames = make_session()
    est, smoothed = make_results(session)
    write_mcap(path, session, estimates=est, smoothed=smoothed, **options)
    return path, session, frames


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Written:
    """The writer's defaults: Foxglove channels in protobuf."""
    return _write_replay(tmp_path_factory.mktemp("mcap") / "replay.mcap")


@pytest.fixture(scope="module")
def written_json(tmp_path_factory: pytest.TempPathFactory) -> Written:
    """The same streams with the Foxglove channels in JSON."""
    return _write_replay(tmp_path_factory.mktemp("mcap_json") / "replay.mcap", foxglove_encoding="json")


@pytest.mark.parametrize("fixture", ["written", "written_json"])
def test_round_trip_is_exact(fixture: str, request: pytest.FixtureRequest) -> None:
    path, session, frames = request.getfixturevalue(fixture)
    back = read_mcap(path)
    assert back.name == session.name and back.world_frame == "NED"
    assert back.notes == session.notes
    assert set(back.odometry) == {"odometry_100hz", "odometry_rel"}
    for name, odo in session.odometry.items():
        got = back.odometry[name]
        assert got.kind == odo.kind and got.covariance_source == odo.covariance_source
        _same(got.utime, odo.utime)
        _same(got.pose, odo.pose)
        _same(got.step_covariance, odo.step_covariance)
    assert back.primary_odometry().name == "odometry_100hz"
    assert session.groundtruth is not None and back.groundtruth is not None
    _same(back.groundtruth.utime, session.groundtruth.utime)
    _same(back.groundtruth.pose, session.groundtruth.pose)
    _same(back.groundtruth.covariance, session.groundtruth.covariance)
    _same(back.groundtruth_node_utimes, session.groundtruth_node_utimes)
    _same(back.groundtruth_node_covariance, session.groundtruth_node_covariance)
    assert session.measurements is not None and back.measurements is not None
    _same(back.measurements.utime, session.measurements.utime)
    _same(back.measurements.pose, session.measurements.pose)
    _same(back.measurements.covariance, session.measurements.covariance)
    np.testing.assert_array_equal(back.measurements.has_heading, session.measurements.has_heading)
    assert not back.measurements.has_heading.all()
    assert session.events is not None and back.events is not None
    assert back.events.kind == session.events.kind
    _same(back.events.utime, session.events.utime)
    _same(back.events.pose_from, session.events.pose_from)
    _same(back.events.pose_to, session.events.pose_to)
    assert sorted(back.images) == [1, 5]
    for k, stream in session.images.items():
        _same(back.images[k].utime, stream.utime)
        for i in range(len(stream)):
            np.testing.assert_array_equal(back.images[k].load(i), frames[k][i])


@pytest.mark.parametrize("fixture", ["written", "written_json"])
def test_results_round_trip(fixture: str, request: pytest.FixtureRequest) -> None:
    path, session, _ = request.getfixturevalue(fixture)
    est, smoothed = make_results(session)
    got_est, got_smoothed = read_mcap_results(path)
    assert got_est is not None and got_smoothed is not None
    assert got_est.status == est.status
    _same(got_est.pose, est.pose)
    _same(got_est.covariance, est.covariance)
    _same(got_smoothed.utime, smoothed.utime)
    _same(got_smoothed.pose, smoothed.pose)


def _messages(path: Path) -> list[tuple[Any, Any, Any]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        return [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=False)]


def _validate(value: Any, schema: dict[str, Any], where: str) -> None:
    """A small JSON-Schema check: types, required keys, numeric bounds, nested objects and arrays."""
    types = schema.get("type")
    allowed = [types] if isinstance(types, str) else (types or [])
    py = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
    if allowed:
        ok = False
        for t in allowed:
            if t == "integer":
                ok |= isinstance(value, int) and not isinstance(value, bool)
            elif t == "number":
                ok |= isinstance(value, (int, float)) and not isinstance(value, bool)
            else:
                ok |= isinstance(value, py[t])
        assert ok, f"{where}: {value!r} is not {allowed}"
    if "minimum" in schema and value is not None:
        assert value >= schema["minimum"], where
    if "maximum" in schema and value is not None:
        assert value <= schema["maximum"], where
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                _validate(value[key], sub, f"{where}.{key}")
    if isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            _validate(item, schema["items"], f"{where}[{i}]")


def _quaternions(obj: Any) -> list[dict[str, float]]:
    if isinstance(obj, dict):
        if set(obj) == {"x", "y", "z", "w"}:
            return [obj]
        return [q for v in obj.values() for q in _quaternions(v)]
    if isinstance(obj, list):
        return [q for v in obj for q in _quaternions(v)]
    return []


def test_foxglove_copies_validate(written_json: Written) -> None:
    path, _, _ = written_json
    by_topic: dict[str, str] = {}
    counts: dict[str, int] = {}
    for schema, channel, message in _messages(path):
        by_topic[channel.topic] = schema.name
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert message.log_time == message.publish_time
        if not schema.name.startswith("foxglove."):
            continue
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        declared = json.loads(schema.data)
        assert declared["title"] == schema.name
        payload = json.loads(message.data)
        _validate(payload, fg.SCHEMAS[schema.name], channel.topic)
        for q in _quaternions(payload):
            assert abs(np.linalg.norm([q["x"], q["y"], q["z"], q["w"]]) - 1.0) < 1e-12
        stamp = payload.get("timestamp")
        if stamp is not None and schema.name != "foxglove.FrameTransform":
            assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == message.log_time
    expected = {
        "/relocalize/odometry": "relocalize.Odometry",
        "/relocalize/odometry/odometry_rel": "relocalize.Odometry",
        "/relocalize/ground_truth": "relocalize.PoseStamped",
        "/relocalize/measurements": "relocalize.Measurement",
        "/relocalize/estimate": "relocalize.Estimate",
        "/relocalize/estimate_smoothed": "relocalize.PoseStamped",
        "/relocalize/events": "relocalize.Event",
        "/camera/5": "foxglove.CompressedImage",
        "/foxglove/relocalize/odometry": "foxglove.PoseInFrame",
        "/foxglove/path/relocalize/odometry": "foxglove.PosesInFrame",
        "/foxglove/relocalize/ground_truth": "foxglove.PoseInFrame",
        "/foxglove/path/relocalize/estimate": "foxglove.PosesInFrame",
        "/foxglove/covariance/relocalize/measurements": "foxglove.SceneUpdate",
        "/foxglove/covariance/relocalize/estimate": "foxglove.SceneUpdate",
        "/foxglove/relocalize/events": "foxglove.SceneUpdate",
        "/foxglove/log/relocalize/events": "foxglove.Log",
        "/foxglove/tf": "foxglove.FrameTransform",
    }
    for topic, name in expected.items():
        assert by_topic.get(topic) == name, topic
    # 300 rows at 100 Hz span 2.99 s: 60 display periods of 50 ms, each shown by its first row, plus the
    # last row.
    assert DISPLAY_PERIOD_US == 50_000
    assert counts["/relocalize/odometry"] == 300 and counts["/foxglove/relocalize/odometry"] == 61
    # The first estimate row has no pose: no Foxglove pose or ellipse for it.
    assert counts["/foxglove/relocalize/estimate"] == counts["/relocalize/estimate"] - 1


def test_metadata_and_time_order(written_json: Written) -> None:
    from mcap.reader import make_reader

    path, session, _ = written_json
    with path.open("rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        summary = reader.get_summary()
    assert meta[SESSION_METADATA]["world_frame"] == "NED"
    assert (
        json.loads(meta[SESSION_METADATA]["odometry"])["odometry_100hz"]["covariance_source"] == "cumulative"
    )
    assert summary is not None and summary.statistics.chunk_count >= 1
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    times = [m.log_time for _, _, m in _messages(path)]
    assert times == sorted(times)
    assert times[0] == int(session.primary_odometry().utime[0]) * 1000


def test_ned_pose_heading_north_is_enu_yaw_half_pi(tmp_path: Path) -> None:
    gt = PoseSeries(
        np.array([1_000_000, 2_000_000]),
        np.array([[1.0, 2.0, 0.0], [3.0, 5.0, np.pi / 2]]),
        np.array([np.diag([4.0, 1.0, 0.1]), np.eye(3)]),
    )
    odo = Odometry(gt.utime, gt.pose, "absolute")
    session = Session("s", "NED", {"odometry_100hz": odo}, groundtruth=gt)
    path = tmp_path / "ned.mcap"
    write_mcap(path, session, foxglove_encoding="json")
    poses = [
        json.loads(m.data) for _, c, m in _messages(path) if c.topic == "/foxglove/relocalize/ground_truth"
    ]
    p0, p1 = poses[0]["pose"], poses[1]["pose"]
    assert (p0["position"]["x"], p0["position"]["y"]) == (2.0, 1.0)  # (E, N) = (y, x)
    yaw0 = 2 * np.arctan2(p0["orientation"]["z"], p0["orientation"]["w"])
    assert yaw0 == pytest.approx(np.pi / 2)  # NED heading north → ENU yaw π/2
    yaw1 = 2 * np.arctan2(p1["orientation"]["z"], p1["orientation"]["w"])
    assert yaw1 == pytest.approx(0.0, abs=1e-12)  # NED heading east → ENU yaw 0
    tf = [json.loads(m.data) for _, c, m in _messages(path) if c.topic == "/foxglove/tf"]
    ned = [t for t in tf if t["child_frame_id"] == "world_ned"]
    assert len(ned) == 1 and ned[0]["rotation"]["x"] == pytest.approx(np.sqrt(0.5))
    # Covariance: σ_N² = 4 along x_ned becomes the ENU y variance.
    _, c = fg.ned_to_enu(gt.pose, gt.covariance)
    assert c is not None and c[0, 1, 1] == 4.0 and c[0, 0, 0] == 1.0 and c[0, 2, 2] == 0.1


def test_ellipse_axes_are_two_sigma() -> None:
    cov = np.array([[9.0, 0.0], [0.0, 1.0]])
    pts = fg.ellipse_points(np.array([10.0, -5.0]), cov)
    r = pts - np.array([10.0, -5.0])
    assert np.max(np.abs(r[:, 0])) == pytest.approx(6.0) and np.max(np.abs(r[:, 1])) == pytest.approx(
        2.0, rel=1e-2
    )


def test_enu_session_is_written_unconverted(tmp_path: Path) -> None:
    session, _ = make_session("ENU")
    path = tmp_path / "enu.mcap"
    write_mcap(path, session, include_images=False, foxglove_encoding="json")
    first = next(
        json.loads(m.data) for _, c, m in _messages(path) if c.topic == "/foxglove/relocalize/ground_truth"
    )
    assert session.groundtruth is not None
    # Display positions are rounded to 2⁻¹⁰ m.
    assert first["pose"]["position"]["x"] == pytest.approx(session.groundtruth.pose[0, 0], abs=2.0**-11)
    back = read_mcap(path)
    assert back.world_frame == "ENU" and back.images == {}
    assert not any(c.topic.startswith("/camera/") for _, c, _ in _messages(path))


def test_jpeg_and_camera_selection(tmp_path: Path) -> None:
    session, frames = make_session()
    path = tmp_path / "jpeg.mcap"
    write_mcap(path, session, image_format="jpeg", cameras=[5])
    back = read_mcap(path)
    assert sorted(back.images) == [5]
    img = back.images[5].load(0)
    assert img.shape == frames[5][0].shape and img.dtype == np.uint8
    with pytest.raises(DataError, match="camera"):
        write_mcap(tmp_path / "x.mcap", session, cameras=[3])
    assert not (tmp_path / "x.mcap").exists()


def test_infinite_value_is_refused_and_nothing_is_left(tmp_path: Path) -> None:
    session, _ = make_session()
    gt = session.groundtruth
    assert gt is not None and gt.covariance is not None
    cov = gt.covariance.copy()
    cov[4, 0, 0] = np.inf
    bad = Session("s", "NED", session.odometry, groundtruth=PoseSeries(gt.utime, gt.pose, cov))
    with pytest.raises(DataError, match="infinite"):
        write_mcap(tmp_path / "inf.mcap", bad, include_images=False)
    assert list(tmp_path.iterdir()) == []


def test_empty_streams_and_kidnap_log(tmp_path: Path) -> None:
    session, _ = make_session()
    est, _ = make_results(session)
    empty = Session(
        "e",
        "NED",
        session.odometry,
        measurements=Measurements(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3))),
        events=Events.empty(),
    )
    path = tmp_path / "empty.mcap"
    write_mcap(path, empty, estimates=est, foxglove_encoding="json")
    back = read_mcap(path)
    assert back.events is not None and len(back.events) == 0
    assert back.measurements is not None and len(back.measurements) == 0
    assert back.groundtruth is None
    logs = [
        json.loads(m.data) for _, c, m in _messages(path) if c.topic == "/foxglove/log/relocalize/estimate"
    ]
    assert len(logs) == est.status.count("kidnap") > 0
    assert all(entry["level"] == 3 and "kidnap" in entry["message"] for entry in logs)


def test_requested_topic_with_the_wrong_schema(written: Written) -> None:
    from relocalize.errors import InputFormatError, MissingInputError

    path, _, _ = written
    with pytest.raises(
        InputFormatError, match=r"/relocalize/ground_truth has schema 'relocalize.PoseStamped'"
    ):
        read_mcap(path, odometry_topic="/relocalize/ground_truth")
    with pytest.raises(MissingInputError, match="/relocalize/nothing"):
        read_mcap(path, measurement_topic="/relocalize/nothing")
    with pytest.raises(
        InputFormatError, match=r"image topic /relocalize/events has schema 'relocalize.Event'"
    ):
        read_mcap(path, image_topics=["/relocalize/events"])
    s = read_mcap(path, odometry_topic="/relocalize/odometry/odometry_rel")
    assert list(s.odometry) == ["odometry_rel"]
