"""Truncated, corrupt and foreign MCAP files: salvage with a note, or one clear RelocalizeError."""

from __future__ import annotations

import contextlib
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from relocalize.errors import InputFormatError, MissingInputError, RelocalizeError
from relocalize.io import mcap_write
from relocalize.io.mcap_format import PROJECT_SCHEMAS, SESSION_METADATA
from relocalize.io.mcap_read import read_mcap
from relocalize.io.mcap_scan import McapReadConfig
from relocalize.io.mcap_write import write_mcap
from relocalize.types import Odometry, PoseSeries, Session

N = 3000


def _session() -> Session:
    rng = np.random.default_rng(11)
    utime = 1_000_000 + np.arange(N, dtype=np.int64) * 10_000
    pose = rng.normal(size=(N, 3))
    pose[:, 2] = np.clip(pose[:, 2], -3, 3)
    odo = Odometry(
        utime,
        pose,
        "absolute",
        step_covariance=np.tile(np.eye(3) * 1e-4, (N, 1, 1)),
        covariance_source="per-step",
    )
    return Session("damage", "ENU", {"odometry_100hz": odo}, groundtruth=PoseSeries(utime[::2], pose[::2]))


@pytest.fixture(scope="module")
def good_file(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("damage") / "good.mcap"
    with pytest.MonkeyPatch.context() as mp:
        # Chunks of 256 KiB (the writer's are 1 MiB): several in this small file, so that a cut or a
        # flipped byte lands among them.
        mp.setattr(mcap_write, "CHUNK_BYTES", 256 * 1024)
        write_mcap(path, _session())
    return path.read_bytes()


def _write(tmp_path: Path, name: str, data: bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_intact_file_has_no_damage_note(tmp_path: Path, good_file: bytes) -> None:
    s = read_mcap(_write(tmp_path, "ok.mcap", good_file))
    assert len(s.primary_odometry()) == N
    assert not any("damaged" in n for n in s.notes)


@pytest.mark.parametrize("fraction", [0.5, 0.9])
def test_truncated_tail_is_salvaged(
    tmp_path: Path, good_file: bytes, fraction: float, caplog: pytest.LogCaptureFixture
) -> None:
    path = _write(tmp_path, "cut.mcap", good_file[: int(len(good_file) * fraction)])
    with caplog.at_level(logging.WARNING, logger="relocalize.io.mcap_scan"):
        s = read_mcap(path)
    odo = s.primary_odometry()
    assert 0 < len(odo) < N
    # What is recovered is an exact prefix of what was written.
    full = _session().primary_odometry()
    np.testing.assert_array_equal(odo.utime, full.utime[: len(odo)])
    np.testing.assert_array_equal(odo.pose, full.pose[: len(odo)])
    note = next(n for n in s.notes if "damaged MCAP file" in n)
    assert "recovered" in note and f"of {len(good_file[: int(len(good_file) * fraction)])}" in note
    assert any("damaged MCAP file" in r.message for r in caplog.records)
    with pytest.raises(InputFormatError, match="damaged_file=salvage"):
        read_mcap(path, config=McapReadConfig(damaged_file="error"))


def test_footer_removed_is_salvaged_in_full(tmp_path: Path, good_file: bytes) -> None:
    # Footer record (1 + 8 + 20 bytes) and closing magic (8) removed: a writer killed before finish().
    no_footer = good_file[: -(29 + 8)]
    s = read_mcap(_write(tmp_path, "nofooter.mcap", no_footer))
    assert len(s.primary_odometry()) == N
    assert any("damaged MCAP file (the file ends" in n for n in s.notes)


def test_corrupt_byte_skips_that_chunk_only(tmp_path: Path, good_file: bytes) -> None:
    import io

    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(good_file)).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 3
    chunk = summary.chunk_indexes[1]  # a byte in the middle of a middle chunk's compressed data
    data = bytearray(good_file)
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    s = read_mcap(_write(tmp_path, "flip.mcap", bytes(data)))
    odo = s.primary_odometry()
    assert 0 < len(odo) < N
    assert any("chunk(s) failed to decompress or their CRC" in n for n in s.notes)
    # Rows after the damaged chunk are still there.
    assert odo.utime[-1] == _session().primary_odometry().utime[-1]


def test_not_an_mcap_file(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="not an MCAP file") as e:
        read_mcap(_write(tmp_path, "text.mcap", b"utime,x,y\n1,2,3\n" * 10))
    assert "text.mcap" in str(e.value)


def test_empty_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="empty file"):
        read_mcap(_write(tmp_path, "empty.mcap", b""))
    with pytest.raises(MissingInputError, match="not found"):
        read_mcap(tmp_path / "absent.mcap")


def test_header_only_file_has_nothing_to_recover(tmp_path: Path, good_file: bytes) -> None:
    with pytest.raises(InputFormatError, match="nothing could be recovered"):
        read_mcap(_write(tmp_path, "head.mcap", good_file[:60]))


def test_unknown_schema_on_requested_topic(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("acme.Wheels", "jsonschema", b"{}")
        cid = w.register_channel("/wheels", "json", sid)
        w.add_message(cid, log_time=1000, publish_time=1000, data=json.dumps({"left": 1.0}).encode())
        w.finish()
    with pytest.raises(InputFormatError, match=r"/wheels.*acme\.Wheels"):
        read_mcap(path, odometry_topic="/wheels")
    with pytest.raises(MissingInputError, match=r"/odom.*/wheels \(acme\.Wheels\)"):
        read_mcap(path, odometry_topic="/odom")
    with pytest.raises(MissingInputError, match="no odometry topic"):
        read_mcap(path)


def test_malformed_project_message_names_topic_and_record(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "bad_json.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata(SESSION_METADATA, {"format": "relocalize-mcap", "world_frame": "ENU", "name": "x"})
        sid = w.register_schema(
            "relocalize.Odometry", "jsonschema", json.dumps(PROJECT_SCHEMAS["relocalize.Odometry"]).encode()
        )
        cid = w.register_channel("/relocalize/odometry", "json", sid)
        row = {
            "utime": 1,
            "kind": "absolute",
            "pose": {"x": 0.0, "y": 0.0, "theta": 0.0},
            "step_covariance": None,
        }
        w.add_message(cid, log_time=1000, publish_time=1000, data=json.dumps(row).encode())
        w.add_message(cid, log_time=2000, publish_time=2000, data=b'{"utime": 2, "kind": ')
        w.finish()
    with pytest.raises(InputFormatError, match="/relocalize/odometry") as e:
        read_mcap(path)
    assert e.value.record == 1


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_damage_raises_only_relocalize_errors(
    tmp_path: Path, good_file: bytes, data: st.DataObject
) -> None:
    kind = data.draw(st.sampled_from(["random", "prefix", "mutate", "splice"]))
    if kind == "random":
        blob = data.draw(st.binary(max_size=2000))
    elif kind == "prefix":
        blob = good_file[: data.draw(st.integers(0, len(good_file)))]
    elif kind == "mutate":
        buf = bytearray(good_file[:6000])
        for _ in range(data.draw(st.integers(1, 8))):
            buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.integers(0, 255))
        blob = bytes(buf)
    else:
        cut = data.draw(st.integers(8, 3000))
        blob = good_file[:cut] + data.draw(st.binary(min_size=1, max_size=500))
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(blob)
    try:
        s = read_mcap(path)
    except RelocalizeError:
        return
    # Whatever was read is a valid session whose rows are exact rows of the original.
    full = _session().primary_odometry()
    odo = s.primary_odometry()
    idx = np.searchsorted(full.utime, odo.utime)
    assert np.all(idx < N)
    np.testing.assert_array_equal(full.pose[idx], odo.pose)


@pytest.fixture(scope="module")
def raw_file(tmp_path_factory: pytest.TempPathFactory, good_file: bytes) -> bytes:
    """The good file re-chunked without compression or CRCs, so damage reaches the JSON decoding."""
    import io

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    reader = make_reader(io.BytesIO(good_file))
    out = io.BytesIO()
    w = Writer(out, compression=CompressionType.NONE, enable_crcs=False, chunk_size=4096)
    w.start()
    for m in reader.iter_metadata():
        w.add_metadata(m.name, m.metadata)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    for k, (schema, ch, msg) in enumerate(reader.iter_messages()):
        if k >= 400:
            break
        if schema.id not in schemas:
            schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
        if ch.id not in channels:
            channels[ch.id] = w.register_channel(
                ch.topic, ch.message_encoding, schemas[schema.id], ch.metadata
            )
        w.add_message(channels[ch.id], log_time=msg.log_time, publish_time=msg.publish_time, data=msg.data)
    w.finish()
    return out.getvalue()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_json_raises_only_relocalize_errors(
    tmp_path: Path, raw_file: bytes, data: st.DataObject
) -> None:
    buf = bytearray(raw_file)
    for _ in range(data.draw(st.integers(1, 6))):
        buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.integers(0, 255))
    path = tmp_path / "bad_json.mcap"
    path.write_bytes(bytes(buf))
    with contextlib.suppress(RelocalizeError):
        read_mcap(path)


def test_raw_file_is_readable_when_intact(tmp_path: Path, raw_file: bytes) -> None:
    s = read_mcap(_write(tmp_path, "raw.mcap", raw_file))
    assert 0 < len(s.primary_odometry()) < N and not any("damaged" in n for n in s.notes)
