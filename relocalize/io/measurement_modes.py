"""The modes file of multimodal measurements (``measurement_modes_<date>.csv``, docs/formats.md §3.1).

A measurement whose image fits several places carries up to ``MAX_MEASUREMENT_MODES`` weighted Gaussian
modes. The measurements CSV keeps one row per measurement (strictly increasing utime, the moment-matched
single Gaussian); the modes live in a file beside it, one row per mode:

    utime,mode,weight,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt

``utime`` is the utime of the measurement the mode belongs to, ``mode`` counts 0, 1, … within it (most
probable first), ``weight`` in (0, 1] (a measurement's weights sum to at most 1; the rest is the null
component), the pose and covariance as in the measurements CSV (world frame, **world axes**); ``theta``
and ``cxt, cyt, ctt`` are empty for a position-only mode. A measurement without rows here is its own
single mode of weight 1.

The modes file of ``measurements_<date>.csv`` is ``measurement_modes_<date>.csv``; of any other
``X.csv`` it is ``X.modes.csv`` (:func:`measurement_modes_path`). Another relocalizer's modes
(``utime,mode,weight,x,y[,theta]`` with one stated σ) read with :func:`read_prediction_modes`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError, InputFormatError
from relocalize.io.atomic import atomic_write
from relocalize.io.textio import (
    float_column,
    format_float,
    read_header_table,
    read_text,
    require_psd,
    split_lines,
    utime_fields,
)
from relocalize.types import (
    MAX_MEASUREMENT_COORDINATE_M,
    MAX_MEASUREMENT_MODES,
    MIN_MEASUREMENT_VARIANCE,
    MeasurementModes,
    Measurements,
    mode_numbers,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

MEASUREMENT_MODES_HEADER: tuple[str, ...] = (
    "utime", "mode", "weight", "x", "y", "theta", "cxx", "cxy", "cxt", "cyy", "cyt", "ctt",
)  # fmt: skip
_COV = MEASUREMENT_MODES_HEADER[6:]
# Upper triangle of a 3×3, row-major: (0,0) (0,1) (0,2) (1,1) (1,2) (2,2) ↔ cxx cxy cxt cyy cyt ctt.
_TRIU_ROWS = np.array([0, 0, 0, 1, 1, 2])
_TRIU_COLS = np.array([0, 1, 2, 1, 2, 2])
_POSITION = np.array([0, 1, 3])
_HEADING = np.array([2, 4, 5])
#: A measurement's weights may sum to 1 plus this (their decimal text rounds).
WEIGHT_SUM_TOLERANCE = 1e-9


def measurement_modes_path(measurements_path: str | Path) -> Path:
    """The modes file beside a measurements file: ``measurements_<date>.csv`` →
    ``measurement_modes_<date>.csv``, any other ``X.csv`` (or ``X``) → ``X.modes.csv``."""
    p = Path(measurements_path)
    name = p.name
    if name.startswith("measurements_") and name.endswith(".csv"):
        return p.with_name("measurement_modes_" + name[len("measurements_") :])
    stem = name[:-4] if name.endswith(".csv") else name
    return p.with_name(stem + ".modes.csv")


def _fields(path: Path, columns: list[list[str]], first: int, names: tuple[str, ...]) -> FloatArray:
    idx = {h: i for i, h in enumerate(MEASUREMENT_MODES_HEADER)}
    cols = [float_column(path, columns[idx[n]], n, first_line=first, allow_empty=True) for n in names]
    return np.stack(cols, axis=1) if cols[0].size else np.zeros((0, len(names)))


def _mode_indices(path: Path, fields: list[str], first: int) -> NDArray[np.int64]:
    out = np.empty(len(fields), dtype=np.int64)
    for i, field in enumerate(fields):
        text = field.strip()
        if not text.isdigit():
            raise InputFormatError(
                path, f"column mode: expected a mode index 0, 1, …, found {field!r}", line=first + i
            )
        out[i] = int(text)
    return out


def _owners(
    path: Path, utime: NDArray[np.int64], measurements: Measurements, first: int
) -> NDArray[np.int64]:
    """(M,) the measurement row of each mode's utime; an error naming the first line with no match."""
    row = np.searchsorted(measurements.utime, utime)
    matched = np.zeros(utime.size, dtype=bool)
    if len(measurements):
        matched = (row < len(measurements)) & (
            measurements.utime[np.minimum(row, len(measurements) - 1)] == utime
        )
    bad = np.flatnonzero(~matched)
    if bad.size:
        i = int(bad[0])
        raise InputFormatError(
            path,
            f"utime {int(utime[i])} is the time of no measurement in {measurements.name} (every mode "
            "belongs to a measurement of the same utime)",
            line=first + i,
        )
    return np.asarray(row, dtype=np.int64)


def _check_grouping(path: Path, row: NDArray[np.int64], mode: NDArray[np.int64], first: int) -> None:
    """Modes count 0, 1, … within each measurement, at most MAX_MEASUREMENT_MODES of them."""
    expected = mode_numbers(row)
    bad = np.flatnonzero(mode != expected)
    if bad.size:
        i = int(bad[0])
        raise InputFormatError(
            path,
            f"column mode: expected mode {int(expected[i])} of this utime, found {int(mode[i])} (a "
            "measurement's modes are consecutive rows numbered 0, 1, …)",
            line=first + i,
        )
    over = np.flatnonzero(expected >= MAX_MEASUREMENT_MODES)
    if over.size:
        raise InputFormatError(
            path, f"a measurement has more than {MAX_MEASUREMENT_MODES} modes", line=first + int(over[0])
        )


def _check_weights(path: Path, row: NDArray[np.int64], weight: FloatArray, first: int) -> None:
    bad = np.flatnonzero(~((weight > 0) & (weight <= 1)))
    if bad.size:
        i = int(bad[0])
        raise InputFormatError(path, f"column weight: expected a number in (0, 1], found {weight[i]:g}",
                               line=first + i)  # fmt: skip
    total = np.cumsum(weight)
    ends = np.flatnonzero(np.r_[row[1:] != row[:-1], True]) if row.size else np.zeros(0, dtype=np.int64)
    sums = np.diff(np.r_[0.0, total[ends]])
    over = np.flatnonzero(sums > 1 + WEIGHT_SUM_TOLERANCE)
    if over.size:
        i = int(ends[over[0]])
        raise InputFormatError(
            path,
            f"the weights of this measurement's modes sum to {sums[over[0]]:.9g}; at most 1 (the rest is "
            "the null component)",
            line=first + i,
        )


def _check_covariance(path: Path, triu: FloatArray, has_heading: NDArray[np.bool_], first: int) -> FloatArray:
    """(M, 3, 3) covariances from the (M, 6) fields: the position entries on every row, the heading
    entries exactly where theta is given, symmetric positive definite (≥ MIN_MEASUREMENT_VARIANCE)."""
    lines = np.arange(first, first + triu.shape[0], dtype=np.int64)
    given = np.isfinite(triu)
    need = np.zeros_like(given)
    need[:, _POSITION] = True
    need[has_heading[:, None] & np.isin(np.arange(6), _HEADING)[None, :]] = True
    wrong = np.flatnonzero((given != need).any(axis=1))
    if wrong.size:
        i = int(wrong[0])
        missing = [n for n, g, w in zip(_COV, given[i], need[i], strict=True) if w and not g]
        extra = [n for n, g, w in zip(_COV, given[i], need[i], strict=True) if g and not w]
        what = f"empty: {','.join(missing)}" if missing else f"given without theta: {','.join(extra)}"
        raise InputFormatError(
            path,
            "covariance: a mode gives cxx,cxy,cyy, and cxt,cyt,ctt exactly when it gives theta; " + what,
            line=int(lines[i]),
        )
    cov = np.empty((triu.shape[0], 3, 3))
    cov[:, _TRIU_ROWS, _TRIU_COLS] = triu
    cov[:, _TRIU_COLS, _TRIU_ROWS] = triu
    full = has_heading
    require_psd(path, cov[full], lines=lines[full], what="covariance")
    require_psd(path, cov[~full][:, :2, :2], lines=lines[~full], what="position covariance")
    smallest = np.empty(triu.shape[0])
    if np.any(full):
        smallest[full] = np.linalg.eigvalsh(cov[full])[:, 0]
    if np.any(~full):
        smallest[~full] = np.linalg.eigvalsh(cov[~full][:, :2, :2])[:, 0]
    bad = np.flatnonzero(~(smallest >= MIN_MEASUREMENT_VARIANCE))
    if bad.size:
        i = int(bad[0])
        raise InputFormatError(
            path,
            f"covariance is not positive definite: smallest eigenvalue {smallest[i]:g} is below "
            f"{MIN_MEASUREMENT_VARIANCE:g} (σ 1 µm or 1 µrad)",
            line=int(lines[i]),
        )
    return cov


def read_measurement_modes(path: str | Path, measurements: Measurements) -> MeasurementModes:
    """Read a modes file (``utime,mode,weight,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt``) for ``measurements``.

    Returns:
        The modes, ``row`` the index of the measurement of each row's utime.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: wrong header or field count, a utime that is no
            measurement's or out of order, modes not numbered 0, 1, … within a measurement or more than
            MAX_MEASUREMENT_MODES (8), a weight outside (0, 1] or weights summing above 1, x or y empty
            or beyond ±1e8 m, a covariance not given as the pose needs it, not PSD or with an
            eigenvalue below MIN_MEASUREMENT_VARIANCE.
    """
    p = Path(path)
    columns, first = read_header_table(p, MEASUREMENT_MODES_HEADER, "measurement modes file")
    utime = utime_fields(p, columns[0], first_line=first, strict=False)
    row = _owners(p, utime, measurements, first)
    mode = _mode_indices(p, columns[1], first)
    _check_grouping(p, row, mode, first)
    weight = float_column(p, columns[2], "weight", first_line=first)
    _check_weights(p, row, weight, first)
    pose = _fields(p, columns, first, ("x", "y", "theta"))
    missing = np.flatnonzero(~np.isfinite(pose[:, :2]).all(axis=1))
    if missing.size:
        raise InputFormatError(p, "x and y must be given on every row", line=first + int(missing[0]))
    far = np.flatnonzero((np.abs(pose[:, :2]) > MAX_MEASUREMENT_COORDINATE_M).any(axis=1))
    if far.size:
        raise InputFormatError(
            p,
            f"x or y beyond ±{MAX_MEASUREMENT_COORDINATE_M:g} m (a corrupt field?)",
            line=first + int(far[0]),
        )
    has_heading = np.isfinite(pose[:, 2])
    cov = _check_covariance(p, _fields(p, columns, first, _COV), has_heading, first)
    cov[~has_heading, 2, :] = np.nan
    cov[~has_heading, :, 2] = np.nan
    return MeasurementModes(row, mode, weight, pose, cov, name=p.name)


def write_measurement_modes(path: str | Path, measurements: Measurements) -> None:
    """Write ``measurements.modes`` (not None) as a modes file (atomic), each row under the utime of its
    measurement; reads back exactly with :func:`read_measurement_modes`."""
    modes = measurements.modes
    if modes is None:
        raise ValueError("write_measurement_modes needs measurements with modes")
    triu = modes.covariance[:, _TRIU_ROWS, _TRIU_COLS]
    utime = measurements.utime[modes.row]
    with atomic_write(path) as f:
        f.write(",".join(MEASUREMENT_MODES_HEADER) + "\n")
        for k in range(len(modes)):
            numbers = [float(modes.weight[k]), *modes.pose[k].tolist(), *triu[k].tolist()]
            fields = [str(int(utime[k])), str(int(modes.mode[k])), *(format_float(v) for v in numbers)]
            f.write(",".join(fields) + "\n")


PREDICTION_MODES_HEADERS: tuple[tuple[str, ...], ...] = (
    ("utime", "mode", "weight", "x", "y"),
    ("utime", "mode", "weight", "x", "y", "theta"),
)


def read_prediction_modes(
    path: str | Path,
    measurements: Measurements,
    *,
    position_sigma_m: float,
    heading_sigma_rad: float | None = None,
) -> MeasurementModes:
    """Another relocalizer's modes for ``measurements``: a file with the header
    ``utime,mode,weight,x,y`` or ``utime,mode,weight,x,y,theta`` whose every mode takes the covariance
    diag(σ², σ²[, σθ²]), or a modes file of the project's own header (its covariances as given).

    Raises:
        ConfigError: a theta column without ``heading_sigma_rad``.
        InputFormatError: another header, and what :func:`read_measurement_modes` refuses.
    """
    p = Path(path)
    low = float(np.sqrt(MIN_MEASUREMENT_VARIANCE))
    for sigma, what in ((position_sigma_m, "position"), (heading_sigma_rad, "heading")):
        if sigma is not None and not (np.isfinite(sigma) and low <= sigma <= MAX_MEASUREMENT_COORDINATE_M):
            raise ConfigError(f"the modes' {what} sigma must be between {low:g} and "
                              f"{MAX_MEASUREMENT_COORDINATE_M:g}, got {sigma!r}")  # fmt: skip
    lines = split_lines(read_text(p, "modes file"))
    head = tuple(f.strip() for f in lines[0].split(",")) if lines else ()
    if head == MEASUREMENT_MODES_HEADER:
        return read_measurement_modes(p, measurements)
    if head not in PREDICTION_MODES_HEADERS:
        raise InputFormatError(
            p,
            "expected the header utime,mode,weight,x,y[,theta] (one stated σ) or "
            f"{','.join(MEASUREMENT_MODES_HEADER)}, found {lines[0] if lines else 'an empty file'!r}",
            line=1,
        )
    if len(head) == 6 and heading_sigma_rad is None:
        raise ConfigError(f"{p}: the modes have a theta column; give the heading sigma")
    rows = [ln.split(",") for ln in lines[1:]]
    for i, fields in enumerate(rows):
        if len(fields) != len(head):
            raise InputFormatError(p, f"expected {len(head)} fields ({','.join(head)}), found {len(fields)}",
                                   line=i + 2)  # fmt: skip
    columns = [list(c) for c in zip(*rows, strict=True)] if rows else [[] for _ in head]
    first = 2
    utime = utime_fields(p, columns[0], first_line=first, strict=False)
    row = _owners(p, utime, measurements, first)
    mode = _mode_indices(p, columns[1], first)
    _check_grouping(p, row, mode, first)
    weight = float_column(p, columns[2], "weight", first_line=first)
    _check_weights(p, row, weight, first)
    pose = np.full((utime.size, 3), np.nan)
    for j, name in enumerate(head[3:]):
        pose[:, j] = float_column(p, columns[3 + j], name, first_line=first)
    far = np.flatnonzero((np.abs(pose[:, :2]) > MAX_MEASUREMENT_COORDINATE_M).any(axis=1))
    if far.size:
        raise InputFormatError(
            p,
            f"x or y beyond ±{MAX_MEASUREMENT_COORDINATE_M:g} m (a corrupt field?)",
            line=first + int(far[0]),
        )
    cov = np.zeros((utime.size, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = position_sigma_m**2
    if len(head) == 6 and heading_sigma_rad is not None:
        cov[:, 2, 2] = heading_sigma_rad**2
    else:
        cov[:, 2, :] = cov[:, :, 2] = np.nan
    return MeasurementModes(row, mode, weight, pose, cov, name=p.name)
