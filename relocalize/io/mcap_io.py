"""MCAP files: the project's own JSON streams plus Foxglove copies for viewing, and ROS 2 logs.

Writing (:func:`write_mcap`) puts every stream of a :class:`~relocalize.types.Session` (and optionally a
replay's online estimates and smoothed trajectory) in the file twice:

- once in the project's own JSON schemas (``relocalize.*``), which carry everything — int µs time, the pose,
  the full 3×3 covariance as 9 numbers, the odometry kind and step covariance, ``null`` for a missing
  heading — in the session's own world frame, so that :func:`read_mcap` gives back exactly what was
  written (floats go through JSON by ``repr``; PNG images are lossless);
- once in Foxglove's well-known schemas under ``/foxglove/...`` (protobuf by default, JSON as an option),
  converted to ENU for display (see :mod:`relocalize.io.foxglove`), with the REP-105 transform tree
  ``map → odom → base_link`` on ``/foxglove/tf``.

Images are the one exception: ``/camera/<k>`` is a ``foxglove.CompressedImage`` stream only, because it
already carries everything (time, PNG or JPEG bytes) and a second copy would double the file.

Reading (:func:`read_mcap`) does one linear pass over the records, so that a truncated or damaged file
still yields every complete chunk (with a warning and a note saying how much was recovered), then reads
the project's streams and/or the ROS 2 messages (:mod:`relocalize.io.ros2`). The full description of
topics, schemas, frames and times is in docs/formats.md, "MCAP".
"""

from __future__ import annotations

import contextlib
import heapq
import io
import json
import logging
import math
import re
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError, InputFormatError, MissingInputError
from relocalize.io import foxglove as fg
from relocalize.io.atomic import atomic_write
from relocalize.types import (
    Estimates,
    Events,
    ImageStream,
    Measurements,
    Odometry,
    PoseSeries,
    Session,
    interpolate_poses,
)

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

FORMAT_NAME = "relocalize-mcap"
FORMAT_VERSION = "1"
SESSION_METADATA = "relocalize.session"

TOPIC_ODOMETRY = "/relocalize/odometry"
TOPIC_GROUND_TRUTH = "/relocalize/ground_truth"
TOPIC_GROUND_TRUTH_NODES = "/relocalize/ground_truth_nodes"
TOPIC_MEASUREMENTS = "/relocalize/measurements"
TOPIC_ESTIMATE = "/relocalize/estimate"
TOPIC_SMOOTHED = "/relocalize/estimate_smoothed"
TOPIC_EVENTS = "/relocalize/events"
TOPIC_TF = "/foxglove/tf"
CAMERA_TOPIC_PREFIX = "/camera/"
FOXGLOVE_PREFIX = "/foxglove"

DISPLAY_FRAME = "map"
ODOM_FRAME = "odom"
BODY_FRAME = "base_link"
NED_FRAME = "world_ned"

#: Chunk size before compression: mcap's default. Smaller chunks lose less to an interrupted write but
#: compress worse (zstd sees only one chunk at a time); at 256 KiB the demo's file was 25 % larger.
CHUNK_BYTES = 1 << 20
#: JPEG quality (OpenCV's scale, 0–100) of ``image_format="jpeg"``.
JPEG_QUALITY = 90

#: The Foxglove copies of odometry and ground truth (PoseInFrame, and odom → base_link) keep one row per
#: this period of log time (the first of each period, and the last row): a viewer needs no more than 20 Hz.
DISPLAY_PERIOD_US = 50_000
#: A trajectory-so-far (foxglove.PosesInFrame) is published once per this period of log time ...
PATH_PERIOD_US = 2_000_000
#: ... with at most this many poses (evenly decimated, always ending at the newest one).
PATH_MAX_POSES = 500

SCHEMA_ODOMETRY = "relocalize.Odometry"
SCHEMA_POSE = "relocalize.PoseStamped"
SCHEMA_NODE = "relocalize.GroundTruthNode"
SCHEMA_MEASUREMENT = "relocalize.Measurement"
SCHEMA_ESTIMATE = "relocalize.Estimate"
SCHEMA_EVENT = "relocalize.Event"

_NUMBER_OR_NULL = {"type": ["number", "null"]}
_PLANAR = {
    "type": "object",
    "description": "planar pose in the session's world frame (metres, radians); theta null when unknown",
    "properties": {"x": _NUMBER_OR_NULL, "y": _NUMBER_OR_NULL, "theta": _NUMBER_OR_NULL},
    "required": ["x", "y", "theta"],
}
_COV9 = {
    "type": ["array", "null"],
    "description": "3x3 covariance, row-major, order (x, y, theta); null entries are unknown (NaN)",
    "items": _NUMBER_OR_NULL,
    "minItems": 9,
    "maxItems": 9,
}
_UTIME = {"type": "integer", "description": "microseconds; MCAP log_time = publish_time = utime * 1000"}

#: The project's own JSON Schemas, by schema name.
PROJECT_SCHEMAS: dict[str, dict[str, Any]] = {
    SCHEMA_ODOMETRY: {
        "description": "one odometry row; kind absolute: odom_T_body; relative: prev_T_curr. "
        "step_covariance is on the end pose's body axes, null when the log had none",
        "properties": {
            "utime": _UTIME,
            "kind": {"enum": ["absolute", "relative"]},
            "pose": _PLANAR,
            "step_covariance": _COV9,
        },
        "required": ["utime", "kind", "pose", "step_covariance"],
    },
    SCHEMA_POSE: {
        "description": "world_T_body with an optional covariance in world axes",
        "properties": {"utime": _UTIME, "pose": _PLANAR, "covariance": _COV9},
        "required": ["utime", "pose", "covariance"],
    },
    SCHEMA_NODE: {
        "description": "ground-truth graph node time with its planar covariance",
        "properties": {"utime": _UTIME, "covariance": _COV9},
        "required": ["utime", "covariance"],
    },
    SCHEMA_MEASUREMENT: {
        "description": "absolute pose measurement, covariance in world axes; "
        "position-only: theta null and the theta row/column null",
        "properties": {"utime": _UTIME, "pose": _PLANAR, "covariance": _COV9},
        "required": ["utime", "pose", "covariance"],
    },
    SCHEMA_ESTIMATE: {
        "description": "online estimate and marginal covariance (world axes); "
        "status of the frame's measurement",
        "properties": {
            "utime": _UTIME,
            "pose": _PLANAR,
            "covariance": _COV9,
            "status": {"enum": ["used", "down-weighted", "rejected", "kidnap", "missing"]},
        },
        "required": ["utime", "pose", "covariance", "status"],
    },
    SCHEMA_EVENT: {
        "description": "an event of the session (teleport, declared kidnap), true poses before and after",
        "properties": {"utime": _UTIME, "kind": {"type": "string"}, "pose_from": _PLANAR, "pose_to": _PLANAR},
        "required": ["utime", "kind", "pose_from", "pose_to"],
    },
}
for _name, _schema in PROJECT_SCHEMAS.items():
    _schema.update(
        {"type": "object", "title": _name, "$schema": "https://json-schema.org/draft/2020-12/schema"}
    )

#: Schemas whose messages are images: their payloads are not kept in memory but re-read on demand.
IMAGE_SCHEMAS = frozenset(
    {
        "foxglove.CompressedImage",
        "foxglove.RawImage",
        "sensor_msgs/msg/Image",
        "sensor_msgs/msg/CompressedImage",
    }
)


@dataclass(frozen=True)
class McapReadConfig:
    """Policies of :func:`read_mcap` (project files and ROS 2 logs).

    Attributes:
        damaged_file: ``"salvage"`` keeps every complete chunk of a truncated or damaged file (warning +
            note with the counts); ``"error"`` refuses the file.
        invalid_measurement_covariance: a ROS 2 measurement whose planar covariance is all zero, not
            finite or not PSD is dropped (``"drop"``, counted in the notes), refused (``"error"``) or kept
            as it is (``"keep"``, counted).
        duplicate_stamps: rows whose header stamp repeats the previous one are dropped (keeping the first,
            counted) or refused.
        unordered_stamps: rows whose header stamps go backwards are sorted by stamp (counted) or refused.
        odometry_covariance: a non-zero ROS 2 odometry pose covariance is cumulative; ``"per-step"``
            differences it into step covariances (Qₖ = Σₖ − Fₖ Σₖ₋₁ Fₖᵀ on body axes, projected PSD);
            ``"ignore"`` leaves ``step_covariance`` None (the configured noise model is then used).
        groundtruth_tf_parent, groundtruth_tf_child: the transform pair read as ground truth when
            ``groundtruth_topic`` is a tf2_msgs/msg/TFMessage topic.
    """

    damaged_file: Literal["salvage", "error"] = "salvage"
    invalid_measurement_covariance: Literal["drop", "error", "keep"] = "drop"
    duplicate_stamps: Literal["drop", "error"] = "drop"
    unordered_stamps: Literal["sort", "error"] = "sort"
    odometry_covariance: Literal["per-step", "ignore"] = "per-step"
    groundtruth_tf_parent: str = ""
    groundtruth_tf_child: str = ""


# --------------------------------------------------------------------------------------------------------
# Linear scan with salvage
# --------------------------------------------------------------------------------------------------------


def _scan_errors() -> tuple[type[BaseException], ...]:
    """Exceptions a damaged file can raise inside the mcap package and its decompressors (spec §2.4)."""
    from mcap.exceptions import McapError

    errors: list[type[BaseException]] = [
        McapError,
        ValueError,  # CRCValidationError, UnicodeDecodeError of a garbled string
        struct.error,  # short read in the middle of a record
        EOFError,
        OverflowError,
        MemoryError,
        KeyError,
        IndexError,
        RuntimeError,  # lz4 frame errors
    ]
    with contextlib.suppress(ImportError):
        import zstandard

        errors.append(zstandard.ZstdError)
    return tuple(errors)


#: Largest uncompressed chunk the reader accepts; a bigger declared size is treated as damage.
_MAX_CHUNK_BYTES = 1 << 30

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def chunk_data(chunk: Any) -> bytes:
    """The uncompressed records of a Chunk record, CRC-checked; ValueError (or the decompressor's own
    error) when they are damaged."""
    size = int(chunk.uncompressed_size)
    if size > _MAX_CHUNK_BYTES:
        raise ValueError(f"chunk declares {size} uncompressed bytes")
    if chunk.compression == "zstd":
        import zstandard

        data = bytes(zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=size))
    elif chunk.compression == "lz4":
        import lz4.frame

        data = bytes(lz4.frame.decompress(chunk.data))
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    if len(data) != size:
        raise ValueError(f"chunk holds {len(data)} bytes, declares {size}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    return data


def _chunk_records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body end) of every record in uncompressed chunk data."""
    pos, n = 0, len(data)
    while pos < n:
        if pos + 9 > n:
            raise ValueError("chunk ends inside a record header")
        op, length = _RECORD_HEAD.unpack_from(data, pos)
        body, end = pos + 9, pos + 9 + length
        if end > n:
            raise ValueError("chunk ends inside a record")
        yield op, body, end
        pos = end


@dataclass
class ChannelData:
    """Messages of one channel found by the scan, in file order.

    ``payload[i]`` is the message bytes, or None when they are re-read on demand (images, display copies)
    through ``locator[i]`` = (chunk record offset, start, end) inside the uncompressed chunk, or
    (−1, start, end) in the file for a message outside chunks.
    """

    channel_id: int
    log_time: list[int] = field(default_factory=list)
    payload: list[bytes | None] = field(default_factory=list)
    locator: list[tuple[int, int, int]] = field(default_factory=list)


@dataclass
class McapScan:
    """What one linear pass over an MCAP file found (records resolved after the pass)."""

    path: Path
    profile: str = ""
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    data: dict[int, ChannelData] = field(default_factory=dict)
    complete: bool = False
    damage: str | None = None
    chunks: int = 0
    bad_chunks: int = 0
    bad_times: int = 0
    bytes_total: int = 0
    bytes_good: int = 0
    _chunk_cache: tuple[int, bytes] | None = None

    @property
    def message_count(self) -> int:
        return sum(len(d.log_time) for d in self.data.values())

    def schema_name(self, channel_id: int) -> str:
        """The schema name of a channel ('' when it has none or it was lost)."""
        ch = self.channels.get(channel_id)
        if ch is None or ch.schema_id == 0 or ch.schema_id not in self.schemas:
            return ""
        return str(self.schemas[ch.schema_id].name)

    def topics(self) -> dict[str, list[int]]:
        """Topic → channel ids that hold messages."""
        out: dict[str, list[int]] = {}
        for cid, d in self.data.items():
            if cid in self.channels and d.log_time:
                out.setdefault(self.channels[cid].topic, []).append(cid)
        return out

    def topic_schemas(self) -> dict[str, str]:
        """Topic → schema name, for messages."""
        return {t: self.schema_name(ids[0]) for t, ids in sorted(self.topics().items())}

    def payload(self, channel_id: int, i: int) -> bytes:
        """The bytes of message i of a channel, re-read from the file when they were not kept."""
        d = self.data[channel_id]
        p = d.payload[i]
        if p is not None:
            return p
        return self._reread(channel_id, d.locator[i], i)

    def _reread(self, channel_id: int, locator: tuple[int, int, int], i: int) -> bytes:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        offset, start, end = locator
        topic = self.channels[channel_id].topic
        try:
            with self.path.open("rb") as f:
                if offset < 0:
                    f.seek(start)
                    data = f.read(end - start)
                    if len(data) != end - start:
                        raise EOFError("short read")
                    return data
                if self._chunk_cache is None or self._chunk_cache[0] != offset:
                    f.seek(offset)
                    stream = ReadDataStream(f)
                    if stream.read1() != 0x06:
                        raise ValueError(f"no chunk record at byte {offset}")
                    stream.read8()
                    self._chunk_cache = (offset, chunk_data(Chunk.read(stream)))
            return self._chunk_cache[1][start:end]
        except OSError as e:
            raise InputFormatError(self.path, f"cannot re-read {topic}: {e}", record=i) from None
        except _scan_errors() as e:
            raise InputFormatError(
                self.path,
                f"{topic}: message changed or unreadable since the file was scanned ({e!r})",
                record=i,
            ) from None


def _lazy(topic: str, schema: str) -> bool:
    """Whether a channel's payloads are left in the file until asked for."""
    return schema in IMAGE_SCHEMAS or topic.startswith(FOXGLOVE_PREFIX + "/")


class _Scanner:
    """The state of one pass; see :func:`scan_mcap`."""

    def __init__(self, scan: McapScan) -> None:
        self.scan = scan
        self.lazy: dict[int, bool] = {}

    def definition(self, r: Any) -> None:
        from mcap.records import Channel, Schema

        if isinstance(r, Schema):
            self.scan.schemas[r.id] = r
        elif isinstance(r, Channel):
            self.scan.channels[r.id] = r
            self.lazy.pop(r.id, None)

    def is_lazy(self, channel_id: int) -> bool:
        lazy = self.lazy.get(channel_id)
        if lazy is None:
            ch = self.scan.channels.get(channel_id)
            lazy = ch is not None and _lazy(ch.topic, self.scan.schema_name(channel_id))
            if ch is not None:
                self.lazy[channel_id] = lazy
        return lazy

    def message(
        self, channel_id: int, log_time: int, payload: bytes | None, locator: tuple[int, int, int]
    ) -> None:
        if log_time >= 2**63:  # past the year 2262: only damage writes that
            self.scan.bad_times += 1
            return
        d = self.scan.data.get(channel_id)
        if d is None:
            d = self.scan.data[channel_id] = ChannelData(channel_id)
        d.log_time.append(log_time)
        d.payload.append(payload)
        d.locator.append(locator)

    def chunk(self, record: Any, offset: int) -> None:
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        self.scan.chunks += 1
        try:
            data = chunk_data(record)
            for op, body, end in _chunk_records(data):
                if op == _OP_MESSAGE:
                    cid, _seq, log_time, _pub = _MESSAGE_HEAD.unpack_from(data, body)
                    start = body + _MESSAGE_HEAD.size
                    lazy = self.is_lazy(cid)
                    self.message(cid, int(log_time), None if lazy else data[start:end], (offset, start, end))
                elif op in (_OP_SCHEMA, _OP_CHANNEL):
                    stream = ReadDataStream(io.BytesIO(data[body:end]))
                    self.definition(Schema.read(stream) if op == _OP_SCHEMA else Channel.read(stream))
        except _scan_errors():
            self.scan.bad_chunks += 1


_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_CHUNK, _OP_METADATA = 0x01, 0x02, 0x06, 0x0C


def _read_record(op: int, body: bytes) -> Any:
    """Parse the outer records the scan needs (others are skipped unread)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema

    stream = ReadDataStream(io.BytesIO(body))
    if op == _OP_MESSAGE:
        return Message.read(stream, len(body))
    kinds: dict[int, Any] = {
        _OP_HEADER: Header,
        _OP_FOOTER: Footer,
        _OP_SCHEMA: Schema,
        _OP_CHANNEL: Channel,
        _OP_CHUNK: Chunk,
        _OP_METADATA: Metadata,
    }
    return kinds[op].read(stream)


def scan_mcap(path: str | Path) -> McapScan:
    """One linear pass over every record of an MCAP file, salvaging what a damaged file still holds.

    Chunks whose data do not decompress or fail their CRC are skipped and counted (a chunk is all or
    nothing); a broken record stream (truncation, garbage) stops the pass, and everything read before it
    is kept. Index records are skipped unread. Payloads of image channels and of ``/foxglove/...``
    display copies are not kept in memory (:meth:`McapScan.payload` re-reads them).

    Raises:
        MissingInputError: the file does not exist.
        InputFormatError: the file is empty or not an MCAP file.
    """
    p = Path(path)
    if not p.is_file():
        raise MissingInputError(f"{p}: MCAP file not found")
    scan = McapScan(path=p, bytes_total=p.stat().st_size)
    if scan.bytes_total == 0:
        raise InputFormatError(p, "empty file; expected an MCAP file")
    with p.open("rb") as f:
        magic = f.read(len(_MAGIC))
        if magic != _MAGIC[: len(magic)] or (len(magic) < len(_MAGIC) and scan.bytes_total > len(magic)):
            raise InputFormatError(p, "not an MCAP file (the first 8 bytes are not the MCAP magic)")
        if len(magic) < len(_MAGIC):
            raise InputFormatError(p, "not an MCAP file (too short for the MCAP magic and header)")
        scan.bytes_good = len(_MAGIC)
        _scan_records(f, scan, _Scanner(scan))
    _finish_scan(scan)
    return scan


def _scan_records(f: IO[bytes], scan: McapScan, scanner: _Scanner) -> None:
    from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema

    pos = len(_MAGIC)
    while True:
        head = f.read(9)
        if not head:
            scan.damage = f"the file ends after byte {pos} without a footer"
            return
        if len(head) < 9 or (op_len := _RECORD_HEAD.unpack(head))[1] > scan.bytes_total - pos - 9:
            scan.damage = f"the file ends inside the record at byte {pos}"
            return
        op, length = op_len
        end = pos + 9 + length
        if op not in (_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA):
            f.seek(end)
            pos = end
            continue
        try:
            record = _read_record(op, f.read(length))
        except _scan_errors() as e:
            scan.damage = f"unreadable record at byte {pos} ({type(e).__name__}: {e})"
            return
        if isinstance(record, Chunk):
            scanner.chunk(record, pos)
        elif isinstance(record, Message):
            data = bytes(record.data)
            lazy = scanner.is_lazy(record.channel_id)
            scanner.message(
                record.channel_id, int(record.log_time), None if lazy else data, (-1, end - len(data), end)
            )
        elif isinstance(record, Header):
            scan.profile = str(record.profile)
        elif isinstance(record, Metadata):
            scan.metadata[str(record.name)] = dict(record.metadata)
        elif isinstance(record, (Schema, Channel)):
            scanner.definition(record)
        elif isinstance(record, Footer):
            scan.complete = f.read(len(_MAGIC)) == _MAGIC
            if not scan.complete:
                scan.damage = "the closing magic is missing or wrong"
            scan.bytes_good = end
            return
        pos = end
        scan.bytes_good = end


def _finish_scan(scan: McapScan) -> None:
    """Damage summary; messages of channels never defined are dropped and counted."""
    if scan.bad_chunks:
        what = f"{scan.bad_chunks} chunk(s) failed to decompress or their CRC"
        scan.damage = what if scan.damage is None else f"{scan.damage}; {what}"
    if scan.bad_times:
        what = f"{scan.bad_times} message(s) with a log time beyond 2^63 ns skipped"
        scan.damage = what if scan.damage is None else f"{scan.damage}; {what}"
    orphans = [cid for cid in scan.data if cid not in scan.channels]
    if orphans:
        n = sum(len(scan.data.pop(cid).log_time) for cid in orphans)
        what = f"{n} message(s) of unknown channels"
        scan.damage = what if scan.damage is None else f"{scan.damage}; {what}"
    # A channel first seen without its definition may have been classified before it was known.
    for cid, d in scan.data.items():
        if _lazy(scan.channels[cid].topic, scan.schema_name(cid)):
            continue
        missing = [i for i, p in enumerate(d.payload) if p is None]
        for i in missing:
            d.payload[i] = scan._reread(cid, d.locator[i], i)


def _check_damage(scan: McapScan, config: McapReadConfig) -> list[str]:
    """Raise or warn for a damaged file; returns the notes to add."""
    if scan.damage is None and scan.complete:
        return []
    what = scan.damage or "the file has no footer (the writer did not finish)"
    n = scan.message_count
    if n == 0:
        raise InputFormatError(scan.path, f"damaged MCAP file, nothing could be recovered: {what}")
    if config.damaged_file == "error":
        raise InputFormatError(
            scan.path,
            f"damaged MCAP file ({what}); {n} messages would be recoverable with damaged_file=salvage",
        )
    good = scan.chunks - scan.bad_chunks
    note = (
        f"{scan.path.name}: damaged MCAP file ({what}); recovered {n} messages from {good} complete "
        f"chunk(s), up to byte {scan.bytes_good} of {scan.bytes_total}"
    )
    logger.warning(note)
    return [note]


# --------------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------------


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


def _display(
    pose: FloatArray, cov: FloatArray | None, world_frame: str
) -> tuple[FloatArray, FloatArray | None]:
    if world_frame == "NED":
        return fg.ned_to_enu(pose, cov)
    return np.asarray(pose, dtype=np.float64), cov


def period_rows(utime: IntArray, period_us: int) -> IntArray:
    """Indices of the rows of increasing ``utime`` (N,) that open a new ``period_us`` period counted from
    the first row, plus the last row (sorted, unique; empty for N = 0)."""
    if utime.size == 0:
        return np.zeros(0, np.int64)
    bins = (utime - utime[0]) // period_us
    first = np.concatenate([[0], np.flatnonzero(np.diff(bins) != 0) + 1])
    return np.union1d(first, [utime.size - 1]).astype(np.int64)


def _path_rows(rank: int, key: str, utime: IntArray, disp: FloatArray, frame: str) -> Iterator[Item]:
    """Trajectory-so-far messages, one per PATH_PERIOD_US (at its last row) and one at the last row."""
    if utime.size == 0:
        return
    bins = (utime - utime[0]) // PATH_PERIOD_US
    emit = np.union1d(np.flatnonzero(np.diff(bins) != 0), [utime.size - 1])
    for i in emit.tolist():
        yield (int(utime[i]), rank, key, fg.poses_in_frame(int(utime[i]), frame, disp[path_indices(i)]))


def path_indices(newest: int) -> IntArray:
    """Rows 0..``newest`` drawn in a trajectory-so-far: every ``stride``-th row from row 0 plus the newest,
    at most PATH_MAX_POSES, with ``stride`` the smallest power of two that fits.

    A power-of-two stride keeps successive paths of a stream identical up to their last few poses (the
    stride changes only when the path doubles), which the chunk compression then stores almost for free;
    an evenly spaced selection would shift every pose at every message.
    """
    stride = 1
    while (newest + stride - 1) // stride + 1 > PATH_MAX_POSES:
        stride *= 2
    return np.unique(np.append(np.arange(0, newest + 1, stride, dtype=np.int64), newest))


def _absolute_for_display(odo: Odometry) -> FloatArray:
    """odom_T_body of every row: as given for an absolute stream, composed (vectorised) for a relative one."""
    if odo.kind == "absolute":
        return odo.pose
    d = odo.pose
    heading = np.cumsum(d[:, 2])
    before = np.concatenate([[0.0], heading[:-1]])
    c, s = np.cos(before), np.sin(before)
    x = np.cumsum(c * d[:, 0] - s * d[:, 1])
    y = np.cumsum(s * d[:, 0] + c * d[:, 1])
    return np.stack([x, y, np.mod(heading + np.pi, 2 * np.pi) - np.pi], axis=-1)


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

    disp, _ = _display(_absolute_for_display(odo), None, world_frame)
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
    disp, dcov = _display(pose, cov, world_frame)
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
    da, _ = _display(events.pose_from, None, world_frame)
    db, _ = _display(events.pose_to, None, world_frame)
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


def decode_image(data: bytes, where: str) -> NDArray[np.uint8]:
    """An (H, W, 3) uint8 RGB frame from PNG or JPEG bytes; InputFormatError naming ``where`` otherwise."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise InputFormatError(where, "image data is not a decodable PNG or JPEG")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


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
        odom_T_body, _ = _display(_absolute_for_display(odo)[rows], None, session.world_frame)
        out.append(_transform_rows(key, odo.utime[rows], ODOM_FRAME, BODY_FRAME, odom_T_body, rank))
        track = estimates.as_series() if estimates is not None else session.groundtruth
        if track is not None and len(track):
            utime, map_T_odom = _map_T_odom(track, odo.utime[rows], odom_T_body, session.world_frame)
    if utime.size:
        out.append(_transform_rows(key, utime, DISPLAY_FRAME, ODOM_FRAME, map_T_odom, rank))
    else:
        identity = fg.frame_transform(t0, DISPLAY_FRAME, ODOM_FRAME, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        out.append(iter([(t0, rank, key, identity)]))
    return out


def _map_T_odom(
    track: PoseSeries, odom_utime: IntArray, odom_T_body: FloatArray, world_frame: str
) -> tuple[IntArray, FloatArray]:
    """(utime (M,), map_T_odom (M, 3)) at the track's times inside the odometry's coverage, display
    frame: map_T_body ∘ odom_T_body(t)⁻¹ with odom_T_body (N, 3) at ``odom_utime`` (N,) interpolated."""
    from relocalize.geometry import compose, inverse

    inside = (track.utime >= odom_utime[0]) & (track.utime <= odom_utime[-1])
    utime = track.utime[inside]
    if utime.size == 0:
        return utime, np.zeros((0, 3))
    map_T_body, _ = _display(track.pose[inside], None, world_frame)
    at = interpolate_poses(PoseSeries(odom_utime, odom_T_body, name="odometry"), utime)
    return utime, compose(map_T_body, inverse(at))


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
    progress: bool = False,
) -> None:
    """Write a session (and optionally a replay's results) to an MCAP file, atomically.

    Every stream goes once in the project's JSON schema (exact, in the session's world frame) and once in
    Foxglove's schemas under ``/foxglove/...`` (ENU). Messages are merged in time order; log_time =
    publish_time = utime·1000 ns; chunks of 1 MiB (zstd), so an interrupted write loses little (the
    temporary file it leaves is salvageable by :func:`read_mcap`).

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
        progress: show a tqdm progress bar.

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
                ellipses=(0.2, 0.6, 1.0, 1.0),
            )
            total += 3 * len(m)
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
    writer: Any, ch: _Channels, streams: list[Iterator[Item]], total: int, progress: bool
) -> None:
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="msg", desc="mcap")
    sequence: dict[int, int] = {}
    for utime, _rank, key, message in heapq.merge(*streams, key=lambda it: (it[0], it[1])):
        if utime < 0:
            raise DataError(f"{ch.specs[key][0]}: utime {utime} < 0 cannot be an MCAP time")
        cid = ch.id(key)
        data = ch.encode(key, message)
        seq = sequence.get(cid, 0)
        sequence[cid] = seq + 1
        writer.add_message(cid, log_time=utime * 1000, data=data, publish_time=utime * 1000, sequence=seq)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()


# --------------------------------------------------------------------------------------------------------
# Reading the project's own streams
# --------------------------------------------------------------------------------------------------------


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
        )
    except DataError as e:
        raise _data_error(scan, topic, e) from None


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
    """The online estimates and smoothed trajectory a replay wrote with :func:`write_mcap`.

    Returns:
        (estimates or None, smoothed or None), in the session's world frame, covariance in world axes.
    """
    scan = scan_mcap(path)
    _check_damage(scan, McapReadConfig())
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


def _check_requested(scan: McapScan, topics: Iterable[str | None]) -> None:
    have = scan.topic_schemas()
    for t in topics:
        if t is not None and t not in have:
            listing = ", ".join(f"{k} ({v or 'no schema'})" for k, v in have.items())
            raise MissingInputError(f"{scan.path}: no messages on topic {t}; topics with messages: {listing}")


def is_project_file(scan: McapScan) -> bool:
    """Whether the file was written by :func:`write_mcap` (its session metadata or own schemas)."""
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
    config: McapReadConfig = McapReadConfig(),
) -> Session:
    """Read an MCAP file: one written by :func:`write_mcap` (exactly) or a ROS 2 log (CDR).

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
    notes = _check_damage(scan, config)
    _check_requested(scan, [odometry_topic, measurement_topic, groundtruth_topic, *(image_topics or [])])
    if is_project_file(scan):
        return _read_project_session(
            scan, odometry_topic, measurement_topic, groundtruth_topic, image_topics, notes
        )
    from relocalize.io import ros2  # imported here: ros2 uses this module's scan

    return ros2.read_ros2_session(
        scan,
        odometry_topic=odometry_topic,
        measurement_topic=measurement_topic,
        groundtruth_topic=groundtruth_topic,
        image_topics=image_topics,
        config=config,
        notes=notes,
    )
