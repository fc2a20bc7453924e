"""Writing a session (and a replay's results) to MCAP: the project's own JSON streams plus Foxglove copies.

:func:`write_mcap` puts every stream of a :class:`~relocalize.types.Session` (and optionally a replay's
online estimates and smoothed trajectory) in the file twice:

- once in the project's own JSON schemas (``relocalize.*``, :mod:`relocalize.io.mcap_format`), which carry
  everything — int µs time, the pose, the full 3×3 covariance as 9 numbers, the odometry kind and step
  covariance, ``null`` for a missing heading — in the session's own world frame, so that
  :func:`~relocalize.io.mcap_read.read_mcap` gives back exactly what was written (floats go through JSON by
  ``repr``; PNG images are lossless);
- once in Foxglove's well-known schemas under ``/foxglove/...`` (protobuf by default, JSON as an option),
  converted to ENU for display (see :mod:`relocalize.io.foxglove`), with the REP-105 transform tree
  ``map → odom → base_link`` on ``/foxglove/tf``.

Images are the one exception: ``/camera/<k>`` is a ``foxglove.CompressedImage`` stream only, because it
already carries everything (time, PNG or JPEG bytes) and a second copy would double the file. The full
description of topics, schemas, frames and times is in docs/formats.md, "MCAP".
"""

from __future__ import annotations

import heapq
import json
import logging
import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.io import foxglove as fg
from relocalize.io.atomic import atomic_write
from relocalize.io.mcap_display import (
    DISPLAY_PERIOD_US,
    map_T_odom_at,
    odom_T_body_of,
    path_indices,
    path_rows,
    period_rows,
    to_display,
)
from relocalize.io.mcap_format import (
    BODY_FRAME,
    CAMERA_TOPIC_PREFIX,
    DISPLAY_FRAME,
    FORMAT_NAME,
    FORMAT_VERSION,
    FOXGLOVE_PREFIX,
    NED_FRAME,
    ODOM_FRAME,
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
    TOPIC_MEASUREMENT_MODES,
    TOPIC_MEASUREMENTS,
    TOPIC_ODOMETRY,
    TOPIC_SMOOTHED,
    TOPIC_TF,
)
from relocalize.progress import progress_bar
from relocalize.types import Estimates, Events, ImageStream, MeasurementModes, Odometry, PoseSeries, Session

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Chunk size before compression: mcap's default. Smaller chunks lose less to an interrupted write but
#: compress worse (zstd sees only one chunk at a time); at 256 KiB the demo's file was 25 % larger.
CHUNK_BYTES = 1 << 20
#: JPEG quality (OpenCV's scale, 0–100) of ``image_format="jpeg"``.
JPEG_QUALITY = 90


def _num(v: float) -> float | None:
    """A JSON number: NaN → null; infinities cannot be written (they would read back as something else)."""
    if v != v:
        return None
    if math.isinf(v):
        raise DataError(f"cannot write an infinite value ({v}) to MCAP JSON")
    return v


def _planar(p: Sequence[float]) -> dict[str, float | None]:
    return {"x": _num(p[0]), "y": _num(p[1]), "theta": _num(p[2])}


def _cov9(c: Sequence[Sequence[float]] | None) -> list[float | None] | None:
    if c is None:
        return None
    return [_num(v) for row in c for v in row]


def _dumps(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


Item = tuple[int, int, str, Mapping[str, Any]]  # (utime, stream rank, channel key, message)


def _rows(
    rank: int,
    key: str,
    utime: IntArray,
    make: Callable[[int], Mapping[str, Any]],
    skip: NDArray[np.bool_] | None = None,
) -> Iterator[Item]:
    for i, u in enumerate(utime.tolist()):
        if skip is None or not skip[i]:
            yield (u, rank, key, make(i))


def _path_rows(rank: int, key: str, utime: IntArray, disp: FloatArray, frame: str) -> Iterator[Item]:
    """Trajectory-so-far messages, one per PATH_PERIOD_US (at its last row) and one at the last row."""
    for i in path_rows(utime).tolist():
        yield (int(utime[i]), rank, key, fg.poses_in_frame(int(utime[i]), frame, disp[path_indices(i)]))


def _mask(n: int, rows: IntArray) -> NDArray[np.bool_]:
    out = np.zeros(n, dtype=bool)
    out[rows] = True
    return out


def _sanitize(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_") or "stream"


def odometry_topics(session: Session) -> dict[str, str]:
    """Topic of each odometry stream: the primary one on ``/relocalize/odometry``, the others on
    ``/relocalize/odometry/<name>``."""
    if not session.odometry:
        return {}
    primary = session.primary_odometry()
    out: dict[str, str] = {}
    for name, odo in session.odometry.items():
        out[name] = TOPIC_ODOMETRY if odo is primary else f"{TOPIC_ODOMETRY}/{_sanitize(name)}"
    if len(set(out.values())) != len(out):
        raise DataError(f"session {session.name}: odometry stream names {sorted(out)} collide as MCAP topics")
    return out


class _Channels:
    """Registers schemas and channels on first use, and encodes their messages: the project's schemas in
    JSON, Foxglove's in ``foxglove_encoding``."""

    def __init__(self, writer: Any, foxglove_encoding: fg.Encoding) -> None:
        self.writer = writer
        self.foxglove_encoding: fg.Encoding = foxglove_encoding
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.specs: dict[str, tuple[str, str, dict[str, str]]] = {}

    def declare(self, topic: str, schema: str, metadata: Mapping[str, str] | None = None) -> str:
        self.specs[topic] = (topic, schema, dict(metadata or {}))
        return topic

    def id(self, key: str) -> int:
        cid = self.channel_ids.get(key)
        if cid is None:
            topic, schema, metadata = self.specs[key]
            schema_encoding, message_encoding = ("jsonschema", "json")
            if schema.startswith("foxglove."):
                schema_encoding, message_encoding = fg.ENCODINGS[self.foxglove_encoding]
            sid = self.schema_ids.get(schema)
            if sid is None:
                text = (
                    fg.schema_bytes(schema, self.foxglove_encoding)
                    if schema.startswith("foxglove.")
                    else _project_schema(schema)
                )
                sid = self.writer.register_schema(name=schema, encoding=schema_encoding, data=text)
                self.schema_ids[schema] = sid
            cid = self.writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=sid, metadata=metadata
            )
            self.channel_ids[key] = cid
        return cid

    def encode(self, key: str, message: Mapping[str, Any]) -> bytes:
        """The payload of one message of channel ``key``."""
        schema = self.specs[key][1]
        if schema.startswith("foxglove."):
            return fg.encode(schema, dict(message), self.foxglove_encoding)
        return _dumps(message)


def _project_schema(name: str) -> bytes:
    return json.dumps(PROJECT_SCHEMAS[name], sort_keys=True).encode()


def _odometry_items(ch: _Channels, session: Session, rank: int) -> list[Iterator[Item]]:
    out: list[Iterator[Item]] = []
    for (name, odo), topic in zip(session.odometry.items(), odometry_topics(session).values(), strict=True):
        out += _one_odometry(ch, name, odo, topic, session.world_frame, rank)
    return out


def _one_odometry(
    ch: _Channels, name: str, odo: Odometry, topic: str, world_frame: str, rank: int
) -> list[Iterator[Item]]:
    meta = {"stream": name, "kind": odo.kind, "covariance_source": odo.covariance_source}
    key = ch.declare(topic, SCHEMA_ODOMETRY, meta)
    pose, utime = odo.pose.tolist(), odo.utime.tolist()
    cov = None if odo.step_covariance is None else odo.step_covariance.tolist()

    def make(i: int) -> dict[str, Any]:
        return {
            "utime": utime[i],
            "kind": odo.kind,
            "pose": _planar(pose[i]),
            "step_covariance": None if cov is None else _cov9(cov[i]),
        }

    disp, _ = to_display(odom_T_body_of(odo), None, world_frame)
    fkey = ch.declare(FOXGLOVE_PREFIX + topic, "foxglove.PoseInFrame")
    pkey = ch.declare(f"{FOXGLOVE_PREFIX}/path{topic}", "foxglove.PosesInFrame")
    return [
        _rows(rank, key, odo.utime, make),
        _rows(
            rank,
            fkey,
            odo.utime,
            lambda i: fg.pose_in_frame(utime[i], ODOM_FRAME, disp[i]),
            ~_mask(odo.utime.size, period_rows(odo.utime, DISPLAY_PERIOD_US)),
        ),
        _path_rows(rank, pkey, odo.utime, disp, ODOM_FRAME),
    ]


def _pose_items(
    ch: _Channels,
    topic: str,
    schema: str,
    utime: IntArray,
    pose: FloatArray,
    cov: FloatArray | None,
    world_frame: str,
    rank: int,
    extra: Callable[[int], dict[str, Any]] | None = None,
    ellipses: tuple[float, float, float, float] | None = None,
    display_period_us: int | None = None,
) -> list[Iterator[Item]]:
    """Own-schema rows plus PoseInFrame (one per ``display_period_us`` when given, else every row), path
    and (optionally) covariance ellipses of one pose stream."""
    key = ch.declare(topic, schema)
    p, c, u = pose.tolist(), None if cov is None else cov.tolist(), utime.tolist()

    def make(i: int) -> dict[str, Any]:
        row: dict[str, Any] = {
            "utime": u[i],
            "pose": _planar(p[i]),
            "covariance": None if c is None else _cov9(c[i]),
        }
        if extra is not None:
            row.update(extra(i))
        return row

    out = [_rows(rank, key, utime, make)]
    valid = np.all(np.isfinite(pose[:, :2]), axis=1)
    disp, dcov = to_display(pose, cov, world_frame)
    fkey = ch.declare(FOXGLOVE_PREFIX + topic, "foxglove.PoseInFrame")
    shown = valid.copy()
    if display_period_us is not None:
        shown[valid] = _mask(int(valid.sum()), period_rows(utime[valid], display_period_us))
    out.append(_rows(rank, fkey, utime, lambda i: fg.pose_in_frame(u[i], DISPLAY_FRAME, disp[i]), ~shown))
    if schema != SCHEMA_MEASUREMENT:
        pkey = ch.declare(f"{FOXGLOVE_PREFIX}/path{topic}", "foxglove.PosesInFrame")
        out.append(_path_rows(rank, pkey, utime[valid], disp[valid], DISPLAY_FRAME))
    if ellipses is not None and dcov is not None:
        ckey = ch.declare(f"{FOXGLOVE_PREFIX}/covariance{topic}", "foxglove.SceneUpdate")
        ok = valid & np.all(np.isfinite(dcov[:, :2, :2]), axis=(1, 2))
        entity_id = topic.rsplit("/", 1)[-1]
        out.append(
            _rows(
                rank,
                ckey,
                utime,
                lambda i: fg.scene_update(
                    [fg.covariance_entity(u[i], DISPLAY_FRAME, entity_id, disp[i], dcov[i], ellipses)]
                ),
                ~ok,
            )
        )
    return out


def _event_items(ch: _Channels, events: Events, world_frame: str, rank: int) -> list[Iterator[Item]]:
    key = ch.declare(TOPIC_EVENTS, SCHEMA_EVENT)
    u, k, a, b = events.utime.tolist(), events.kind, events.pose_from.tolist(), events.pose_to.tolist()
    out = [
        _rows(
            rank,
            key,
            events.utime,
            lambda i: {"utime": u[i], "kind": k[i], "pose_from": _planar(a[i]), "pose_to": _planar(b[i])},
        )
    ]
    da, _ = to_display(events.pose_from, None, world_frame)
    db, _ = to_display(events.pose_to, None, world_frame)
    skey = ch.declare(f"{FOXGLOVE_PREFIX}{TOPIC_EVENTS}", "foxglove.SceneUpdate")
    out.append(
        _rows(
            rank,
            skey,
            events.utime,
            lambda i: fg.scene_update(
                [fg.segment_entity(u[i], DISPLAY_FRAME, f"event_{i}", da[i], db[i], k[i])]
            ),
        )
    )
    lkey = ch.declare(f"{FOXGLOVE_PREFIX}/log{TOPIC_EVENTS}", "foxglove.Log")
    out.append(
        _rows(
            rank,
            lkey,
            events.utime,
            lambda i: fg.log_message(
                u[i],
                f"{k[i]}: ({a[i][0]:.2f}, {a[i][1]:.2f}, {a[i][2]:.3f}) -> ({b[i][0]:.2f}, {b[i][1]:.2f}, "
                f"{b[i][2]:.3f}) [{world_frame}]",
                "relocalize.events",
                level=3,
            ),
        )
    )
    return out


def encode_image(image: NDArray[np.uint8], image_format: str) -> bytes:
    """PNG or JPEG bytes of an upright RGB (H, W, 3) uint8 frame (stored as a viewer shows it)."""
    import cv2

    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise DataError(f"image must be an (H, W, 3) uint8 RGB array, got {arr.dtype} {arr.shape}")
    bgr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    if image_format == "png":
        ok, buf = cv2.imencode(".png", bgr)
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise DataError(f"OpenCV could not encode a {arr.shape} frame as {image_format}")
    return bytes(buf.tobytes())


def _image_items(ch: _Channels, stream: ImageStream, image_format: str, rank: int) -> Iterator[Item]:
    key = ch.declare(
        f"{CAMERA_TOPIC_PREFIX}{stream.camera}",
        "foxglove.CompressedImage",
        {"camera": str(stream.camera), "source": stream.source},
    )
    for i, u in enumerate(stream.utime.tolist()):
        try:
            data = encode_image(stream.load(i), image_format)
        except DataError as e:
            raise DataError(f"camera {stream.camera}, frame {i} (utime {u}): {e}") from None
        yield (u, rank, key, fg.compressed_image(u, f"camera_{stream.camera}", data, image_format))


def _tf_items(
    ch: _Channels, session: Session, estimates: Estimates | None, t0: int, rank: int
) -> list[Iterator[Item]]:
    """The REP-105 tree ``map → odom → base_link`` (and ``map → world_ned`` for an NED session).

    ``odom → base_link`` is the primary odometry stream, one row per DISPLAY_PERIOD_US (as its
    PoseInFrame copy); ``map → odom`` is map_T_body ∘ odom_T_body⁻¹ at every time of the estimate (or,
    without one, of the ground truth), odom_T_body interpolated there from the published rows as a viewer
    does (linear position, shortest-arc heading), so that in the viewer map → odom → base_link is the
    estimate at its times and the odometry, the estimate and the truth overlay. Times outside the
    odometry's coverage get no ``map → odom``; when no time is left (no track, no odometry),
    ``map → odom`` is a static identity at the first time. All in the display frame (ENU).
    """
    key = ch.declare(TOPIC_TF, "foxglove.FrameTransform")
    out: list[Iterator[Item]] = []
    if session.world_frame == "NED":
        ned = fg.frame_transform(t0, DISPLAY_FRAME, NED_FRAME, (0.0, 0.0, 0.0), fg.ENU_T_NED_QUATERNION)
        out.append(iter([(t0, rank, key, ned)]))
    odo = session.primary_odometry() if session.odometry else None
    utime, map_T_odom = np.zeros(0, np.int64), np.zeros((0, 3))
    if odo is not None and len(odo):
        rows = period_rows(odo.utime, DISPLAY_PERIOD_US)
        odom_T_body, _ = to_display(odom_T_body_of(odo)[rows], None, session.world_frame)
        out.append(_transform_rows(key, odo.utime[rows], ODOM_FRAME, BODY_FRAME, odom_T_body, rank))
        track = estimates.as_series() if estimates is not None else session.groundtruth
        if track is not None and len(track):
            utime, map_T_odom = map_T_odom_at(track, odo.utime[rows], odom_T_body, session.world_frame)
    if utime.size:
        out.append(_transform_rows(key, utime, DISPLAY_FRAME, ODOM_FRAME, map_T_odom, rank))
    else:
        identity = fg.frame_transform(t0, DISPLAY_FRAME, ODOM_FRAME, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        out.append(iter([(t0, rank, key, identity)]))
    return out


def _transform_rows(
    key: str, utime: IntArray, parent: str, child: str, parent_T_child: FloatArray, rank: int
) -> Iterator[Item]:
    """One foxglove.FrameTransform per row of planar transforms (N, 3) at ``utime`` (N,)."""
    u, p = utime.tolist(), parent_T_child.tolist()

    def make(i: int) -> dict[str, Any]:
        x, y, theta = p[i]
        half = 0.5 * theta
        return fg.frame_transform(
            u[i], parent, child, (x, y, 0.0), (0.0, 0.0, math.sin(half), math.cos(half))
        )

    return _rows(rank, key, utime, make)


def _first_utime(session: Session, estimates: Estimates | None, smoothed: PoseSeries | None) -> int:
    firsts = [o.utime[0] for o in session.odometry.values() if len(o)]
    for s in (session.groundtruth, session.measurements, estimates, smoothed):
        if s is not None and len(s):
            firsts.append(s.utime[0])
    if session.events is not None and len(session.events):
        firsts.append(session.events.utime[0])
    firsts += [im.utime[0] for im in session.images.values() if len(im)]
    t0 = int(min(firsts)) if firsts else 0
    if t0 < 0:
        raise DataError(
            f"session {session.name}: utime {t0} < 0 cannot be an MCAP time (unsigned nanoseconds)"
        )
    return t0


def _session_metadata(session: Session) -> dict[str, str]:
    odometry = {
        name: {
            "topic": topic,
            "kind": session.odometry[name].kind,
            "covariance_source": session.odometry[name].covariance_source,
        }
        for name, topic in odometry_topics(session).items()
    }
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": session.name,
        "world_frame": session.world_frame,
        "display_frame": f"{DISPLAY_FRAME} (ENU)",
        "display_conversion": "NED->ENU: (E,N,U)=(y,x,-z), yaw_enu=pi/2-yaw_ned"
        if session.world_frame == "NED"
        else "none (the world frame is ENU)",
        "odometry": json.dumps(odometry, sort_keys=True),
        "notes": json.dumps(list(session.notes)),
        "empty_streams": json.dumps(
            [
                k
                for k, v in (
                    ("groundtruth", session.groundtruth),
                    ("measurements", session.measurements),
                    ("events", session.events),
                )
                if v is not None and len(v) == 0
            ]
        ),
    }


def write_mcap(
    path: str | Path,
    session: Session,
    *,
    estimates: Estimates | None = None,
    smoothed: PoseSeries | None = None,
    image_format: Literal["png", "jpeg"] = "png",
    include_images: bool = True,
    cameras: Iterable[int] | None = None,
    foxglove_encoding: fg.Encoding = "protobuf",
    progress: bool | None = False,
) -> None:
    """Write a session (and optionally a replay's results) to an MCAP file, atomically.

    Every stream goes once in the project's JSON schema (exact, in the session's world frame) and once in
    Foxglove's schemas under ``/foxglove/...`` (ENU). Messages are merged in time order; log_time =
    publish_time = utime·1000 ns; chunks of 1 MiB (zstd), so an interrupted write loses little (the
    temporary file it leaves is salvageable by :func:`~relocalize.io.mcap_read.read_mcap`).

    Args:
        path: the file to write (replaced only once complete).
        session: streams to write; its name, world frame, odometry covariance sources and notes go to
            the ``relocalize.session`` metadata record.
        estimates: online estimates, written to ``/relocalize/estimate``.
        smoothed: the smoothed trajectory, written to ``/relocalize/estimate_smoothed``.
        image_format: ``png`` (lossless) or ``jpeg`` for ``/camera/<k>``.
        include_images: whether to write camera frames at all.
        cameras: camera indices to write (None = all of ``session.images``).
        foxglove_encoding: ``protobuf`` (compact; the ``foxglove_schemas_protobuf`` schemas) or ``json``
            (JSON Schema) for the Foxglove channels (``/foxglove/...``, ``/camera/<k>``); the project's own
            channels are JSON either way.
        progress: show progress on stderr (relocalize.progress; None: as the command line's scope says).

    Raises:
        DataError: a utime below 0, an infinite value, or an image that is not (H, W, 3) uint8.
    """
    from mcap.writer import CompressionType, Writer

    if image_format not in ("png", "jpeg"):
        raise DataError(f"image_format must be 'png' or 'jpeg', got {image_format!r}")
    if foxglove_encoding not in fg.ENCODINGS:
        raise DataError(f"foxglove_encoding must be 'protobuf' or 'json', got {foxglove_encoding!r}")
    t0 = _first_utime(session, estimates, smoothed)
    wf = session.world_frame
    with atomic_write(path, "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"relocalize {FORMAT_NAME} {FORMAT_VERSION}")
        writer.add_metadata(SESSION_METADATA, _session_metadata(session))
        ch = _Channels(writer, foxglove_encoding)
        streams = _odometry_items(ch, session, 0)
        total = sum(len(o) * 2 for o in session.odometry.values())
        gt = session.groundtruth
        if gt is not None:
            streams += _pose_items(
                ch,
                TOPIC_GROUND_TRUTH,
                SCHEMA_POSE,
                gt.utime,
                gt.pose,
                gt.covariance,
                wf,
                1,
                display_period_us=DISPLAY_PERIOD_US,
            )
            total += 2 * len(gt)
        if session.groundtruth_node_utimes is not None:
            streams.append(_node_items(ch, session, 1))
        m = session.measurements
        if m is not None:
            streams += _pose_items(
                ch,
                TOPIC_MEASUREMENTS,
                SCHEMA_MEASUREMENT,
                m.utime,
                m.pose,
                m.covariance,
                wf,
                2,
                extra=None if m.modes is None else _modes_json(m.modes),
                ellipses=(0.2, 0.6, 1.0, 1.0),
            )
            total += 3 * len(m)
            if m.modes is not None:
                streams.append(_mode_items(ch, m.utime, m.modes, wf, 2))
                total += len(m)
        if estimates is not None:
            status = estimates.status
            streams += _pose_items(
                ch,
                TOPIC_ESTIMATE,
                SCHEMA_ESTIMATE,
                estimates.utime,
                estimates.pose,
                estimates.covariance,
                wf,
                3,
                extra=lambda i: {"status": status[i]},
                ellipses=(1.0, 0.6, 0.1, 1.0),
            )
            total += 3 * len(estimates)
            streams.append(_kidnap_items(ch, estimates, 3))
        if smoothed is not None:
            streams += _pose_items(
                ch, TOPIC_SMOOTHED, SCHEMA_POSE, smoothed.utime, smoothed.pose, smoothed.covariance, wf, 3
            )
            total += 2 * len(smoothed)
        if session.events is not None and len(session.events):
            streams += _event_items(ch, session.events, wf, 4)
        streams += _tf_items(ch, session, estimates, t0, 5)
        if include_images:
            wanted = set(session.images) if cameras is None else set(cameras)
            missing = sorted(wanted - set(session.images))
            if missing:
                raise DataError(
                    f"session {session.name}: no images of camera(s) {missing}; have {sorted(session.images)}"
                )
            for k in sorted(wanted):
                streams.append(_image_items(ch, session.images[k], image_format, 6))
                total += len(session.images[k])
        _write_merged(writer, ch, streams, total, progress)
        writer.finish()
    logger.info("wrote %s (%d channels)", path, len(ch.channel_ids))


def _modes_json(modes: MeasurementModes) -> Callable[[int], dict[str, Any]]:
    """The ``modes`` field of measurement i's own-schema message (exact, world frame)."""
    w, p, c = modes.weight.tolist(), modes.pose.tolist(), modes.covariance.tolist()

    def field(i: int) -> dict[str, Any]:
        rows = range(*modes.of(i).indices(len(modes)))
        return {"modes": [{"weight": w[j], "pose": _planar(p[j]), "covariance": _cov9(c[j])} for j in rows]}

    return field


def _mode_items(
    ch: _Channels, utime: IntArray, modes: MeasurementModes, world_frame: str, rank: int
) -> Iterator[Item]:
    """One foxglove.SceneUpdate per measurement drawing its modes (display frame), alpha by weight."""
    key = ch.declare(FOXGLOVE_PREFIX + TOPIC_MEASUREMENT_MODES, "foxglove.SceneUpdate")
    disp, dcov = to_display(modes.pose, modes.covariance, world_frame)
    if dcov is None:
        raise DataError("measurement modes without covariances")
    u = utime.tolist()

    def make(i: int) -> dict[str, Any]:
        s = modes.of(i)
        return fg.modes_update(u[i], DISPLAY_FRAME, disp[s], dcov[s], modes.weight[s], (0.8, 0.2, 0.9))

    return _rows(rank, key, utime, make)


def _kidnap_items(ch: _Channels, estimates: Estimates, rank: int) -> Iterator[Item]:
    """A foxglove.Log warning at every frame whose measurement was declared a kidnap."""
    key = ch.declare(f"{FOXGLOVE_PREFIX}/log{TOPIC_ESTIMATE}", "foxglove.Log")
    u = estimates.utime.tolist()
    not_kidnap = np.array([st != "kidnap" for st in estimates.status], dtype=bool)
    return _rows(
        rank,
        key,
        estimates.utime,
        lambda i: fg.log_message(u[i], f"kidnap declared at utime {u[i]}", "relocalize.backend", level=3),
        not_kidnap,
    )


def _node_items(ch: _Channels, session: Session, rank: int) -> Iterator[Item]:
    key = ch.declare(TOPIC_GROUND_TRUTH_NODES, SCHEMA_NODE)
    nodes = session.groundtruth_node_utimes
    assert nodes is not None  # checked by the caller
    cov = session.groundtruth_node_covariance
    c = None if cov is None else cov.tolist()
    u = nodes.tolist()
    return _rows(
        rank, key, nodes, lambda i: {"utime": u[i], "covariance": None if c is None else _cov9(c[i])}
    )


def _write_merged(
    writer: Any, ch: _Channels, streams: list[Iterator[Item]], total: int, progress: bool | None
) -> None:
    bar = progress_bar(total=total, unit="msg", desc="mcap", enabled=progress)
    sequence: dict[int, int] = {}
    for utime, _rank, key, message in heapq.merge(*streams, key=lambda it: (it[0], it[1])):
        if utime < 0:
            raise DataError(f"{ch.specs[key][0]}: utime {utime} < 0 cannot be an MCAP time")
        cid = ch.id(key)
        data = ch.encode(key, message)
        seq = sequence.get(cid, 0)
        sequence[cid] = seq + 1
        writer.add_message(cid, log_time=utime * 1000, data=data, publish_time=utime * 1000, sequence=seq)
        bar.update(1)
    bar.close()
