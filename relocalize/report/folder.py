"""Reading a replay's output folder: whatever of its files are there, with a note for each one missing."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from relocalize.errors import InputFormatError, MissingInputError, RelocalizeError
from relocalize.io.csvfiles import read_estimates, read_events, read_measurements
from relocalize.io.tum import read_tum
from relocalize.report.metrics import leaves
from relocalize.types import Estimates, Events, Measurements, PoseSeries, Session


@dataclass(frozen=True)
class ReplayFolder:
    """What a replay's output folder holds; every part is optional except the folder itself."""

    path: Path
    estimates: Estimates | None = None
    online: PoseSeries | None = None
    smoothed: PoseSeries | None = None
    groundtruth: PoseSeries | None = None
    odometry: PoseSeries | None = None
    measurements: Measurements | None = None
    events: Events | None = None
    """The true teleports of the session (events of kind ``teleport…``); declared kidnaps are in
    ``estimates.status``."""
    metrics: Mapping[str, Any] = field(default_factory=dict)
    config_text: str | None = None
    world_frame: str = "NED"
    notes: tuple[str, ...] = ()

    @property
    def t0_utime(self) -> int:
        """The first utime (µs) of the ground truth, estimates or online trajectory, 0 when none: the
        origin of the report's time axes."""
        starts = [
            s.utime[0] for s in (self.groundtruth, self.estimates, self.online) if s is not None and len(s)
        ]
        return int(min(starts)) if starts else 0


def read_replay_folder(out_dir: str | Path) -> ReplayFolder:
    """Read whatever of a replay's outputs ``out_dir`` holds.

    Raises:
        MissingInputError: when the folder does not exist or holds none of the replay outputs.
        InputFormatError: when a file is present but malformed (naming the file and line).
    """
    root = Path(out_dir)
    if not root.is_dir():
        raise MissingInputError(f"{root}: no such folder (expected a replay's output folder)")
    notes: list[str] = []

    def tum(name: str) -> PoseSeries | None:
        p = root / name
        return read_tum(p) if p.is_file() else None

    estimates = read_estimates(root / "estimates.csv") if (root / "estimates.csv").is_file() else None
    online, smoothed = tum("trajectory_online.tum"), tum("trajectory_smoothed.tum")
    groundtruth, odometry = tum("groundtruth.tum"), tum("trajectory_odometry.tum")
    if estimates is None and online is None and smoothed is None:
        raise MissingInputError(
            f"{root}: none of estimates.csv, trajectory_online.tum, trajectory_smoothed.tum found; "
            "is this a replay's output folder?"
        )
    metrics: dict[str, Any] = {}
    if (root / "metrics.json").is_file():
        metrics = _read_metrics(root / "metrics.json")
    else:
        notes.append("metrics.json is absent: no metrics table from the replay.")
    config_text = None
    if (root / "config.toml").is_file():
        config_text = (root / "config.toml").read_text(encoding="utf-8")
    else:
        notes.append("config.toml is absent: the configuration of this run is unknown.")
    from_mcap = _McapContent(root / "replay.mcap", notes)
    measurements = _find_measurements(root, notes, from_mcap)
    events = _find_events(root, notes, from_mcap)
    frame = _find_world_frame(metrics, config_text)
    if frame is None:
        notes.append("The world frame is recorded neither in metrics.json nor in config.toml; NED assumed.")
        frame = "NED"
    return ReplayFolder(
        root,
        estimates,
        online,
        smoothed,
        groundtruth,
        odometry,
        measurements,
        teleports(events),
        metrics,
        config_text,
        frame,
        tuple(notes),
    )


class _McapContent:
    """The replay's MCAP, read once and only when a CSV beside it is missing."""

    def __init__(self, path: Path, notes: list[str]) -> None:
        self.path = path
        self.notes = notes
        self._session: Session | None = None
        self._tried = False

    def session(self) -> Session | None:
        if not self._tried:
            self._tried = True
            if self.path.is_file():
                from relocalize.io.mcap_read import read_mcap

                try:
                    self._session = read_mcap(self.path)
                except RelocalizeError as e:
                    self.notes.append(f"{self.path.name} could not be read: {e}")
        return self._session


def _find_measurements(root: Path, notes: list[str], from_mcap: _McapContent) -> Measurements | None:
    # a modes file (measurements.modes.csv) is read with its measurements, not one of them
    candidates = sorted(p for p in root.glob("measurements*.csv") if not p.name.endswith(".modes.csv"))
    if not candidates:
        session = from_mcap.session()
        if session is None or session.measurements is None:
            return None
        notes.append(f"Measurements read from {from_mcap.path.name} (no measurements CSV in the folder).")
        return session.measurements
    if len(candidates) > 1:
        notes.append(f"Several measurements files; {candidates[0].name} used.")
    return read_measurements(candidates[0]).measurements


def _find_events(root: Path, notes: list[str], from_mcap: _McapContent) -> Events | None:
    candidates = sorted(root.glob("events*.csv"))
    if not candidates:
        session = from_mcap.session()
        if session is None or session.events is None or len(session.events) == 0:
            return None
        notes.append(f"Events read from {from_mcap.path.name} (no events CSV in the folder).")
        return session.events
    if len(candidates) > 1:
        notes.append(f"Several events files; {candidates[0].name} used.")
    return read_events(candidates[0])


def teleports(events: Events | None) -> Events | None:
    """The true teleports among ``events`` (kinds ``teleport…``), not what the back end declared."""
    if events is None:
        return None
    keep = np.asarray([k.startswith("teleport") for k in events.kind], dtype=bool)
    if not np.any(keep):
        return None
    return Events(
        events.utime[keep],
        tuple(k for k, w in zip(events.kind, keep, strict=True) if w),
        events.pose_from[keep],
        events.pose_to[keep],
    )


def _find_world_frame(metrics: Mapping[str, Any], config_text: str | None) -> str | None:
    for path, value in leaves(metrics):
        if path and path[-1] == "world_frame" and value in ("NED", "ENU"):
            return str(value)
    if config_text:
        try:
            cfg = tomllib.loads(config_text)
        except tomllib.TOMLDecodeError:
            return None
        for path, value in leaves(cfg):
            if path and path[-1] == "world_frame" and value in ("NED", "ENU"):
                return str(value)
    return None


def _read_metrics(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise InputFormatError(path, f"not valid JSON: {e.msg}", line=e.lineno) from None
    if not isinstance(data, dict):
        raise InputFormatError(path, f"expected a JSON object at the top level, found {type(data).__name__}")
    return data
