"""The NCLT layout: the files' names and columns, and finding a session's files under a root.

File formats are those of docs/formats.md §1 (NCLT's own description, made exact): headerless comma CSV,
column 0 ``utime`` (int64 µs), 6-DoF rows ``x, y, z, roll, pitch, yaw``, covariances as the 21-entry
row-major upper triangle of a 6×6 in that order. A session's files are found by name anywhere under a root,
in any of the downloaders' layouts (:func:`find_files`, :func:`choose_session`); the reader is
:mod:`relocalize.io.nclt`, the writer :mod:`relocalize.io.nclt_write`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from relocalize.errors import InputFormatError, MissingInputError

POSE_COLUMNS: tuple[str, ...] = ("utime", "x", "y", "z", "roll", "pitch", "yaw")
_AXES6 = ("x", "y", "z", "r", "p", "h")
COV_COLUMNS: tuple[str, ...] = (
    "utime",
    *(f"c{_AXES6[i]}{_AXES6[j]}" for i in range(6) for j in range(i, 6)),
)

# docs/formats.md §1.2: CSV column 1 + 6i − i(i−1)/2 + (j − i) holds entry (i, j), i ≤ j, of the 6×6.
TRIU6_ROWS = np.array([i for i in range(6) for j in range(i, 6)])
TRIU6_COLS = np.array([j for i in range(6) for j in range(i, 6)])
PLANAR_INDEX = np.array([0, 1, 5])  # x, y, yaw of (x, y, z, roll, pitch, yaw)

ODOMETRY_100HZ = "odometry_mu_100hz.csv"
ODOMETRY_COV_100HZ = "odometry_cov_100hz.csv"
ODOMETRY_REL = "odometry_mu.csv"
ODOMETRY_COV_REL = "odometry_cov.csv"
_ODOMETRY_FILES = (ODOMETRY_100HZ, ODOMETRY_COV_100HZ, ODOMETRY_REL, ODOMETRY_COV_REL)
_NAMED = {
    "groundtruth": re.compile(r"groundtruth_(.+)\.csv"),
    "cov": re.compile(r"cov_(.+)\.csv"),
    "measurements": re.compile(r"measurements_(.+)\.csv"),
    "events": re.compile(r"events_(.+)\.csv"),
}
_DATE = re.compile(r"\d{4}-\d{2}-\d{2}")
_CAMERA_DIR = re.compile(r"Cam(\d)")
IMAGE_NAME = re.compile(r"(\d{1,18})\.tiff?")


@dataclass
class FoundFiles:
    """Files under a root, by session name (None: a file whose folder names no session)."""

    named: dict[str, dict[str, list[Path]]] = field(default_factory=dict)
    odometry: dict[str | None, dict[str, list[Path]]] = field(default_factory=dict)
    cameras: dict[str | None, dict[int, list[tuple[Path, list[str]]]]] = field(default_factory=dict)

    def sessions(self) -> set[str]:
        out: set[str] = set()
        for by_session in self.named.values():
            out |= set(by_session)
        out |= {s for s in self.odometry if s is not None}
        out |= {s for s in self.cameras if s is not None}
        return out


def _session_of_folder(folder: Path, suffix: str, container: str) -> str | None:
    """The session a folder holds: its name (less ``suffix``) if date-shaped or inside ``container``."""
    name = folder.name.removesuffix(suffix)
    if _DATE.fullmatch(name) or folder.parent.name == container:
        return name
    return None


def find_files(root: Path) -> FoundFiles:
    found = FoundFiles()
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        here = Path(dirpath)
        cam = _CAMERA_DIR.fullmatch(here.name)
        if cam is not None and here.parent.name == "lb3":
            session = _session_of_folder(here.parent.parent, "_lb3", "images")
            images = sorted(f for f in filenames if not f.startswith("."))
            found.cameras.setdefault(session, {}).setdefault(int(cam.group(1)), []).append((here, images))
            continue
        for name in filenames:
            if name in _ODOMETRY_FILES:
                session = _session_of_folder(here, "_sen", "sensor_data")
                found.odometry.setdefault(session, {}).setdefault(name, []).append(here / name)
                continue
            for kind, pattern in _NAMED.items():
                m = pattern.fullmatch(name)
                if m is not None:
                    found.named.setdefault(kind, {}).setdefault(m.group(1), []).append(here / name)
                    break
    return found


def one_path(paths: list[Path] | None, what: str) -> Path | None:
    if not paths:
        return None
    if len(paths) > 1:
        others = ", ".join(str(p) for p in paths[1:])
        raise InputFormatError(paths[0], f"{what} found more than once (also {others}); keep one copy")
    return paths[0]


def choose_session(root: Path, found: FoundFiles, date: str | None) -> str:
    sessions = sorted(found.sessions())
    unassigned = None in found.odometry or None in found.cameras
    if date is not None:
        if date not in sessions and not unassigned:
            have = ", ".join(sessions) if sessions else "none"
            raise MissingInputError(f"{root}: no files of session {date} (sessions found: {have})")
        return date
    if len(sessions) == 1:
        return sessions[0]
    if not sessions:
        if unassigned:
            raise MissingInputError(
                f"{root}: NCLT files found, but no file or folder names the session; give the session date"
            )
        raise MissingInputError(
            f"{root}: no NCLT session found (looked for groundtruth_<date>.csv, "
            f"sensor_data/<date>/{ODOMETRY_100HZ}, {ODOMETRY_REL}, images/<date>/lb3/Cam<k>)"
        )
    raise MissingInputError(
        f"{root}: several sessions found ({', '.join(sessions)}); choose one (--session DATE)"
    )
