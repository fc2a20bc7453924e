"""ROS 2 logs in MCAP (CDR, profile ros2) read into a :class:`~relocalize.types.Session`.

Messages are decoded with mcap-ros2-support. What is read:

- ``nav_msgs/msg/Odometry`` → absolute odometry (``odom_T_body`` in the message's ``header.frame_id``).
  Its 6×6 pose covariance (row-major, order x, y, z, rot x, rot y, rot z) is reduced to the planar
  (x, y, yaw) block. When every one is all zero (Nav2's ``/odom``), ``step_covariance`` is None with
  ``covariance_source="zero"`` and a note. A non-zero one is cumulative (the pose's uncertainty since
  the start); with ``odometry_covariance="per-step"`` it is differenced into per-step covariances on the
  end pose's body axes, Qₖ = Σₖ − Fₖ Σₖ₋₁ Fₖᵀ with Σ on body axes and Fₖ = Ad(Δₖ⁻¹), projected onto the
  PSD cone (rows projected are counted), ``covariance_source="cumulative"``.
- ``geometry_msgs/msg/PoseWithCovarianceStamped`` → measurements (covariance in world axes, the message's
  frame); rows whose planar covariance is all zero, not finite or not PSD follow
  ``invalid_measurement_covariance``.
- ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) and ``sensor_msgs/msg/CompressedImage``
  (png, jpeg) → image streams decoded on demand, RGB (H, W, 3) uint8.
- ``tf2_msgs/msg/TFMessage`` → counted per (parent, child) pair; one pair may be read as ground truth.

The time of a message is its ``header.stamp`` (sensor time; simulation time in a simulated log), never
the MCAP log time; :func:`topic_times` gives both side by side, and the notes say how far apart they are.
The world frame of a ROS 2 log is ENU.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError, DataError, InputFormatError, MissingInputError
from relocalize.geometry import (
    adjoint,
    between,
    covariance_world_to_body,
    inverse,
    is_psd,
    nearest_psd,
    yaw_from_quaternion,
)
from relocalize.io.mcap_scan import McapReadConfig, McapScan, decode_image, scan_mcap
from relocalize.types import ImageStream, Measurements, Odometry, PoseSeries, Session

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE = "geometry_msgs/msg/PoseStamped"
TF = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
POSE_TYPES = (ODOMETRY, POSE_COV, POSE)

_PLANAR = np.array([0, 1, 5])  # x, y, rot z in the ROS 6×6 order (x, y, z, rot x, rot y, rot z)
_TILT_COS = float(np.cos(np.radians(5.0)))

ZERO_ODOMETRY_NOTE = (
    "every odometry pose covariance is all zero, so the log gives no odometry noise: step_covariance is "
    "None (covariance_source 'zero'); what replaces it later is an explicit, configured noise model, "
    "never a silent one"
)


@dataclass(frozen=True)
class PoseRows:
    """Planar poses of one ROS 2 topic, in file order before any stamp policy.

    Attributes:
        stamp_utime: (N,) int64 µs of ``header.stamp``.
        log_time_ns: (N,) int64 MCAP log time.
        pose: (N, 3) (x, y, yaw) in the message frame.
        covariance: (N, 3, 3) planar block of the 6×6 pose covariance, or None (PoseStamped).
        frames: the distinct ``header.frame_id`` values (and child frame for Odometry).
        tilted: how many poses are more than 5° from level (their yaw is still the body-x azimuth).
    """

    stamp_utime: IntArray
    log_time_ns: IntArray
    pose: FloatArray
    covariance: FloatArray | None
    frames: tuple[str, ...]
    tilted: int


def _decoder(scan: McapScan, channel_id: int) -> Callable[[bytes], Any]:
    from mcap_ros2.decoder import DecoderFactory

    ch = scan.channels[channel_id]
    schema = scan.schemas.get(ch.schema_id)
    try:
        dec = DecoderFactory().decoder_for(ch.message_encoding, schema)
    except Exception as e:
        raise InputFormatError(
            scan.path, f"{ch.topic}: cannot parse the ROS 2 schema {getattr(schema, 'name', None)!r}: {e}"
        ) from None
    if dec is None:
        raise InputFormatError(
            scan.path,
            f"{ch.topic}: not a ROS 2 CDR channel (message encoding {ch.message_encoding!r}, schema "
            f"{getattr(schema, 'name', None)!r} encoded {getattr(schema, 'encoding', None)!r})",
        )
    return dec  # type: ignore[no-any-return]


def _decode_all(scan: McapScan, channel_id: int) -> list[Any]:
    dec = _decoder(scan, channel_id)
    topic = scan.channels[channel_id].topic
    out = []
    for i in range(len(scan.data[channel_id].log_time)):
        try:
            out.append(dec(scan.payload(channel_id, i)))
        except InputFormatError:
            raise
        except Exception as e:
            raise InputFormatError(
                scan.path,
                f"{topic}: message does not decode as {scan.schema_name(channel_id)} ({e!r})",
                record=i,
            ) from None
    return out


def _stamp_utime(stamp: Any) -> int:
    utime = int(stamp.sec) * 1_000_000 + int(stamp.nanosec) // 1000
    if not -(2**62) < utime < 2**62:
        raise OverflowError(f"header stamp {stamp} out of range")
    return utime


#: What reading a field of a decoded message raises when the schema or the bytes are not what they claim.
_FIELD_ERRORS = (AttributeError, TypeError, ValueError, OverflowError, IndexError, KeyError)


def _channel(scan: McapScan, topic: str) -> int:
    return scan.topics()[topic][0]


def read_pose_rows(scan: McapScan, topic: str) -> PoseRows:
    """Planar poses of an Odometry, PoseWithCovarianceStamped or PoseStamped topic (see :class:`PoseRows`)."""
    cid = _channel(scan, topic)
    schema = scan.schema_name(cid)
    if schema not in POSE_TYPES:
        raise InputFormatError(scan.path, f"{topic}: schema {schema!r} is not one of {list(POSE_TYPES)}")
    msgs = _decode_all(scan, cid)
    n = len(msgs)
    values = np.zeros((n, 6))  # x, y, qx, qy, qz, qw
    stamp = np.zeros(n, dtype=np.int64)
    full = np.zeros((n, 36)) if schema != POSE else None
    frames: set[str] = set()
    for i, m in enumerate(msgs):
        try:
            p = m.pose.pose if schema != POSE else m.pose
            stamp[i] = _stamp_utime(m.header.stamp)
            o = p.orientation
            values[i, :6] = (p.position.x, p.position.y, o.x, o.y, o.z, o.w)
            if full is not None:
                full[i] = m.pose.covariance
            frames.add(str(m.header.frame_id))
            if schema == ODOMETRY:
                frames.add(f"child {m.child_frame_id}")
        except _FIELD_ERRORS as e:
            raise InputFormatError(scan.path, f"{topic}: not a usable {schema} ({e!r})", record=i) from None
    xy, q = values[:, :2], values[:, 2:6]
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~np.isfinite(norm) | (norm < 1e-9) | ~np.all(np.isfinite(xy), axis=1))
    if bad.size:
        raise InputFormatError(
            scan.path,
            f"{topic}: position not finite or orientation quaternion zero / not finite",
            record=int(bad[0]),
        )
    q = q / norm[:, None]
    yaw = yaw_from_quaternion(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    tilted = int(np.sum(1.0 - 2.0 * (q[:, 0] ** 2 + q[:, 1] ** 2) < _TILT_COS))
    cov = None if full is None else full.reshape(n, 6, 6)[:, _PLANAR][:, :, _PLANAR]
    return PoseRows(
        stamp,
        np.array(scan.data[cid].log_time, dtype=np.int64),
        np.column_stack([xy, yaw]),
        cov,
        tuple(sorted(frames)),
        tilted,
    )


def stamp_order(
    path: str | Path, topic: str, stamp: IntArray, config: McapReadConfig, notes: list[str]
) -> IntArray:
    """Row indices that give strictly increasing stamps, by the duplicate / unordered policies.

    Out-of-order rows are sorted by stamp (stable) and counted; rows repeating a stamp keep the first one
    and are counted. Raises InputFormatError under the ``"error"`` policies, naming the first such row.
    """
    n = stamp.size
    order = np.arange(n)
    if n > 1 and np.any(np.diff(stamp) < 0):
        back = int(np.flatnonzero(np.diff(stamp) < 0)[0]) + 1
        if config.unordered_stamps == "error":
            raise InputFormatError(
                path,
                f"{topic}: header stamp goes backwards ({stamp[back]} after {stamp[back - 1]} µs)",
                record=back,
            )
        order = np.argsort(stamp, kind="stable")
        moved = int(np.sum(order != np.arange(n)))
        notes.append(f"{topic}: header stamps out of order; {moved} row(s) reordered by stamp")
    s = stamp[order]
    dup = np.concatenate([[False], np.diff(s) == 0]) if n else np.zeros(0, bool)
    if np.any(dup):
        if config.duplicate_stamps == "error":
            raise InputFormatError(
                path,
                f"{topic}: header stamp {int(s[np.flatnonzero(dup)[0]])} µs repeats",
                record=int(order[np.flatnonzero(dup)[0]]),
            )
        notes.append(f"{topic}: {int(dup.sum())} row(s) with a repeated header stamp dropped (first kept)")
    return np.asarray(order[~dup], dtype=np.int64)


def per_step_covariance(pose: FloatArray, cumulative_world: FloatArray) -> tuple[FloatArray, int]:
    """Per-step covariances of absolute odometry from its cumulative pose covariance.

    Args:
        pose: (N, 3) odom_T_body.
        cumulative_world: (N, 3, 3) covariance of each pose, on the odometry frame's axes.

    Returns:
        (N, 3, 3) Qₖ on the end pose's body axes (row 0 zero), and how many rows had to be projected
        onto the PSD cone.
    """
    n = pose.shape[0]
    q = np.zeros((n, 3, 3))
    if n < 2:
        return q, 0
    body = covariance_world_to_body(cumulative_world, pose[:, 2])
    f = adjoint(inverse(between(pose[:-1], pose[1:])))
    raw = body[1:] - np.einsum("nij,njk,nlk->nil", f, body[:-1], f)
    projected = int(np.sum(~is_psd(raw, tol=1e-9)))
    q[1:] = nearest_psd(raw)
    return q, projected


def _odometry(scan: McapScan, topic: str, config: McapReadConfig, notes: list[str]) -> Odometry:
    rows = read_pose_rows(scan, topic)
    keep = stamp_order(scan.path, topic, rows.stamp_utime, config, notes)
    utime, pose = rows.stamp_utime[keep], rows.pose[keep]
    cov = rows.covariance[keep] if rows.covariance is not None else None
    notes.append(f"{topic}: {len(keep)} odometry rows, absolute, frames {', '.join(rows.frames)}")
    notes.append(_time_note(topic, rows))
    step, source = None, "missing"
    if cov is None or not np.any(cov):
        source = "zero"
        notes.append(f"{topic}: {ZERO_ODOMETRY_NOTE}")
    elif not np.all(np.isfinite(cov)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(cov), axis=(1, 2)))[0])
        raise InputFormatError(
            scan.path, f"{topic}: odometry pose covariance is not finite", record=int(keep[bad])
        )
    elif config.odometry_covariance == "per-step":
        step, projected = per_step_covariance(pose, cov)
        source = "cumulative"
        notes.append(
            f"{topic}: cumulative pose covariance differenced into per-step covariances "
            f"(Q_k = S_k - F S_k-1 F^T on body axes); {projected} row(s) projected onto the PSD cone"
        )
    else:
        notes.append(
            f"{topic}: non-zero cumulative pose covariance ignored (odometry_covariance = ignore); "
            "the configured odometry noise model is used"
        )
    if rows.tilted:
        notes.append(
            f"{topic}: {rows.tilted} pose(s) more than 5 degrees from level; yaw is the body-x azimuth"
        )
    return Odometry(utime, pose, "absolute", step_covariance=step, covariance_source=source, name=topic)


def _measurements(scan: McapScan, topic: str, config: McapReadConfig, notes: list[str]) -> Measurements:
    rows = read_pose_rows(scan, topic)
    if rows.covariance is None:
        raise InputFormatError(scan.path, f"{topic}: measurements need a covariance ({POSE_COV})")
    keep = stamp_order(scan.path, topic, rows.stamp_utime, config, notes)
    cov = rows.covariance[keep]
    zero = ~np.any(cov.reshape(-1, 9), axis=1)
    invalid = zero | ~is_psd(cov)
    if np.any(invalid):
        first = int(keep[np.flatnonzero(invalid)[0]])
        what = (
            f"{int(invalid.sum())} of {len(keep)} row(s) with an all-zero ({int(zero.sum())}), "
            "non-finite or non-PSD covariance"
        )
        if config.invalid_measurement_covariance == "error":
            raise InputFormatError(
                scan.path, f"{topic}: {what} (invalid_measurement_covariance = error)", record=first
            )
        if config.invalid_measurement_covariance == "drop":
            keep = keep[~invalid]
            notes.append(f"{topic}: {what} dropped (invalid_measurement_covariance = drop)")
        else:
            notes.append(f"{topic}: {what} kept as they are (invalid_measurement_covariance = keep)")
    notes.append(
        f"{topic}: {len(keep)} measurements, frames {', '.join(rows.frames)}, covariance in world axes"
    )
    try:
        return Measurements(rows.stamp_utime[keep], rows.pose[keep], rows.covariance[keep], name=topic)
    except DataError as e:
        raise InputFormatError(scan.path, f"{topic}: {e}") from None


def tf_pairs(scan: McapScan, topic: str) -> dict[tuple[str, str], int]:
    """How many transforms of each (parent, child) pair a TFMessage topic holds."""
    counts: dict[tuple[str, str], int] = {}
    for i, msg in enumerate(_decode_all(scan, _channel(scan, topic))):
        try:
            for t in msg.transforms:
                key = (str(t.header.frame_id), str(t.child_frame_id))
                counts[key] = counts.get(key, 0) + 1
        except _FIELD_ERRORS as e:
            raise InputFormatError(scan.path, f"{topic}: not a usable {TF} ({e!r})", record=i) from None
    return counts


def _tf_series(scan: McapScan, topic: str, config: McapReadConfig, notes: list[str]) -> PoseSeries:
    parent, child = config.groundtruth_tf_parent, config.groundtruth_tf_child
    if not parent or not child:
        pairs = ", ".join(f"{p}->{c} ({n})" for (p, c), n in sorted(tf_pairs(scan, topic).items()))
        raise ConfigError(
            f"{topic} is a TF topic: set groundtruth_tf_parent and groundtruth_tf_child; pairs: {pairs}"
        )
    rows: list[tuple[int, float, float, float, float, float, float]] = []
    for i, msg in enumerate(_decode_all(scan, _channel(scan, topic))):
        try:
            for t in msg.transforms:
                if t.header.frame_id == parent and t.child_frame_id == child:
                    tr, r = t.transform.translation, t.transform.rotation
                    rows.append((_stamp_utime(t.header.stamp), tr.x, tr.y, r.x, r.y, r.z, r.w))
        except _FIELD_ERRORS as e:
            raise InputFormatError(scan.path, f"{topic}: not a usable {TF} ({e!r})", record=i) from None
    if not rows:
        raise MissingInputError(f"{scan.path}: {topic} has no transform {parent} -> {child}")
    arr = np.array([r[1:] for r in rows], dtype=np.float64)
    stamp = np.array([r[0] for r in rows], dtype=np.int64)
    keep = stamp_order(scan.path, f"{topic} {parent}->{child}", stamp, config, notes)
    yaw = yaw_from_quaternion(arr[:, 2], arr[:, 3], arr[:, 4], arr[:, 5])
    return PoseSeries(stamp[keep], np.column_stack([arr[:, :2], yaw])[keep], None, name="groundtruth")


def _groundtruth(scan: McapScan, topic: str, config: McapReadConfig, notes: list[str]) -> PoseSeries:
    schema = scan.schema_name(_channel(scan, topic))
    if schema == TF:
        series = _tf_series(scan, topic, config, notes)
    else:
        rows = read_pose_rows(scan, topic)
        keep = stamp_order(scan.path, topic, rows.stamp_utime, config, notes)
        cov = None if rows.covariance is None or not np.any(rows.covariance) else rows.covariance[keep]
        series = PoseSeries(rows.stamp_utime[keep], rows.pose[keep], cov, name="groundtruth")
    notes.append(f"{topic}: {len(series)} ground-truth poses ({schema})")
    return series


def _cdr_stamp(data: bytes) -> int:
    """header.stamp (µs) of a CDR message whose first field is a std_msgs/Header."""
    kind = data[1]
    sec, nanosec = struct.unpack_from("<iI" if kind & 1 else ">iI", data, 4)
    return int(sec) * 1_000_000 + int(nanosec) // 1000


def image_array(msg: Any, schema: str, where: str) -> NDArray[np.uint8]:
    """An upright RGB (H, W, 3) uint8 frame from a decoded Image or CompressedImage message."""
    if schema == COMPRESSED_IMAGE:
        return decode_image(bytes(msg.data), where)
    enc = str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if channels is None:
        raise InputFormatError(
            where, f"image encoding {msg.encoding!r} is not one of rgb8, bgr8, rgba8, bgra8, mono8"
        )
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < w * channels or buf.size < h * step:
        raise InputFormatError(
            where, f"image data of {buf.size} bytes is too short for {h}x{w} {enc} (step {step})"
        )
    img = buf[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if enc == "mono8":
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr"):
        img = img[:, :, 2::-1]
    return np.ascontiguousarray(img[:, :, :3])


def _images(
    scan: McapScan, topics: Sequence[str], config: McapReadConfig, notes: list[str]
) -> dict[int, ImageStream]:
    out: dict[int, ImageStream] = {}
    for camera, topic in enumerate(topics):
        cid = _channel(scan, topic)
        schema = scan.schema_name(cid)
        if schema not in IMAGE_TYPES:
            raise InputFormatError(scan.path, f"{topic}: schema {schema!r} is not one of {list(IMAGE_TYPES)}")
        count = len(scan.data[cid].log_time)
        try:
            stamp = np.array([_cdr_stamp(scan.payload(cid, i)) for i in range(count)], dtype=np.int64)
        except (struct.error, IndexError):
            raise InputFormatError(
                scan.path, f"{topic}: an image message is too short for its header"
            ) from None
        keep = stamp_order(scan.path, topic, stamp, config, notes)
        dec = _decoder(scan, cid)

        def load(
            i: int,
            cid: int = cid,
            keep: IntArray = keep,
            dec: Callable[[bytes], Any] = dec,
            topic: str = topic,
            schema: str = schema,
        ) -> NDArray[np.uint8]:
            j = int(keep[i])
            where = f"{scan.path}, {topic}, record {j}"
            try:
                msg = dec(scan.payload(cid, j))
            except InputFormatError:
                raise
            except Exception as e:
                raise InputFormatError(where, f"message does not decode as {schema} ({e!r})") from None
            try:
                return image_array(msg, schema, where)
            except _FIELD_ERRORS as e:
                raise InputFormatError(where, f"not a usable {schema} ({e!r})") from None

        out[camera] = ImageStream(stamp[keep], camera, load, source=f"{scan.path}:{topic}")
        notes.append(f"{topic}: camera {camera}, {len(keep)} frames ({schema})")
    return out


def _unique(scan: McapScan, types: Sequence[str], role: str, required: bool) -> str | None:
    have = scan.topic_schemas()
    found = [t for t, s in have.items() if s in types]
    if len(found) == 1:
        return found[0]
    if not found:
        if required:
            listing = ", ".join(f"{t} ({s})" for t, s in have.items())
            raise MissingInputError(f"{scan.path}: no {role} topic ({' or '.join(types)}); topics: {listing}")
        return None
    raise InputFormatError(scan.path, f"several {role} topics, choose one: {', '.join(found)}")


def _expect(scan: McapScan, topic: str, types: Sequence[str], role: str) -> None:
    schema = scan.schema_name(_channel(scan, topic))
    if schema not in types:
        raise InputFormatError(
            scan.path, f"{role} topic {topic} has schema {schema!r}; expected one of {list(types)}"
        )


def topic_times(path: str | Path, topic: str) -> tuple[IntArray, IntArray]:
    """Header stamps (µs) and MCAP log times (ns) of every message of a ROS 2 topic, in file order."""
    scan = scan_mcap(path)
    ids = scan.topics().get(topic)
    if not ids:
        raise MissingInputError(f"{path}: no messages on topic {topic}")
    cid = ids[0]
    count = len(scan.data[cid].log_time)
    try:
        stamp = np.array([_cdr_stamp(scan.payload(cid, i)) for i in range(count)], dtype=np.int64)
    except (struct.error, IndexError):
        raise InputFormatError(path, f"{topic}: a message is too short for a header") from None
    return stamp, np.array(scan.data[cid].log_time, dtype=np.int64)


def _time_note(topic: str, rows: PoseRows) -> str:
    """Where the header stamps lie and how far the MCAP log times are from them."""
    stamp = rows.stamp_utime
    if stamp.size == 0:
        return f"{topic}: no messages"
    offset = float(np.median(rows.log_time_ns // 1000 - stamp)) / 1e6
    return (
        f"{topic}: time is header.stamp ({stamp.min() / 1e6:.3f}-{stamp.max() / 1e6:.3f} s); "
        f"MCAP log time is {offset:.3f} s later (median), kept by relocalize.io.ros2.topic_times"
    )


def read_ros2_session(
    scan: McapScan,
    *,
    odometry_topic: str | None,
    measurement_topic: str | None,
    groundtruth_topic: str | None,
    image_topics: Sequence[str] | None,
    config: McapReadConfig,
    notes: list[str],
) -> Session:
    """A ROS 2 log as a Session in ENU (topics chosen or detected when unambiguous)."""
    notes = [*notes, "ROS 2 log: world frame ENU (REP 103); message times are header stamps"]
    odo_topic = odometry_topic or _unique(scan, [ODOMETRY], "odometry", required=True)
    assert odo_topic is not None  # _unique raised otherwise
    _expect(scan, odo_topic, [ODOMETRY], "odometry")
    meas_topic = measurement_topic or _unique(scan, [POSE_COV], "measurement", required=False)
    if meas_topic is not None:
        _expect(scan, meas_topic, [POSE_COV], "measurement")
    if groundtruth_topic is not None:
        _expect(scan, groundtruth_topic, [*POSE_TYPES, TF], "ground-truth")
    have = scan.topic_schemas()
    if image_topics is None:
        image_topics = [t for t, s in have.items() if s in IMAGE_TYPES]
    odometry = _odometry(scan, odo_topic, config, notes)
    measurements = _measurements(scan, meas_topic, config, notes) if meas_topic else None
    if measurements is not None and len(measurements) and len(odometry):
        early = int(np.sum(measurements.utime < odometry.utime[0]))
        late = int(np.sum(measurements.utime > odometry.utime[-1]))
        if early or late:
            notes.append(
                f"{meas_topic}: {early} measurement(s) before the first and {late} after the last odometry "
                "stamp; kept here, a replay cannot place them on the odometry chain"
            )
    groundtruth = _groundtruth(scan, groundtruth_topic, config, notes) if groundtruth_topic else None
    for topic in (t for t, s in have.items() if s == TF):
        pairs = tf_pairs(scan, topic)
        listing = ", ".join(f"{p}->{c} {n}" for (p, c), n in sorted(pairs.items())[:12])
        if len(pairs) > 12:
            listing += f", and {len(pairs) - 12} more pairs"
        notes.append(
            f"{topic}: {len(scan.data[_channel(scan, topic)].log_time)} messages; transforms {listing}"
        )
    used = {odo_topic, meas_topic, groundtruth_topic, *image_topics}
    unread = sorted(t for t in have if t not in used and have[t] != TF)
    if unread:
        notes.append(f"topics not read: {', '.join(f'{t} ({have[t]})' for t in unread)}")
    images = _images(scan, image_topics, config, notes)
    logger.info("read ROS 2 log %s: odometry %s, measurements %s", scan.path, odo_topic, meas_topic)
    return Session(
        name=scan.path.stem,
        world_frame="ENU",
        odometry={odo_topic: odometry},
        groundtruth=groundtruth,
        measurements=measurements,
        images=images,
        notes=tuple(notes),
    )
