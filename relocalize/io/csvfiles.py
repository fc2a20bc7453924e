"""The project's own CSV files: measurements, estimates, events, and relocalizer prediction files.

Schemas (docs/architecture.md; docs/formats.md):

- measurements: ``utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt`` — pose in the world frame (m, rad), covariance
  in **world axes** as the upper triangle of the (x, y, θ) 3×3 (m², m·rad, rad²). ``theta, cxt, cyt, ctt``
  are empty for a position-only measurement; a row with all its covariance fields empty takes a configured
  fallback covariance (counted and reported). Multimodal measurements carry their modes in a file beside
  it (``measurement_modes_<date>.csv``, :mod:`relocalize.io.measurement_modes`).
- estimates: ``utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt,status,mode`` — the online estimate and its
  marginal covariance in world axes; pose and covariance fields empty where no estimate exists; ``mode``
  the measurement's mode the estimate used (0 for a single-mode measurement, −1 for none). Files without
  the ``mode`` column (written before it existed) read with ``mode`` None. A replay with measurement
  trust on adds ``trust_position,trust_heading``: the factors on the frame's stated position and heading
  covariance (variance units, 1 unchanged).
- events: ``utime,kind,x_from,y_from,theta_from,x_to,y_to,theta_to``.

Floats are written with Python's ``repr`` (the shortest text that reads back exactly), so every
write → read round trip is exact. Writes are atomic.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from relocalize.errors import ConfigError, DataError, InputFormatError
from relocalize.geometry import is_psd
from relocalize.io.atomic import atomic_write
from relocalize.io.measurement_modes import (
    measurement_modes_path,
    read_measurement_modes,
    write_measurement_modes,
)
from relocalize.io.textio import (
    float_column,
    format_float,
    read_header_table,
    read_text,
    require_finite,
    require_psd,
    split_lines,
    utime_fields,
)
from relocalize.types import (
    MAX_MEASUREMENT_COORDINATE_M,
    MEASUREMENT_STATUSES,
    MIN_MEASUREMENT_VARIANCE,
    Estimates,
    Events,
    Measurements,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

MEASUREMENTS_HEADER: tuple[str, ...] = ("utime", "x", "y", "theta", "cxx", "cxy", "cxt", "cyy", "cyt", "ctt")
ESTIMATES_HEADER: tuple[str, ...] = (*MEASUREMENTS_HEADER, "status")
#: The estimates header with the ``mode`` column (what the replay writes).
ESTIMATES_MODE_HEADER: tuple[str, ...] = (*ESTIMATES_HEADER, "mode")
#: ... and with the measurement trust's factors (what a replay with ``[trust]`` on writes).
ESTIMATES_TRUST_HEADER: tuple[str, ...] = (*ESTIMATES_MODE_HEADER, "trust_position", "trust_heading")
EVENTS_HEADER: tuple[str, ...] = (
    "utime",
    "kind",
    "x_from",
    "y_from",
    "theta_from",
    "x_to",
    "y_to",
    "theta_to",
)

# Upper triangle of a 3×3, row-major: (0,0) (0,1) (0,2) (1,1) (1,2) (2,2) ↔ cxx cxy cxt cyy cyt ctt.
_TRIU_ROWS = np.array([0, 0, 0, 1, 1, 2])
_TRIU_COLS = np.array([0, 1, 2, 1, 2, 2])
_POSITION_ENTRIES = np.array([0, 1, 3])  # cxx, cxy, cyy
_HEADING_ENTRIES = np.array([2, 4, 5])  # cxt, cyt, ctt


def _covariance_from_triu(triu: FloatArray) -> FloatArray:
    """(N, 6) upper triangles → (N, 3, 3) symmetric matrices (NaN entries stay NaN)."""
    cov = np.empty((triu.shape[0], 3, 3))
    cov[:, _TRIU_ROWS, _TRIU_COLS] = triu
    cov[:, _TRIU_COLS, _TRIU_ROWS] = triu
    return cov


def _triu_from_covariance(cov: FloatArray) -> FloatArray:
    return cov[:, _TRIU_ROWS, _TRIU_COLS]


@dataclass(frozen=True)
class MeasurementsFile:
    """What :func:`read_measurements` found.

    Attributes:
        measurements: the rows, covariance in world axes.
        fallback_rows: how many rows had empty covariance fields and took the fallback covariance.
        position_only_rows: how many rows have no heading.
        notes: one line per decision taken, for ``Session.notes`` and reports.
        modes_path: the modes file read into ``measurements.modes``, or None (none there, or ignored).
    """

    measurements: Measurements
    fallback_rows: int
    position_only_rows: int
    notes: tuple[str, ...]
    modes_path: Path | None = None


def _parse_floats(
    path: Path, columns: list[list[str]], header: tuple[str, ...], first_line: int, names: tuple[str, ...]
) -> FloatArray:
    """Float columns ``names`` (empty fields → NaN) as an (N, len(names)) array."""
    idx = {h: i for i, h in enumerate(header)}
    cols = [float_column(path, columns[idx[n]], n, first_line=first_line, allow_empty=True) for n in names]
    return np.stack(cols, axis=1) if cols[0].size else np.zeros((0, len(names)))


def _check_all_or_none(
    path: Path, block: FloatArray, names: tuple[str, ...], lines: NDArray[np.int64], why: str
) -> NDArray[np.bool_]:
    """(N,) True where every field of ``block`` (N, k) is given; an error where only some are."""
    given = np.isfinite(block)
    partial = np.flatnonzero(given.any(axis=1) & ~given.all(axis=1))
    if partial.size:
        i = int(partial[0])
        empty = [n for n, g in zip(names, given[i], strict=True) if not g]
        raise InputFormatError(
            path,
            f"{why}: fields {','.join(names)} must be all given or all empty; empty: {','.join(empty)}",
            line=int(lines[i]),
        )
    return np.asarray(given.all(axis=1))


def _check_coordinates(path: Path, pose: FloatArray, lines: NDArray[np.int64]) -> None:
    """Refuse an x or y beyond ±MAX_MEASUREMENT_COORDINATE_M (a corrupt field, not a position)."""
    far = np.abs(pose[:, :2]) > MAX_MEASUREMENT_COORDINATE_M
    rows = np.flatnonzero(far.any(axis=1))
    if rows.size:
        i = int(rows[0])
        col = 0 if far[i, 0] else 1
        raise InputFormatError(
            path,
            f"column {'xy'[col]}: {pose[i, col]:g} m is beyond ±{MAX_MEASUREMENT_COORDINATE_M:g} m, the "
            "largest plausible coordinate (a corrupt field?)",
            line=int(lines[i]),
        )


def _check_positive_definite(
    path: Path, measurements: Measurements, rows: NDArray[np.bool_], lines: NDArray[np.int64]
) -> None:
    """Refuse a covariance (of the ``rows`` that gave one) with an eigenvalue below
    MIN_MEASUREMENT_VARIANCE: zero, −0.0 or 1e-300 is a missing uncertainty, not a confident one."""
    w = measurements.smallest_variance()
    bad = np.flatnonzero(rows & ~(w >= MIN_MEASUREMENT_VARIANCE))
    if bad.size == 0:
        return
    i = int(bad[0])
    c = measurements.covariance[i]
    fields = "cxx,cyy,ctt" if measurements.has_heading[i] else "cxx,cyy"
    diagonal = ",".join(f"{v:g}" for v in np.diagonal(c)[: len(fields.split(","))])
    raise InputFormatError(
        path,
        f"covariance is not positive definite: smallest eigenvalue {w[i]:g} is below "
        f"{MIN_MEASUREMENT_VARIANCE:g} (σ 1 µm or 1 µrad; {fields} = {diagonal}); give the row its real "
        "covariance, or leave its covariance fields empty to take the configured fallback covariance",
        line=int(lines[i]),
    )


def read_measurements(
    path: str | Path, *, fallback_covariance: ArrayLike | None = None, read_modes: bool = True
) -> MeasurementsFile:
    """Read a measurements CSV (``utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt``) and, when there is one
    beside it (:func:`~relocalize.io.measurement_modes.measurement_modes_path`), its modes file.

    Args:
        path: the file.
        fallback_covariance: (3, 3) world-axes covariance (m², rad²) for rows whose covariance fields are
            all empty; a position-only row takes its 2×2 position block. None: such rows are errors.
        read_modes: False: leave a modes file unread (``measurements.modes`` None, a note says so).

    Returns:
        The measurements with the count of rows that took the fallback.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: wrong header or field count, non-numeric or non-finite
            values, x or y beyond ±MAX_MEASUREMENT_COORDINATE_M (1e8 m), times not strictly increasing,
            a partly filled covariance or pose, heading covariance on a position-only row, a covariance
            that is not PSD or has an eigenvalue below MIN_MEASUREMENT_VARIANCE (1e-12: zero, −0.0,
            1e-300), or empty covariance fields without a fallback; in the modes file, as
            :func:`~relocalize.io.measurement_modes.read_measurement_modes` says.
        ConfigError: a fallback covariance that is not positive definite in the same sense.
    """
    p = Path(path)
    columns, first = read_header_table(p, MEASUREMENTS_HEADER, "measurements file")
    utime = utime_fields(p, columns[0], first_line=first)
    n = utime.shape[0]
    lines = np.arange(first, first + n, dtype=np.int64)
    pose = _parse_floats(p, columns, MEASUREMENTS_HEADER, first, ("x", "y", "theta"))
    triu = _parse_floats(p, columns, MEASUREMENTS_HEADER, first, MEASUREMENTS_HEADER[4:])
    missing_xy = np.flatnonzero(~np.isfinite(pose[:, :2]).all(axis=1))
    if missing_xy.size:
        raise InputFormatError(p, "x and y must be given on every row", line=int(lines[missing_xy[0]]))
    _check_coordinates(p, pose, lines)
    has_heading = np.isfinite(pose[:, 2])
    pos_given = _check_all_or_none(p, triu[:, _POSITION_ENTRIES], ("cxx", "cxy", "cyy"), lines, "covariance")
    head_given = np.isfinite(triu[:, _HEADING_ENTRIES]).any(axis=1)
    bad = np.flatnonzero(~has_heading & head_given)
    if bad.size:
        raise InputFormatError(
            p, "position-only row (theta empty) must leave cxt,cyt,ctt empty", line=int(lines[bad[0]])
        )
    _check_all_or_none(
        p, triu[has_heading], MEASUREMENTS_HEADER[4:], lines[has_heading], "covariance of a full-pose row"
    )
    use_fallback = ~pos_given
    fallback_rows = int(use_fallback.sum())
    cov = _covariance_from_triu(triu)
    if fallback_rows:
        if fallback_covariance is None:
            i = int(np.flatnonzero(use_fallback)[0])
            raise InputFormatError(
                p, "empty covariance fields and no fallback covariance configured", line=int(lines[i])
            )
        cov[use_fallback] = _fallback(fallback_covariance)
    cov[~has_heading, 2, :] = np.nan
    cov[~has_heading, :, 2] = np.nan
    given = ~use_fallback
    require_psd(p, cov[given & has_heading], lines=lines[given & has_heading], what="covariance")
    po = given & ~has_heading
    require_psd(p, cov[po][:, :2, :2], lines=lines[po], what="position covariance")
    meas = Measurements(utime, pose, cov, name=p.name)
    _check_positive_definite(p, meas, given, lines)
    notes = [f"{p.name}: {n} measurements, {int((~has_heading).sum())} position-only"]
    if fallback_rows:
        notes.append(
            f"{p.name}: {fallback_rows} rows had an empty covariance and took the fallback covariance"
        )
    modes_file, read_from = measurement_modes_path(p), None
    if modes_file.is_file() and not read_modes:
        notes.append(f"{p.name}: the modes file {modes_file.name} was not read (asked to ignore it)")
    elif modes_file.is_file():
        modes = read_measurement_modes(modes_file, meas)
        meas = Measurements(utime, pose, cov, name=p.name, modes=modes)
        multi = int((modes.count(n) > 1).sum())
        notes.append(
            f"{p.name}: {len(modes)} modes from {modes_file.name}, {multi} measurements with several"
        )
        read_from = modes_file
    return MeasurementsFile(meas, fallback_rows, int((~has_heading).sum()), tuple(notes), read_from)


def _fallback(covariance: ArrayLike) -> FloatArray:
    fb = np.asarray(covariance, dtype=np.float64)
    if fb.shape != (3, 3) or not np.all(np.isfinite(fb)):
        raise ConfigError(f"fallback covariance must be a finite 3×3 matrix, got shape {fb.shape}")
    if not bool(is_psd(fb)):
        raise ConfigError("fallback covariance must be symmetric positive semi-definite")
    for block, what in ((fb[:2, :2], "position block"), (fb, "3×3")):
        w = float(np.linalg.eigvalsh(0.5 * (block + block.T))[0])
        if not w >= MIN_MEASUREMENT_VARIANCE:
            raise ConfigError(
                f"fallback covariance: its {what} is not positive definite (smallest eigenvalue {w:g} "
                f"< {MIN_MEASUREMENT_VARIANCE:g}); give sigmas of at least 1e-6 m and rad"
            )
    return fb


def _row_text(values: FloatArray) -> list[str]:
    return [format_float(float(v)) for v in values]


def write_measurements(path: str | Path, measurements: Measurements) -> None:
    """Write ``measurements`` as a measurements CSV (atomic); position-only rows leave theta, cxt, cyt
    and ctt empty. Their modes, when not None, go to the modes file beside it (atomic, written first);
    without modes a modes file left there by an earlier write is removed, so that it is not read back
    as these measurements'. Reads back exactly with :func:`read_measurements`."""
    modes_path = measurement_modes_path(path)
    if measurements.modes is not None:
        write_measurement_modes(modes_path, measurements)
    elif modes_path.is_file():
        log.info("removing %s: the measurements written to %s carry no modes", modes_path, path)
        modes_path.unlink()
    triu = _triu_from_covariance(measurements.covariance)
    with atomic_write(path) as f:
        f.write(",".join(MEASUREMENTS_HEADER) + "\n")
        for k in range(len(measurements)):
            fields = [str(int(measurements.utime[k])), *_row_text(measurements.pose[k]), *_row_text(triu[k])]
            f.write(",".join(fields) + "\n")


def read_estimates(path: str | Path) -> Estimates:
    """Read an estimates CSV (``utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt,status[,mode]``).

    Rows without an estimate have empty pose and covariance fields (NaN in the result). Without the
    ``mode`` column the result's ``mode`` is None.

    Raises:
        MissingInputError / InputFormatError as :func:`read_measurements`, plus an unknown status, a
        covariance without a pose, or a mode that is not an integer ≥ −1.
    """
    p = Path(path)
    first_line = next(iter(split_lines(read_text(p, "estimates file"))), "").strip()
    header = next(
        (h for h in (ESTIMATES_TRUST_HEADER, ESTIMATES_MODE_HEADER) if first_line == ",".join(h)),
        ESTIMATES_HEADER,
    )
    columns, first = read_header_table(p, header, "estimates file")
    utime = utime_fields(p, columns[0], first_line=first)
    lines = np.arange(first, first + utime.shape[0], dtype=np.int64)
    pose = _parse_floats(p, columns, ESTIMATES_HEADER, first, ("x", "y", "theta"))
    triu = _parse_floats(p, columns, ESTIMATES_HEADER, first, ESTIMATES_HEADER[4:10])
    has_pose = _check_all_or_none(p, pose, ("x", "y", "theta"), lines, "pose")
    has_cov = _check_all_or_none(p, triu, ESTIMATES_HEADER[4:10], lines, "covariance")
    bad = np.flatnonzero(has_cov & ~has_pose)
    if bad.size:
        raise InputFormatError(
            p, "a covariance is given on a row without an estimate", line=int(lines[bad[0]])
        )
    status = tuple(s.strip() for s in columns[10])
    for i, s in enumerate(status):
        if s not in MEASUREMENT_STATUSES:
            raise InputFormatError(
                p,
                f"column status: expected one of {','.join(MEASUREMENT_STATUSES)}, found {s!r}",
                line=int(lines[i]),
            )
    cov = _covariance_from_triu(triu)
    require_psd(p, cov[has_cov], lines=lines[has_cov], what="covariance")
    mode = _mode_column(p, columns[11], lines) if len(header) > 11 else None
    trust = None
    if len(header) > 12:
        trust = _parse_floats(p, columns, header, first, ("trust_position", "trust_heading"))
        bad = np.flatnonzero(~np.all(np.isfinite(trust) & (trust > 0), axis=1))
        if bad.size:
            raise InputFormatError(
                p, "columns trust_position, trust_heading: expected numbers > 0", line=int(lines[bad[0]])
            )
    return Estimates(utime, pose, cov, status, name=p.name, mode=mode, trust=trust)


def _mode_column(path: Path, fields: list[str], lines: NDArray[np.int64]) -> NDArray[np.int64]:
    out = np.empty(len(fields), dtype=np.int64)
    for i, field in enumerate(fields):
        text = field.strip()
        if not re.fullmatch(r"-1|0|[1-9][0-9]*", text):
            raise InputFormatError(
                path, f"column mode: expected an integer ≥ -1, found {text!r}", line=int(lines[i])
            )
        out[i] = int(text)
    return out


def write_estimates(path: str | Path, estimates: Estimates) -> None:
    """Write ``estimates`` as an estimates CSV (atomic); NaN fields are written empty. The ``mode``
    column is written when ``estimates.mode`` is recorded (not None)."""
    triu = _triu_from_covariance(estimates.covariance)
    mode, trust = estimates.mode, estimates.trust
    if trust is not None and mode is None:
        mode = np.full(len(estimates), -1, dtype=np.int64)
    header = ESTIMATES_HEADER if mode is None else ESTIMATES_MODE_HEADER
    with atomic_write(path) as f:
        f.write(",".join(header if trust is None else ESTIMATES_TRUST_HEADER) + "\n")
        for k in range(len(estimates)):
            m = None if mode is None else int(mode[k])
            line = _estimate_line(int(estimates.utime[k]), estimates.pose[k], triu[k], estimates.status[k], m)
            if trust is not None:
                line = line[:-1] + f",{float(trust[k, 0])!r},{float(trust[k, 1])!r}\n"
            f.write(line)


def _estimate_line(utime: int, pose: FloatArray, triu: FloatArray, status: str, mode: int | None) -> str:
    fields = [str(utime), *_row_text(pose), *_row_text(triu), status]
    if mode is not None:
        fields.append(str(mode))
    return ",".join(fields) + "\n"


class EstimatesJournal:
    """An estimates CSV written one row at a time while a replay runs, so that an interruption loses
    at most the rows since the last flush (every ``flush_every`` rows). Same format as
    :func:`write_estimates`; the replay's final ``estimates.csv`` is still written atomically at the end,
    and the journal is then removed (:meth:`discard`). After a crash its last line may be incomplete.
    """

    def __init__(self, path: str | Path, *, flush_every: int = 200) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8", newline="")
        self._file.write(",".join(ESTIMATES_MODE_HEADER) + "\n")
        self._flush_every = max(1, flush_every)
        self._rows = 0

    def append(
        self, utime: int, pose: FloatArray, covariance: FloatArray, status: str, mode: int = -1
    ) -> None:
        """One frame: pose (3,), world-axes covariance (3, 3) (NaN rows are written empty), the mode used."""
        triu = _triu_from_covariance(np.asarray(covariance, dtype=np.float64)[None])[0]
        self._file.write(_estimate_line(utime, np.asarray(pose, dtype=np.float64), triu, status, int(mode)))
        self._rows += 1
        if self._rows % self._flush_every == 0:
            self._file.flush()
            os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()

    def discard(self) -> None:
        """Close and remove the journal (the complete estimates.csv has been written)."""
        self.close()
        self.path.unlink(missing_ok=True)


_KIND = re.compile(r"[A-Za-z0-9_.:/+-]+")


def read_events(path: str | Path) -> Events:
    """Read an events CSV (``utime,kind,x_from,y_from,theta_from,x_to,y_to,theta_to``); times
    non-decreasing, poses in the world frame (m, rad).

    Raises:
        MissingInputError / InputFormatError naming the line.
    """
    p = Path(path)
    columns, first = read_header_table(p, EVENTS_HEADER, "events file")
    utime = utime_fields(p, columns[0], first_line=first, strict=False)
    kinds = tuple(k.strip() for k in columns[1])
    for i, k in enumerate(kinds):
        if _KIND.fullmatch(k) is None:
            raise InputFormatError(
                p, f"column kind: expected a word such as 'teleport', found {k!r}", line=first + i
            )
    values = [float_column(p, columns[j], EVENTS_HEADER[j], first_line=first) for j in range(2, 8)]
    table = np.stack(values, axis=1) if utime.size else np.zeros((0, 6))
    require_finite(p, table, EVENTS_HEADER[2:], first_line=first)
    return Events(utime, kinds, table[:, :3], table[:, 3:])


def write_events(path: str | Path, events: Events) -> None:
    """Write ``events`` as an events CSV (atomic)."""
    for k in events.kind:
        if _KIND.fullmatch(k) is None:
            raise DataError(f"events: kind {k!r} cannot be written (letters, digits and _.:/+- only)")
    with atomic_write(path) as f:
        f.write(",".join(EVENTS_HEADER) + "\n")
        for i in range(len(events)):
            fields = [
                str(int(events.utime[i])),
                events.kind[i],
                *_row_text(events.pose_from[i]),
                *_row_text(events.pose_to[i]),
            ]
            f.write(",".join(fields) + "\n")


def _check_prediction_sigma(sigma: float, name: str, unit: str) -> None:
    """A fixed σ of every prediction: at least √MIN_MEASUREMENT_VARIANCE (1e-6) — a smaller one squares
    to a covariance the back end would floor unannounced — and at most MAX_MEASUREMENT_COORDINATE_M."""
    low = float(np.sqrt(MIN_MEASUREMENT_VARIANCE))
    if not (np.isfinite(sigma) and low <= sigma <= MAX_MEASUREMENT_COORDINATE_M):
        raise ConfigError(
            f"{name} must be positive, a standard deviation between {low:g} and "
            f"{MAX_MEASUREMENT_COORDINATE_M:g} {unit}, got {float(sigma)!r}"
        )


def read_predictions_csv(
    path: str | Path, *, position_sigma_m: float, heading_sigma_rad: float | None = None
) -> Measurements:
    """A relocalizer's prediction file (``utime,x,y`` or ``utime,x,y,theta``, header optional) as
    measurements with one fixed covariance.

    Args:
        position_sigma_m: standard deviation of x and of y (m); the covariance is diag(σ², σ²).
        heading_sigma_rad: standard deviation of θ (rad); required when the file has a theta column.

    Returns:
        Measurements in the file's world frame; position-only (θ NaN) when the file has no theta.

    Raises:
        ConfigError: a sigma outside [1e-6, 1e8] (m or rad), or a theta column without
            ``heading_sigma_rad``.
        InputFormatError: naming the line, as the other readers.
    """
    p = Path(path)
    _check_prediction_sigma(position_sigma_m, "position_sigma_m", "m")
    lines = split_lines(read_text(p, "predictions file"))
    if not lines:
        raise InputFormatError(p, "empty file; expected rows utime,x,y[,theta]", line=1)
    first = 1
    head = lines[0].strip().split(",")
    if head and head[0].strip() == "utime":
        if head not in (["utime", "x", "y"], ["utime", "x", "y", "theta"]):
            raise InputFormatError(p, f"expected the header utime,x,y[,theta], found {lines[0]!r}", line=1)
        ncols = len(head)
        lines, first = lines[1:], 2
    else:
        ncols = len(head)
        if ncols not in (3, 4):
            raise InputFormatError(p, f"expected 3 or 4 fields (utime,x,y[,theta]), found {ncols}", line=1)
    if ncols == 4 and heading_sigma_rad is None:
        raise ConfigError(f"{p}: the predictions have a theta column; give heading_sigma_rad")
    if heading_sigma_rad is not None:
        _check_prediction_sigma(heading_sigma_rad, "heading_sigma_rad", "rad")
    names = ("utime", "x", "y", "theta")[:ncols]
    rows = [ln.split(",") for ln in lines]
    for i, r in enumerate(rows):
        if len(r) != ncols:
            raise InputFormatError(
                p, f"expected {ncols} fields ({','.join(names)}), found {len(r)}", line=first + i
            )
    cols = [list(c) for c in zip(*rows, strict=True)] if rows else [[] for _ in names]
    utime = utime_fields(p, cols[0], first_line=first)
    values = [float_column(p, cols[j], names[j], first_line=first) for j in range(1, ncols)]
    n = utime.shape[0]
    pose = np.full((n, 3), np.nan)
    for j, v in enumerate(values):
        pose[:, j] = v
    _check_coordinates(p, pose, np.arange(first, first + n, dtype=np.int64))
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = position_sigma_m**2
    if ncols == 4 and heading_sigma_rad is not None:
        cov[:, 2, 2] = heading_sigma_rad**2
    else:
        cov[:, 2, :] = np.nan
        cov[:, :, 2] = np.nan
    return Measurements(utime, pose, cov, name=p.name)
