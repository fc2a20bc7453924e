"""TUM trajectory files in evo's exact format (spec/formats.md §3.1).

One pose per line: ``t tx ty tz qx qy qz qw`` — 8 fields separated by single spaces, ``t`` in seconds,
the quaternion stored x y z w. Planar poses are written with z = 0 and the quaternion of a rotation by θ
about the world frame's z axis (the log's own frame: NED for NCLT, ENU for ROS 2). Times are written as
``<seconds>.<6 digits>`` from the integer microseconds, so a round trip is exact to the microsecond.
"""

from __future__ import annotations

import re
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from relocalize.errors import DataError, InputFormatError
from relocalize.geometry import quaternion_from_yaw, yaw_from_quaternion
from relocalize.io.atomic import atomic_write
from relocalize.io.textio import check_increasing, parse_number, read_text, split_lines
from relocalize.types import PoseSeries

_FIELDS = ("t", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
_MICRO = Decimal(1_000_000)
_FIXED = re.compile(r"(-?)(\d+)\.(\d{6})")


def seconds_text(utime: int) -> str:
    """Integer µs as ``<seconds>.<6 digits>`` (exact)."""
    sign = "-" if utime < 0 else ""
    sec, micro = divmod(abs(utime), 1_000_000)
    return f"{sign}{sec}.{micro:06d}"


def utime_from_text(path: Path, field: str, line: int) -> int:
    """A time field in seconds (fixed or scientific notation) as integer µs, rounded half to even."""
    m = _FIXED.fullmatch(field)
    if m is not None:
        value = int(m.group(2)) * 1_000_000 + int(m.group(3))
        return -value if m.group(1) else value
    parse_number(path, field, line, "t")
    try:
        d = Decimal(field)
    except InvalidOperation:
        raise InputFormatError(path, f"column t: expected seconds, found {field!r}", line=line) from None
    if not d.is_finite() or abs(d) > Decimal(2**53) / _MICRO:
        raise InputFormatError(
            path, f"column t: expected a finite time in seconds, found {field!r}", line=line
        )
    return int((d * _MICRO).to_integral_value(rounding=ROUND_HALF_EVEN))


def write_tum(path: str | Path, series: PoseSeries) -> None:
    """Write ``series`` as a TUM file (atomic), one line per pose, z = 0, rotation by θ about z.

    Raises:
        DataError: an empty series (evo cannot read an empty TUM file).
    """
    if len(series) == 0:
        raise DataError(f"{series.name}: cannot write an empty trajectory to a TUM file")
    q = quaternion_from_yaw(series.pose[:, 2])
    with atomic_write(path) as f:
        for k in range(len(series)):
            x, y = float(series.pose[k, 0]), float(series.pose[k, 1])
            f.write(
                f"{seconds_text(int(series.utime[k]))} {x!r} {y!r} 0.0 0.0 0.0 "
                f"{float(q[k, 2])!r} {float(q[k, 3])!r}\n"
            )


def read_tum(path: str | Path) -> PoseSeries:
    """Read a TUM file as planar poses: (tx, ty) and the heading of the quaternion (the azimuth of the
    body x axis); tz and any tilt are not part of a planar pose and are dropped.

    Lines starting with ``#`` are comments; a UTF-8 BOM is skipped; blank lines are skipped.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: not exactly 8 fields separated by single spaces (double
            spaces, tabs, commas and trailing spaces are refused, as evo refuses them), a non-numeric or
            non-finite field, a quaternion that is not of unit length, times not strictly increasing, or
            a file without poses.
    """
    p = Path(path)
    rows: list[list[float]] = []
    utimes: list[int] = []
    line_of: list[int] = []
    for i, raw in enumerate(split_lines(read_text(p, "TUM file")), start=1):
        if raw.startswith("#") or raw == "":
            continue
        for bad, name in (("\t", "a tab"), (",", "a comma"), ("  ", "a double space")):
            if bad in raw:
                raise InputFormatError(p, f"{name}; expected 8 fields separated by single spaces", line=i)
        fields = raw.split(" ")
        if len(fields) != 8 or "" in fields:
            raise InputFormatError(
                p,
                f"expected 8 fields 't tx ty tz qx qy qz qw' separated by single spaces, found {len(fields)}",
                line=i,
            )
        utimes.append(utime_from_text(p, fields[0], i))
        values = [parse_number(p, f, i, name) for f, name in zip(fields[1:], _FIELDS[1:], strict=True)]
        if not all(np.isfinite(values)):
            raise InputFormatError(p, "expected finite numbers", line=i)
        norm = float(np.linalg.norm(values[3:]))
        if abs(norm - 1.0) > 1e-6:
            raise InputFormatError(p, f"quaternion qx qy qz qw has norm {norm:.9g}, expected 1", line=i)
        rows.append(values)
        line_of.append(i)
    if not rows:
        raise InputFormatError(p, "no poses; expected lines 't tx ty tz qx qy qz qw'")
    utime = np.asarray(utimes, dtype=np.int64)
    lines = np.asarray(line_of, dtype=np.int64)
    step_bad = np.flatnonzero(np.diff(utime) <= 0)
    if step_bad.size:
        i = int(step_bad[0]) + 1
        check_increasing(p, utime[i - 1 : i + 1], first_line=int(lines[i]) - 1)
    table = np.asarray(rows)
    theta = yaw_from_quaternion(table[:, 3], table[:, 4], table[:, 5], table[:, 6])
    pose = np.stack([table[:, 0], table[:, 1], theta], axis=1)
    return PoseSeries(utime, pose, name=p.name)
