"""KITTI odometry pose files (and their times files), read and written as planar trajectories.

One pose per line: the first three rows of the 4×4 camera-to-world matrix ``world_T_cam``, row-major —
``r00 r01 r02 tx r10 r11 r12 ty r20 r21 r22 tz``, 12 numbers separated by single spaces (as evo reads
them; ``#`` comments and blank lines skipped). The file has no times: they come from a separate times
file (KITTI's ``times.txt``: one time in seconds per line, one line per pose) or, when the user states
one, a period (pose i at i × period). Nothing is guessed: a file without either is refused.

KITTI poses are in camera axes (x right, y down, z forward), so the ground plane is x–z. The planar pose
is ``(X, Y, θ) = (tz, −tx, atan2(−r02, r22))``: X forward, Y left, θ the heading of the camera's forward
axis about the up axis (−y) — a right-handed planar frame. The height (ty) and any tilt are not part of
a planar pose and are dropped. Written back, a planar pose becomes ``t = (−Y, 0, X)`` and
``R = R_y(−θ)``, so a planar trajectory round-trips exactly (floats are written by ``repr``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError, DataError, InputFormatError
from relocalize.io.atomic import atomic_write
from relocalize.io.textio import check_increasing, parse_number, read_text, split_lines
from relocalize.io.tum import read_tum, seconds_text, utime_from_text
from relocalize.types import PoseSeries

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PoseFormat = Literal["auto", "tum", "kitti"]

_FIELDS = ("r00", "r01", "r02", "tx", "r10", "r11", "r12", "ty", "r20", "r21", "r22", "tz")
#: How far RᵀR may be from the identity: KITTI files print 7 significant digits.
_ORTHONORMAL_TOL = 1e-4
#: The camera's forward axis may be at most this far out of the ground plane for a planar heading.
_MAX_TILT_RAD = float(np.radians(60.0))


def planar_from_kitti(world_T_cam: FloatArray) -> FloatArray:
    """(N, 3) planar poses (X, Y, θ) = (tz, −tx, atan2(−r02, r22)) of (N, 3, 4) KITTI matrices."""
    m = np.asarray(world_T_cam, dtype=np.float64)
    return np.stack([m[:, 2, 3], -m[:, 0, 3], np.arctan2(-m[:, 0, 2], m[:, 2, 2])], axis=1)


def kitti_from_planar(pose: FloatArray) -> FloatArray:
    """(N, 3, 4) KITTI matrices of (N, 3) planar poses: t = (−Y, 0, X), R = R_y(−θ) (level camera)."""
    p = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    m = np.zeros((p.shape[0], 3, 4))
    m[:, 0, 0], m[:, 0, 2], m[:, 0, 3] = c, -s, -p[:, 1]
    m[:, 1, 1] = 1.0
    m[:, 2, 0], m[:, 2, 2], m[:, 2, 3] = s, c, p[:, 0]
    return m


def _check_rotation(path: Path, rotation: FloatArray, line: int) -> None:
    err = float(np.max(np.abs(rotation.T @ rotation - np.eye(3))))
    if err > _ORTHONORMAL_TOL or np.linalg.det(rotation) <= 0:
        raise InputFormatError(
            path,
            f"the 3x3 block is not a rotation (|RᵀR − I| = {err:.3g}, det {np.linalg.det(rotation):.6g}); "
            "expected 12 numbers 'r00 r01 r02 tx r10 r11 r12 ty r20 r21 r22 tz'",
            line=line,
        )
    tilt = float(np.arcsin(min(1.0, abs(rotation[1, 2]))))
    if tilt > _MAX_TILT_RAD:
        raise InputFormatError(
            path,
            f"the camera's forward axis is {np.degrees(tilt):.1f} degrees out of the x-z ground plane "
            f"(at most {np.degrees(_MAX_TILT_RAD):.0f}): no planar heading",
            line=line,
        )


def _single_spaced(path: Path, raw: str, line: int, expected: str) -> list[str]:
    for bad, name in (("\t", "a tab"), (",", "a comma"), ("  ", "a double space")):
        if bad in raw:
            raise InputFormatError(path, f"{name}; expected {expected} separated by single spaces", line=line)
    return raw.split(" ")


def read_kitti_matrices(path: str | Path) -> tuple[FloatArray, IntArray]:
    """The (N, 3, 4) ``world_T_cam`` matrices of a KITTI pose file and the line of each.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: not 12 fields separated by single spaces, a non-numeric or
            non-finite number, a 3×3 block that is not a rotation, a camera tilted more than 60° out of
            the ground plane, or a file without poses.
    """
    p = Path(path)
    rows: list[list[float]] = []
    lines: list[int] = []
    for i, raw in enumerate(split_lines(read_text(p, "KITTI pose file")), start=1):
        if raw.startswith("#") or raw == "":
            continue
        fields = _single_spaced(p, raw, i, "12 numbers")
        if len(fields) != 12 or "" in fields:
            raise InputFormatError(
                p,
                f"expected 12 numbers 'r00 r01 r02 tx r10 r11 r12 ty r20 r21 r22 tz' separated by single "
                f"spaces, found {len(fields)}",
                line=i,
            )
        values = [parse_number(p, f, i, name) for f, name in zip(fields, _FIELDS, strict=True)]
        if not all(np.isfinite(values)):
            raise InputFormatError(p, "expected finite numbers", line=i)
        _check_rotation(p, np.asarray(values).reshape(3, 4)[:, :3], i)
        rows.append(values)
        lines.append(i)
    if not rows:
        raise InputFormatError(p, "no poses; expected lines of 12 numbers (3x4 [R|t], row-major)")
    return np.asarray(rows).reshape(-1, 3, 4), np.asarray(lines, dtype=np.int64)


def read_kitti_times(path: str | Path) -> IntArray:
    """A KITTI times file: one time in seconds per line (fixed or scientific notation), as (N,) int64 µs.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: not one number, times not strictly increasing, no times.
    """
    p = Path(path)
    utimes: list[int] = []
    lines: list[int] = []
    for i, raw in enumerate(split_lines(read_text(p, "KITTI times file")), start=1):
        if raw.startswith("#") or raw.strip() == "":
            continue
        field = raw.strip()
        if " " in field or "\t" in field or "," in field:
            raise InputFormatError(p, f"expected one time in seconds per line, found {raw!r}", line=i)
        utimes.append(utime_from_text(p, field, i))
        lines.append(i)
    if not utimes:
        raise InputFormatError(p, "no times; expected one time in seconds per line")
    utime = np.asarray(utimes, dtype=np.int64)
    bad = np.flatnonzero(np.diff(utime) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        check_increasing(p, utime[k - 1 : k + 1], first_line=lines[k] - 1)
    return utime


def read_kitti(
    path: str | Path, *, times: str | Path | None = None, period_s: float | None = None
) -> PoseSeries:
    """Read a KITTI pose file as planar poses (see the module docstring for the axes).

    Args:
        path: the pose file.
        times: its times file (one line per pose).
        period_s: without ``times``, pose i is at i × period_s seconds.

    Raises:
        ConfigError: neither or both of ``times`` and ``period_s``; a period that is not positive.
        MissingInputError / InputFormatError: from the readers, naming file and line; a times file whose
            number of times is not the number of poses.
    """
    p = Path(path)
    if (times is None) == (period_s is None):
        raise ConfigError(
            f"{p}: a KITTI pose file has no times; give its times file (--times FILE, KITTI's times.txt) "
            "or a period (--period S: pose i at i × S seconds)"
            if times is None
            else f"{p}: give a times file or a period, not both"
        )
    matrices, _ = read_kitti_matrices(p)
    n = matrices.shape[0]
    if times is not None:
        utime = read_kitti_times(times)
        if utime.size != n:
            raise InputFormatError(
                times, f"{utime.size} times for the {n} poses of {p.name} (expected one time per pose)"
            )
    else:
        assert period_s is not None  # checked above
        if not (np.isfinite(period_s) and period_s > 0):
            raise ConfigError(f"the KITTI period must be a positive number of seconds, got {period_s}")
        utime = np.round(np.arange(n) * period_s * 1e6).astype(np.int64)
    return PoseSeries(utime, planar_from_kitti(matrices), name=p.name)


def write_kitti(path: str | Path, series: PoseSeries, *, times: str | Path | None = None) -> None:
    """Write ``series`` as a KITTI pose file (atomic) and, when ``times`` is given, its times file.

    Each planar pose is a level camera at height 0 (t = (−Y, 0, X), R = R_y(−θ)); times are written as
    ``<seconds>.<6 digits>``, so a round trip is exact to the microsecond.

    Raises:
        DataError: an empty series.
    """
    if len(series) == 0:
        raise DataError(f"{series.name}: cannot write an empty trajectory to a KITTI file")
    matrices = kitti_from_planar(series.pose).reshape(-1, 12)
    with atomic_write(path) as f:
        for row in matrices:
            f.write(" ".join(repr(float(v)) for v in row) + "\n")
    if times is not None:
        with atomic_write(times) as f:
            for u in series.utime:
                f.write(seconds_text(int(u)) + "\n")


def detect_format(path: str | Path) -> Literal["tum", "kitti"]:
    """``"tum"`` or ``"kitti"`` by the field count of the first pose line: 8 (TUM) or 12 (KITTI).

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: no pose line, or one of another field count (naming the line).
    """
    p = Path(path)
    for i, raw in enumerate(split_lines(read_text(p, "trajectory file")), start=1):
        if raw.startswith("#") or raw.strip() == "":
            continue
        n = len(raw.split())
        if n == 8:
            return "tum"
        if n == 12:
            return "kitti"
        raise InputFormatError(
            p,
            f"expected a TUM line (8 fields 't tx ty tz qx qy qz qw') or a KITTI line (12 numbers, 3x4 "
            f"[R|t] row-major), found {n} fields",
            line=i,
        )
    raise InputFormatError(p, "no poses; expected TUM (8 fields) or KITTI (12 numbers) lines")


def read_pose_file(
    path: str | Path,
    pose_format: PoseFormat = "auto",
    *,
    times: str | Path | None = None,
    period_s: float | None = None,
) -> PoseSeries:
    """A trajectory file, TUM or KITTI (by ``pose_format``, or detected by its shape under ``"auto"``).

    ``times`` and ``period_s`` apply to a KITTI file only (see :func:`read_kitti`); for a TUM file,
    which carries its own times, they are ignored.
    """
    kind = detect_format(path) if pose_format == "auto" else pose_format
    if kind == "tum":
        return read_tum(path)
    if kind == "kitti":
        return read_kitti(path, times=times, period_s=period_s)
    raise ConfigError(f"unknown trajectory format {pose_format!r}; expected auto, tum or kitti")
