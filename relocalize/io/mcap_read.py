"""Reading an MCAP file into a :class:`~relocalize.types.Session`: the project's own JSON streams exactly,
and any other log as ROS 2 (CDR).

:func:`read_mcap` scans the file once (:mod:`relocalize.io.mcap_scan`: a truncated or damaged file still
yields every complete chunk, with a warning and a note saying how much was recovered), then reads the
streams :func:`~relocalize.io.mcap_write.write_mcap` wrote (in the schemas of
:mod:`relocalize.io.mcap_format`) or hands the scan to the ROS 2 reader (:mod:`relocalize.io.ros2`).
:func:`read_mcap_results` gives back a replay's estimates. The full description of topics, schemas,
frames and times is in docs/formats.md, "MCAP".
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError, InputFormatError
from relocalize.io import foxglove as fg
from relocalize.io.mcap_format import (
    FORMAT_NAME,
    PROJECT_SCHEMAS,
    SCHEMA_ESTIMATE,
    SCHEMA_EVENT,
    SCHEMA_MEASUREMENT,
    SCHEMA_NODE,
    SCHEMA_ODOMETRY,
    SCHEMA_POSE,
    SESSION_METADATA,
    TOPIC_ESTIMATE,
    TOPIC_EVENTS,
    TOPIC_GROUND_TRUTH,
    TOPIC_GROUND_TRUTH_NODES,
    TOPIC_MEASUREMENTS,
    TOPIC_SMOOTHED,
)
from relocalize.io.mcap_scan import (
    McapReadConfig,
    McapScan,
    check_damage,
    decode_image,
    require_topics,
    scan_mcap,
)
from relocalize.io.ros2 import read_ros2_session
from relocalize.types import (
    Estimates,
    Events,
    ImageStream,
    MeasurementModes,
    Measurements,
    Odometry,
    PoseSeries,
    Session,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _decode_json(scan: McapScan, channel_id: int, required: Sequence[str]) -> list[dict[str, Any]]:
    """Every JSON message of a channel, each checked for the required keys."""
    topic = scan.channels[channel_id].topic
    d = scan.data[channel_id]
    rows: list[dict[str, Any]] = []
    for i in range(len(d.log_time)):
        try:
            row = json.loads(scan.payload(channel_id, i))
        except (ValueError, UnicodeDecodeError) as e:
            raise InputFormatError(scan.path, f"{topic}: message is not valid JSON ({e})", record=i) from None
        if not isinstance(row, dict) or any(k not in row for k in required):
            raise InputFormatError(
                scan.path,
                f"{topic}: expected a JSON object with keys {list(required)}, got {str(row)[:120]}",
                record=i,
            )
        rows.append(row)
    return rows


def _floats(scan: McapScan, topic: str, values: list[Any], shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InputFormatError(scan.path, f"{topic}: non-numeric values ({e})") from None
    if arr.shape != shape:
        raise InputFormatError(scan.path, f"{topic}: expected values of shape {shape}, got {arr.shape}")
    return arr


def _utimes(scan: McapScan, topic: str, rows: list[dict[str, Any]]) -> IntArray:
    bad = next(
        (i for i, r in enumerate(rows) if not isinstance(r["utime"], int) or isinstance(r["utime"], bool)),
        None,
    )
    if bad is not None:
        raise InputFormatError(
            scan.path, f"{topic}: utime must be an integer, got {rows[bad]['utime']!r}", record=bad
        )
    return np.array([r["utime"] for r in rows], dtype=np.int64)


def _poses(scan: McapScan, topic: str, rows: list[dict[str, Any]], key: str = "pose") -> FloatArray:
    try:
        values = [[r[key]["x"], r[key]["y"], r[key]["theta"]] for r in rows]
    except (KeyError, TypeError) as e:
        raise InputFormatError(
            scan.path, f"{topic}: {key} must be an object with x, y, theta ({e!r})"
        ) from None
    return _floats(scan, topic, values, (len(rows), 3))


def _covs(scan: McapScan, topic: str, rows: list[dict[str, Any]], key: str) -> FloatArray | None:
    values = [r[key] for r in rows]
    if all(v is None for v in values):
        return None
    if any(v is None for v in values):
        i = next(i for i, v in enumerate(values) if v is None)
        raise InputFormatError(scan.path, f"{topic}: {key} is null in some rows only", record=i)
    return _floats(scan, topic, values, (len(rows), 9)).reshape(-1, 3, 3)


def _data_error(scan: McapScan, topic: str, e: DataError) -> InputFormatError:
    return InputFormatError(scan.path, f"{topic}: {e}")


def _project_channel(scan: McapScan, topic: str) -> int | None:
    ids = scan.topics().get(topic)
    return ids[0] if ids else None


def _read_project_odometry(scan: McapScan, only: str | None) -> dict[str, Odometry]:
    out: dict[str, Odometry] = {}
    for topic, ids in sorted(scan.topics().items()):
        cid = ids[0]
        if scan.schema_name(cid) != SCHEMA_ODOMETRY or (only is not None and topic != only):
            continue
        meta = dict(scan.channels[cid].metadata)
        rows = _decode_json(scan, cid, PROJECT_SCHEMAS[SCHEMA_ODOMETRY]["required"])
        kinds = {r["kind"] for r in rows}
        kind = meta.get("kind") or (kinds.pop() if len(kinds) == 1 else "")
        name = meta.get("stream") or topic.rsplit("/", 1)[-1]
        try:
            out[name] = Odometry(
                _utimes(scan, topic, rows),
                _poses(scan, topic, rows),
                kind,  # type: ignore[arg-type]
                step_covariance=_covs(scan, topic, rows, "step_covariance"),
                covariance_source=meta.get("covariance_source", "missing"),
                name=name,
            )
        except DataError as e:
            raise _data_error(scan, topic, e) from None
    return out


def _read_project_series(scan: McapScan, topic: str, name: str) -> PoseSeries | None:
    cid = _project_channel(scan, topic)
    if cid is None:
        return None
    rows = _decode_json(scan, cid, PROJECT_SCHEMAS[SCHEMA_POSE]["required"])
    try:
        return PoseSeries(
            _utimes(scan, topic, rows),
            _poses(scan, topic, rows),
            _covs(scan, topic, rows, "covariance"),
            name=name,
        )
    except DataError as e:
        raise _data_error(scan, topic, e) from None


def _read_project_measurements(scan: McapScan, topic: str) -> Measurements | None:
    cid = _project_channel(scan, topic)
    if cid is None:
        return None
    rows = _decode_json(scan, cid, PROJECT_SCHEMAS[SCHEMA_MEASUREMENT]["required"])
    cov = _covs(scan, topic, rows, "covariance")
    n = len(rows)
    try:
        return Measurements(
            _utimes(scan, topic, rows),
            _poses(scan, topic, rows),
            cov if cov is not None else np.full((n, 3, 3), np.nan),
            name="measurements",
            modes=_read_modes(scan, topic, rows),
        )
    except DataError as e:
        raise _data_error(scan, topic, e) from None


def _read_modes(scan: McapScan, topic: str, rows: list[dict[str, Any]]) -> MeasurementModes | None:
    """The measurements' modes from the messages' ``modes`` lists; None when no message has one."""
    has = ["modes" in r for r in rows]
    if not any(has):
        return None
    if not all(has):
        raise InputFormatError(scan.path, f"{topic}: modes is missing in some messages only",
                               record=has.index(False))  # fmt: skip
    bad = next((i for i, r in enumerate(rows) if not isinstance(r["modes"], list)), None)
    if bad is not None:
        raise InputFormatError(scan.path, f"{topic}: modes must be a list", record=bad)
    owner = [i for i, r in enumerate(rows) for _ in r["modes"]]
    modes = [m for r in rows for m in r["modes"]]
    bad = next((owner[j] for j, m in enumerate(modes) if not (isinstance(m, dict) and "weight" in m)), None)
    if bad is not None:
        raise InputFormatError(scan.path, f"{topic}: a mode must be an object with weight, pose, covariance",
                               record=bad)  # fmt: skip
    cov = _covs(scan, topic, modes, "covariance") if modes else np.zeros((0, 3, 3))
    if cov is None:
        raise InputFormatError(scan.path, f"{topic}: the modes have no covariance")
    index = [k for r in rows for k in range(len(r["modes"]))]
    weight = _floats(scan, topic, [m["weight"] for m in modes], (len(modes),))
    pose = _poses(scan, topic, modes) if modes else np.zeros((0, 3))
    return MeasurementModes(np.array(owner, dtype=np.int64), np.array(index, dtype=np.int64), weight, pose,
                            cov, name=f"{topic} modes")  # fmt: skip


def _read_project_events(scan: McapScan) -> Events | None:
    cid = _project_channel(scan, TOPIC_EVENTS)
    if cid is None:
        return None
    rows = _decode_json(scan, cid, PROJECT_SCHEMAS[SCHEMA_EVENT]["required"])
    try:
        return Events(
            _utimes(scan, TOPIC_EVENTS, rows),
            tuple(str(r["kind"]) for r in rows),
            _poses(scan, TOPIC_EVENTS, rows, "pose_from"),
            _poses(scan, TOPIC_EVENTS, rows, "pose_to"),
        )
    except DataError as e:
        raise _data_error(scan, TOPIC_EVENTS, e) from None


def _read_project_nodes(scan: McapScan) -> tuple[IntArray | None, FloatArray | None]:
    cid = _project_channel(scan, TOPIC_GROUND_TRUTH_NODES)
    if cid is None:
        return None, None
    rows = _decode_json(scan, cid, PROJECT_SCHEMAS[SCHEMA_NODE]["required"])
    return _utimes(scan, TOPIC_GROUND_TRUTH_NODES, rows), _covs(
        scan, TOPIC_GROUND_TRUTH_NODES, rows, "covariance"
    )


def read_mcap_results(path: str | Path) -> tuple[Estimates | None, PoseSeries | None]:
    """The online estimates and smoothed trajectory a replay wrote with
    :func:`~relocalize.io.mcap_write.write_mcap`.

    Returns:
        (estimates or None, smoothed or None), in the session's world frame, covariance in world axes.
    """
    scan = scan_mcap(path)
    check_damage(scan, McapReadConfig())
    smoothed = _read_project_series(scan, TOPIC_SMOOTHED, "smoothed")
    cid = _project_channel(scan, TOPIC_ESTIMATE)
    if cid is None:
        return None, smoothed
    rows = _decode_json(scan, cid, PROJECT_SCHEMAS[SCHEMA_ESTIMATE]["required"])
    cov = _covs(scan, TOPIC_ESTIMATE, rows, "covariance")
    n = len(rows)
    try:
        est = Estimates(
            _utimes(scan, TOPIC_ESTIMATE, rows),
            _poses(scan, TOPIC_ESTIMATE, rows),
            cov if cov is not None else np.full((n, 3, 3), np.nan),
            tuple(str(r["status"]) for r in rows),
        )
    except DataError as e:
        raise _data_error(scan, TOPIC_ESTIMATE, e) from None
    return est, smoothed


def _image_loader(scan: McapScan, channel_id: int, keep: IntArray) -> Callable[[int], NDArray[np.uint8]]:
    topic = scan.channels[channel_id].topic

    def load(i: int) -> NDArray[np.uint8]:
        j = int(keep[i])
        raw = scan.payload(channel_id, j)
        try:
            data = fg.compressed_image_data(raw, scan.channels[channel_id].message_encoding)
        except ValueError as e:
            raise InputFormatError(scan.path, f"{topic}: {e}", record=j) from None
        return decode_image(data, f"{scan.path}, {topic}, record {j}")

    return load


def _foxglove_images(
    scan: McapScan, topics: Sequence[str] | None, notes: list[str]
) -> dict[int, ImageStream]:
    """foxglove.CompressedImage topics as image streams (time = the message's timestamp field)."""
    out: dict[int, ImageStream] = {}
    names = scan.topic_schemas()
    chosen = (
        [t for t, s in names.items() if s == "foxglove.CompressedImage"] if topics is None else list(topics)
    )
    for n, topic in enumerate(chosen):
        cid = scan.topics()[topic][0]
        if scan.schema_name(cid) != "foxglove.CompressedImage":
            raise InputFormatError(
                scan.path,
                f"image topic {topic} has schema {scan.schema_name(cid)!r}, not foxglove.CompressedImage",
            )
        meta = dict(scan.channels[cid].metadata)
        m = re.fullmatch(r"/camera/(\d+)", topic)
        camera = int(meta["camera"]) if meta.get("camera", "").isdigit() else int(m.group(1)) if m else n
        if camera in out:
            raise InputFormatError(scan.path, f"{topic}: camera {camera} appears on two topics")
        utime = np.array(scan.data[cid].log_time, dtype=np.int64) // 1000
        keep = np.arange(utime.size)
        if utime.size > 1 and np.any(np.diff(utime) <= 0):
            order = np.argsort(utime, kind="stable")
            keep = order[np.concatenate([[True], np.diff(utime[order]) > 0])]
            notes.append(f"{topic}: {utime.size - keep.size} frame(s) with a repeated time dropped")
            utime = utime[keep]
        out[camera] = ImageStream(
            utime, camera, _image_loader(scan, cid, keep), source=f"{scan.path}:{topic}"
        )
    return out


def _read_project_session(
    scan: McapScan,
    odometry_topic: str | None,
    measurement_topic: str | None,
    groundtruth_topic: str | None,
    image_topics: Sequence[str] | None,
    notes: list[str],
) -> Session:
    meta = scan.metadata.get(SESSION_METADATA, {})
    try:
        stored_notes = [str(n) for n in json.loads(meta.get("notes", "[]"))]
    except ValueError:
        raise InputFormatError(scan.path, f"metadata {SESSION_METADATA}: notes are not a JSON list") from None
    world = meta.get("world_frame", "")
    if world not in ("NED", "ENU"):
        raise InputFormatError(
            scan.path,
            f"metadata {SESSION_METADATA}: world_frame must be NED or ENU, got {world!r} "
            "(the metadata record is missing or damaged)",
        )
    for topic, schema in (
        (odometry_topic, SCHEMA_ODOMETRY),
        (measurement_topic, SCHEMA_MEASUREMENT),
        (groundtruth_topic, SCHEMA_POSE),
    ):
        found = scan.schema_name(scan.topics()[topic][0]) if topic is not None else schema
        if found != schema:
            raise InputFormatError(scan.path, f"topic {topic} has schema {found!r}; expected {schema}")
    odometry = _read_project_odometry(scan, odometry_topic)
    nodes, node_cov = _read_project_nodes(scan)
    try:
        empty = {str(k) for k in json.loads(meta.get("empty_streams", "[]"))}
    except (ValueError, TypeError):
        raise InputFormatError(
            scan.path, f"metadata {SESSION_METADATA}: empty_streams is not a JSON list"
        ) from None
    groundtruth = _read_project_series(scan, groundtruth_topic or TOPIC_GROUND_TRUTH, "groundtruth")
    if groundtruth is None and "groundtruth" in empty:
        groundtruth = PoseSeries(np.zeros(0, np.int64), np.zeros((0, 3)), name="groundtruth")
    measurements = _read_project_measurements(scan, measurement_topic or TOPIC_MEASUREMENTS)
    if measurements is None and "measurements" in empty:
        measurements = Measurements(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3)))
    events = _read_project_events(scan)
    if events is None and "events" in empty:
        events = Events.empty()
    return Session(
        name=meta.get("name", scan.path.stem),
        world_frame=world,  # type: ignore[arg-type]
        odometry=odometry,
        groundtruth=groundtruth,
        groundtruth_node_utimes=nodes,
        groundtruth_node_covariance=node_cov,
        measurements=measurements,
        events=events,
        images=_foxglove_images(scan, image_topics, notes),
        notes=(*stored_notes, *notes),
    )


def is_project_file(scan: McapScan) -> bool:
    """Whether the file was written by :func:`~relocalize.io.mcap_write.write_mcap` (its session metadata or
    own schemas)."""
    if scan.metadata.get(SESSION_METADATA, {}).get("format") == FORMAT_NAME:
        return True
    return any(s.startswith("relocalize.") for s in scan.topic_schemas().values())


def read_mcap(
    path: str | Path,
    *,
    odometry_topic: str | None = None,
    measurement_topic: str | None = None,
    groundtruth_topic: str | None = None,
    image_topics: Sequence[str] | None = None,
    config: McapReadConfig = McapReadConfig(),  # noqa: B008 - a frozen dataclass
) -> Session:
    """Read an MCAP file: one written by :func:`~relocalize.io.mcap_write.write_mcap` (exactly) or a ROS 2
    log (CDR).

    Args:
        path: the .mcap file.
        odometry_topic: the odometry topic (default: every project odometry topic; for ROS 2 the only
            nav_msgs/msg/Odometry topic).
        measurement_topic: the measurement topic (default ``/relocalize/measurements``; for ROS 2 the only
            geometry_msgs/msg/PoseWithCovarianceStamped topic, if any).
        groundtruth_topic: the ground-truth topic (default ``/relocalize/ground_truth``; for ROS 2 none
            unless given: a nav_msgs/msg/Odometry, PoseStamped, PoseWithCovarianceStamped or TFMessage topic).
        image_topics: image topics (default all; camera k = the ``/camera/<k>`` number or the position in
            this list).
        config: reading policies (:class:`McapReadConfig`).

    Returns:
        The session, in the log's world frame (the stored one for project files, ENU for ROS 2), with
        notes on everything skipped or decided by policy.

    Raises:
        MissingInputError: the file or a requested topic is absent.
        InputFormatError: not an MCAP file, damaged beyond salvage (or ``damaged_file="error"``), a
            message that does not decode, a topic whose schema is not one this reader understands.
    """
    scan = scan_mcap(path)
    notes = check_damage(scan, config)
    require_topics(scan, [odometry_topic, measurement_topic, groundtruth_topic, *(image_topics or [])])
    if is_project_file(scan):
        return _read_project_session(
            scan, odometry_topic, measurement_topic, groundtruth_topic, image_topics, notes
        )
    return read_ros2_session(
        scan,
        odometry_topic=odometry_topic,
        measurement_topic=measurement_topic,
        groundtruth_topic=groundtruth_topic,
        image_topics=image_topics,
        config=config,
        notes=notes,
    )
