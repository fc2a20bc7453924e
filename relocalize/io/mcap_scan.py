"""Reading an MCAP file's records: one linear pass that salvages what a damaged file still holds.

:func:`scan_mcap` walks every record once, so that a truncated or damaged file still yields every complete
chunk; :func:`check_damage` then refuses the file or says (warning and note) how much was recovered, by
:class:`McapReadConfig`'s ``damaged_file`` policy. The :class:`McapScan` it returns is what the readers of
the project's own streams (:mod:`relocalize.io.mcap_read`) and of ROS 2 logs (:mod:`relocalize.io.ros2`,
and bags through :mod:`relocalize.io.rosbag2`) work on: schemas, channels, metadata and each channel's
messages, image payloads re-read on demand. :func:`decode_image` turns PNG or JPEG bytes into a frame.
"""

from __future__ import annotations

import contextlib
import io
import logging
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import InputFormatError, MissingInputError
from relocalize.io.mcap_format import FOXGLOVE_PREFIX

logger = logging.getLogger(__name__)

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
    """Policies of :func:`~relocalize.io.mcap_read.read_mcap` and
    :func:`~relocalize.io.rosbag2.read_bag` (project files, ROS 2 logs and bags).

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
        return self.reread(channel_id, d.locator[i], i)

    def reread(self, channel_id: int, locator: tuple[int, int, int], i: int) -> bytes:
        """Message i of a channel read again from the file at ``locator`` (a scan of another container,
        such as :class:`~relocalize.io.rosbag2.BagScan`, says what its locators mean here)."""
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
            d.payload[i] = scan.reread(cid, d.locator[i], i)


def check_damage(scan: McapScan, config: McapReadConfig) -> list[str]:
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


def require_topics(scan: McapScan, topics: Iterable[str | None]) -> None:
    """MissingInputError naming the topics that have messages, for the first of ``topics`` (None: not
    asked for) that has none."""
    have = scan.topic_schemas()
    for t in topics:
        if t is not None and t not in have:
            listing = ", ".join(f"{k} ({v or 'no schema'})" for k, v in have.items())
            raise MissingInputError(f"{scan.path}: no messages on topic {t}; topics with messages: {listing}")


def decode_image(data: bytes, where: str) -> NDArray[np.uint8]:
    """An (H, W, 3) uint8 RGB frame from PNG or JPEG bytes; InputFormatError naming ``where`` otherwise."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise InputFormatError(where, "image data is not a decodable PNG or JPEG")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)
