"""ROS 2 bags (rosbag2: a folder with ``metadata.yaml`` and its storage files) read into a Session.

A bag is named by its folder, its ``metadata.yaml`` or one of its ``.db3`` files; the folder is what is
read, because ``metadata.yaml`` says which storage (``sqlite3`` — ``ros2 bag record``'s default before
Iron — or ``mcap``), which files and which compression the bag uses. Rows are read with the ``rosbags``
package (both storages, zstd file and message compression) and decoded by exactly the rules of an MCAP
ROS 2 log (:mod:`relocalize.io.ros2`): the same CDR decoder (mcap-ros2-support, on the message definitions
the bag stores or, for bags that store none, the standard ones of its ROS distribution from ``rosbags``),
the same topic detection, time policy (``header.stamp``), covariance handling and notes. The bag's own
timestamp (the recorder's receive time) plays the part of the MCAP log time.

Images are not kept in memory: a frame is re-read from the bag (by its bag timestamp, through the storage's
time index) when it is loaded.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from relocalize.errors import InputFormatError, MissingInputError
from relocalize.io.mcap_scan import IMAGE_SCHEMAS, ChannelData, McapReadConfig, McapScan, require_topics
from relocalize.io.ros2 import read_ros2_session
from relocalize.types import Session

logger = logging.getLogger(__name__)

METADATA_NAME = "metadata.yaml"
STORAGE_SUFFIXES = (".db3",)


def bag_folder(path: str | Path) -> Path | None:
    """The bag folder ``path`` names, or None when it names no bag.

    A folder is a bag when it holds ``metadata.yaml`` or a ``.db3`` file (a bag whose metadata is lost is
    still recognised, so that reading it says what is missing); a file is part of one when it is a
    ``metadata.yaml`` or a ``.db3``.
    """
    p = Path(path)
    if p.is_dir():
        if (p / METADATA_NAME).is_file() or any(p.glob("*.db3")):
            return p
        return None
    if p.name == METADATA_NAME or p.suffix.lower() in STORAGE_SUFFIXES:
        return p.parent
    return None


def _reader_errors() -> tuple[type[BaseException], ...]:
    """What rosbags and its SQLite / MCAP / zstd layers raise on a damaged bag."""
    import apsw
    from rosbags.rosbag2 import ReaderError

    return (ReaderError, apsw.Error, OSError, ValueError, KeyError, TypeError, EOFError, RuntimeError)


def _open_reader(folder: Path) -> Any:
    from rosbags.rosbag2 import Reader

    if not (folder / METADATA_NAME).is_file():
        storage = ", ".join(sorted(p.name for p in folder.glob("*.db3"))) or "no storage file"
        raise MissingInputError(
            f"{folder / METADATA_NAME}: no such file; a rosbag2 bag folder holds metadata.yaml beside its "
            f"storage files (found {storage}); `ros2 bag reindex {folder}` writes it again"
        )
    reader = Reader(folder)
    try:
        reader.open()
    except _reader_errors() as e:
        text = " ".join(str(e).split())  # rosbags' YAML errors span several lines
        if "metadata" in text.lower() or "yaml" in text.lower():
            raise InputFormatError(
                folder / METADATA_NAME, f"not a usable rosbag2 metadata file: {text}"
            ) from None
        raise InputFormatError(folder, f"not a readable rosbag2 bag: {text}") from None
    return reader


@dataclass
class BagScan(McapScan):
    """A bag's messages in the shape of an MCAP scan, so that :mod:`relocalize.io.ros2` reads both.

    ``channels`` / ``schemas`` are mcap records built from the bag's connections; ``data[cid].log_time`` is
    the bag timestamp (ns). Image payloads are None and re-read on demand through ``locator[i]`` =
    (bag timestamp ns, index among that connection's messages at that timestamp, 0).
    """

    folder: Path = Path()
    storage: str = ""
    ros_distro: str = ""
    connections: dict[int, Any] = field(default_factory=dict)
    _open: tuple[int, Any] | None = None

    def _reader(self) -> Any:
        # One open reader per process: a forked data-loader worker opens its own SQLite connection.
        if self._open is None or self._open[0] != os.getpid():
            self._open = (os.getpid(), _open_reader(self.folder))
        return self._open[1]

    def reread(self, channel_id: int, locator: tuple[int, int, int], i: int) -> bytes:
        stamp_ns, nth, _ = locator
        topic = self.channels[channel_id].topic
        try:
            found = self._reader().messages([self.connections[channel_id]], start=stamp_ns, stop=stamp_ns + 1)
            for k, (_, _, raw) in enumerate(found):
                if k == nth:
                    return bytes(raw)
        except _reader_errors() as e:
            raise InputFormatError(
                self.path, f"{topic}: cannot re-read the message ({e})", record=i
            ) from None
        raise InputFormatError(self.path, f"{topic}: message missing since the bag was read", record=i)


def _message_definition(conn: Any, distro: str) -> bytes:
    """The ``ros2msg`` definition of a connection's type: the bag's own, else the standard one."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, TypesysError, get_typestore

    if conn.msgdef.format == MessageDefinitionFormat.MSG and conn.msgdef.data:
        return str(conn.msgdef.data).encode()
    store = Stores.LATEST
    if distro and f"ros2_{distro}" in {s.value for s in Stores}:
        store = Stores(f"ros2_{distro}")
    try:
        text, _ = get_typestore(store).generate_msgdef(conn.msgtype, ros_version=2)
    except TypesysError:  # a custom type: listed, never decoded (no reader asks for its type)
        return b""
    return str(text).encode()


def _fill(scan: BagScan, reader: Any) -> None:
    """Declare the connections as channels and read every message's time and (non-image) bytes."""
    from mcap.records import Channel, Schema

    for conn in reader.connections:
        data = _message_definition(conn, scan.ros_distro)
        scan.schemas[conn.id] = Schema(
            id=conn.id, name=conn.msgtype, encoding="ros2msg" if data else "", data=data
        )
        scan.channels[conn.id] = Channel(
            id=conn.id, topic=conn.topic, message_encoding="cdr", metadata={}, schema_id=conn.id
        )
        scan.connections[conn.id] = conn
        scan.data[conn.id] = ChannelData(conn.id)
    lazy = {cid for cid in scan.channels if scan.schema_name(cid) in IMAGE_SCHEMAS}
    last: dict[int, tuple[int, int]] = {}
    for conn, stamp_ns, raw in reader.messages():
        d = scan.data[conn.id]
        prev, nth = last.get(conn.id, (-1, -1))
        nth = nth + 1 if stamp_ns == prev else 0
        last[conn.id] = (stamp_ns, nth)
        d.log_time.append(int(stamp_ns))
        d.payload.append(None if conn.id in lazy else bytes(raw))
        d.locator.append((int(stamp_ns), nth, 0))


_STORAGE_NAMES = {"Sqlite3Reader": "sqlite3", "McapReader": "mcap"}


def _storage_files(folder: Path, reader: Any) -> list[Path]:
    """The bag's storage files as ``metadata.yaml`` lists them (per-file entries, version ≥ 5)."""
    listed = [folder / Path(str(f["path"])).name for f in reader.storage.files or [] if "path" in f]
    return listed or sorted(p for p in folder.iterdir() if p.suffix.lower() in (".db3", ".mcap", ".zstd"))


def scan_bag(path: str | Path, config: McapReadConfig = McapReadConfig()) -> tuple[BagScan, list[str]]:  # noqa: B008
    """Read a bag's connections and messages (images on demand) and say what was found.

    Returns:
        The scan and its notes (storage, counts; a count that differs from ``metadata.yaml``).

    Raises:
        MissingInputError: the path, or the bag's ``metadata.yaml``, does not exist.
        InputFormatError: not a bag, or a damaged one (malformed metadata, truncated or corrupt storage
            file; a message count other than ``metadata.yaml``'s under ``damaged_file="error"``).
    """
    p = Path(path)
    if not p.exists():
        raise MissingInputError(f"{p}: no such file or folder (expected a rosbag2 bag)")
    folder = bag_folder(p)
    if folder is None:
        raise InputFormatError(p, "expected a rosbag2 bag: its folder, its metadata.yaml or a .db3 file")
    reader = _open_reader(folder)
    try:
        files = _storage_files(folder, reader)
        scan = BagScan(
            path=files[0] if len(files) == 1 else folder,
            profile="ros2",
            folder=folder,
            storage=_STORAGE_NAMES.get(type(reader.storage.storages[0]).__name__, "unknown"),
            ros_distro=str(reader.ros_distro or ""),
        )
        try:
            _fill(scan, reader)
        except _reader_errors() as e:
            raise InputFormatError(
                scan.path, f"damaged rosbag2 storage: {' '.join(str(e).split())}"
            ) from None
        declared = {c.id: int(c.msgcount) for c in reader.connections}
    finally:
        reader.close()
    scan.complete = True
    notes = [
        f"rosbag2 bag {folder.name} ({scan.storage} storage, ROS distro {scan.ros_distro or 'not stated'}): "
        f"{scan.message_count} messages in {', '.join(f.name for f in files) or 'its storage'}; the bag "
        "timestamp (receive time) stands for the MCAP log time",
        "topics: "
        + ", ".join(
            f"{ch.topic} ({scan.schema_name(cid)}, {len(scan.data[cid].log_time)})"
            for cid, ch in sorted(scan.channels.items(), key=lambda kv: kv[1].topic)
        ),
    ]
    short = {
        scan.channels[cid].topic: (n, len(scan.data[cid].log_time))
        for cid, n in declared.items()
        if n != len(scan.data[cid].log_time)
    }
    if short:
        what = ", ".join(f"{t} {found} of {n}" for t, (n, found) in sorted(short.items()))
        if config.damaged_file == "error":
            raise InputFormatError(scan.path, f"messages found differ from metadata.yaml's counts: {what}")
        logger.warning("%s: messages found differ from metadata.yaml's counts: %s", scan.path, what)
        notes.append(f"messages found differ from metadata.yaml's counts: {what}")
    return scan, notes


def read_bag(
    path: str | Path,
    *,
    odometry_topic: str | None = None,
    measurement_topic: str | None = None,
    groundtruth_topic: str | None = None,
    image_topics: Sequence[str] | None = None,
    config: McapReadConfig = McapReadConfig(),  # noqa: B008 - a frozen dataclass
) -> Session:
    """Read a rosbag2 bag as :func:`relocalize.io.mcap_read.read_mcap` reads a ROS 2 MCAP log.

    Args:
        path: the bag folder, its ``metadata.yaml`` or one of its ``.db3`` files.
        odometry_topic, measurement_topic, groundtruth_topic, image_topics: as for ``read_mcap``.
        config: reading policies (:class:`~relocalize.io.mcap_scan.McapReadConfig`; ``damaged_file`` says
            whether a message count other than ``metadata.yaml``'s is refused or noted).

    Returns:
        The session (ENU), named after the bag folder.

    Raises:
        MissingInputError: the bag, its metadata.yaml or a requested topic is absent.
        InputFormatError: a damaged bag, a message that does not decode, a topic of the wrong type.
    """
    scan, notes = scan_bag(path, config)
    require_topics(scan, [odometry_topic, measurement_topic, groundtruth_topic, *(image_topics or [])])
    session = read_ros2_session(
        scan,
        odometry_topic=odometry_topic,
        measurement_topic=measurement_topic,
        groundtruth_topic=groundtruth_topic,
        image_topics=image_topics,
        config=config,
        notes=notes,
    )
    return dataclasses.replace(session, name=scan.folder.name)
