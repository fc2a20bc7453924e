"""NCLT logs: the reader (files found by name under a root) and the writer (the project's layout).

File formats are those of spec/formats.md §1.4, documented in docs/formats.md: headerless comma CSV,
column 0 ``utime`` (int64 µs), 6-DoF rows ``x, y, z, roll, pitch, yaw`` (m, rad, NED / FRD,
R = Rz(yaw)·Ry(pitch)·Rx(roll)), covariances as the 21-entry row-major upper triangle of a 6×6 in the
order (x, y, z, roll, pitch, yaw). Everything is reduced to planar (x, y, θ) with θ the azimuth of the
body x axis, in the log's own NED world frame.

The odometry covariance of ``odometry_cov_100hz.csv`` may be cumulative (the covariance of the integrated
pose) or per step; :func:`detect_cumulative` decides from the whole session, and a cumulative one is
turned into per-step noise by :func:`step_noise_from_cumulative`, never used raw.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError, DataError, InputFormatError, MissingInputError
from relocalize.geometry import between, nearest_psd, symmetrize, wrap_angle, yaw_from_rpy
from relocalize.io.atomic import atomic_write, write_bytes_atomic
from relocalize.io.csvfiles import read_events, read_measurements, write_events, write_measurements
from relocalize.io.textio import (
    parse_numeric_file,
    psd_mask,
    require_finite,
    require_psd,
    utime_column,
)
from relocalize.types import ImageStream, Measurements, Odometry, PoseSeries, Session

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

POSE_COLUMNS: tuple[str, ...] = ("utime", "x", "y", "z", "roll", "pitch", "yaw")
_AXES6 = ("x", "y", "z", "r", "p", "h")
COV_COLUMNS: tuple[str, ...] = (
    "utime",
    *(f"c{_AXES6[i]}{_AXES6[j]}" for i in range(6) for j in range(i, 6)),
)

# spec/formats.md §1.4: CSV column 1 + 6i − i(i−1)/2 + (j − i) holds entry (i, j), i ≤ j, of the 6×6.
TRIU6_ROWS = np.array([i for i in range(6) for j in range(i, 6)])
TRIU6_COLS = np.array([j for i in range(6) for j in range(i, 6)])
_PLANAR = np.array([0, 1, 5])  # x, y, yaw of (x, y, z, roll, pitch, yaw)
# Variances the writer gives z, roll and pitch so that the written 6×6 is positive definite (m², rad²).
TINY_VARIANCE = 1e-12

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
_IMAGE_NAME = re.compile(r"(\d{1,18})\.tiff?")
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


@dataclass(frozen=True)
class NcltReadConfig:
    """How :func:`read_session` reads an NCLT log.

    Attributes:
        max_gt_gap_s: ground-truth gaps longer than this (s) are counted and reported in the notes.
        cameras: the Ladybug3 cameras to load (5 faces forward); empty = every camera present.
        odometry_covariance: how to read ``odometry_cov_100hz.csv``: ``"auto"`` (detect), ``"per-step"``
            or ``"cumulative"``.
        cumulative_min_nondecreasing: detection threshold: fraction of steps whose log-determinant of
            the planar covariance does not decrease.
        cumulative_min_rank_correlation: detection threshold: Spearman correlation of that
            log-determinant with time.
        step_variance_floor_m2: smallest eigenvalue (scaled, see docs/formats.md) of a position step
            covariance (m²).
        step_variance_floor_rad2: the same for heading (rad²).
        measurement_fallback_sigmas: (σx m, σy m, σθ rad) for ``measurements_<date>.csv`` rows whose
            covariance fields are empty; None makes such rows an error.
        psd_tolerance: relative tolerance of the symmetric-PSD check of covariances read.
    """

    max_gt_gap_s: float = 1.0
    cameras: tuple[int, ...] = (5,)
    odometry_covariance: Literal["auto", "per-step", "cumulative"] = "auto"
    cumulative_min_nondecreasing: float = 0.9
    cumulative_min_rank_correlation: float = 0.9
    step_variance_floor_m2: float = 1e-12
    step_variance_floor_rad2: float = 1e-14
    measurement_fallback_sigmas: tuple[float, float, float] | None = None
    psd_tolerance: float = 1e-9


# --------------------------------------------------------------------------------------------------
# Finding files by name


@dataclass
class _Found:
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


def _scan(root: Path) -> _Found:
    found = _Found()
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


def _one(paths: list[Path] | None, what: str) -> Path | None:
    if not paths:
        return None
    if len(paths) > 1:
        others = ", ".join(str(p) for p in paths[1:])
        raise InputFormatError(paths[0], f"{what} found more than once (also {others}); keep one copy")
    return paths[0]


def _choose_session(root: Path, found: _Found, date: str | None) -> str:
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


# --------------------------------------------------------------------------------------------------
# Parsing helpers


def _planar_heading(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """θ = azimuth of the body x axis (geometry.yaw_from_rpy); ``yaw`` itself, bit for bit, where it
    already lies in (−π, π] and |pitch| < π/2 (the same value, without rounding)."""
    exact = (yaw > -np.pi) & (yaw <= np.pi) & (np.abs(pitch) < np.pi / 2)
    return np.where(exact, yaw, yaw_from_rpy(roll, pitch, yaw))


def _read_pose_rows(path: Path, what: str) -> tuple[IntArray, FloatArray]:
    """A 7-column pose file (no NaN allowed) as utime (N,) and rows (N, 6)."""
    table = parse_numeric_file(path, POSE_COLUMNS, what)
    utime = utime_column(path, table[:, 0])
    require_finite(path, table, POSE_COLUMNS)
    return utime, table[:, 1:]


def six_by_six(triu: FloatArray) -> FloatArray:
    """(N, 21) NCLT upper triangles (spec/formats.md §1.4) → (N, 6, 6) symmetric matrices."""
    out = np.empty((triu.shape[0], 6, 6))
    out[:, TRIU6_ROWS, TRIU6_COLS] = triu
    out[:, TRIU6_COLS, TRIU6_ROWS] = triu
    return out


def planar_block(cov6: FloatArray) -> FloatArray:
    """(N, 6, 6) in (x, y, z, roll, pitch, yaw) → (N, 3, 3) in (x, y, yaw)."""
    return cov6[:, _PLANAR][:, :, _PLANAR]


def planar_from_triu(triu: FloatArray) -> FloatArray:
    """(N, 21) NCLT upper triangles → (N, 3, 3) planar (x, y, yaw) blocks, without the full 6×6."""
    slot = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(TRIU6_ROWS, TRIU6_COLS, strict=True))}
    out = np.empty((triu.shape[0], 3, 3))
    for a in range(3):
        for b in range(a, 3):
            out[:, a, b] = out[:, b, a] = triu[:, slot[(int(_PLANAR[a]), int(_PLANAR[b]))]]
    return out


def _read_cov_rows(path: Path, what: str) -> tuple[IntArray, FloatArray]:
    """A 22-column covariance file as utime (N,) and the (N, 21) upper triangles (finite)."""
    table = parse_numeric_file(path, COV_COLUMNS, what)
    utime = utime_column(path, table[:, 0])
    require_finite(path, table, COV_COLUMNS)
    return utime, table[:, 1:]


def read_groundtruth(path: str | Path, *, name: str = "groundtruth") -> tuple[PoseSeries, int]:
    """``groundtruth_<date>.csv`` as planar poses in NED.

    Rows holding NaN in any pose column are dropped (spec/formats.md §1.4: NCLT files start with some);
    ±inf is an error.

    Returns:
        (poses, number of NaN rows dropped).
    """
    p = Path(path)
    table = parse_numeric_file(p, POSE_COLUMNS, "ground-truth file")
    utime = utime_column(p, table[:, 0])
    nan_rows = np.isnan(table[:, 1:]).any(axis=1)
    keep = ~nan_rows
    lines = np.flatnonzero(keep) + 1
    kept = table[keep]
    inf = np.flatnonzero(~np.isfinite(kept).all(axis=1))
    if inf.size:
        i = int(inf[0])
        j = int(np.flatnonzero(~np.isfinite(kept[i]))[0])
        raise InputFormatError(
            p,
            f"column {POSE_COLUMNS[j]}: expected a finite number or NaN, found {float(kept[i, j])}",
            line=int(lines[i]),
        )
    theta = _planar_heading(kept[:, 4], kept[:, 5], kept[:, 6])
    pose = np.stack([kept[:, 1], kept[:, 2], theta], axis=1)
    return PoseSeries(utime[keep], pose, name=name), int(nan_rows.sum())


def read_groundtruth_covariance(path: str | Path, psd_tolerance: float = 1e-9) -> tuple[IntArray, FloatArray]:
    """``cov_<date>.csv``: the ground truth's graph-node utimes (M,) and planar (x, y, yaw) covariances
    (M, 3, 3), in the axes the file gives them (NED world axes, as the poses)."""
    p = Path(path)
    utime, triu = _read_cov_rows(p, "ground-truth covariance file")
    planar = planar_from_triu(triu)
    require_psd(
        p, planar, lines=np.arange(1, len(utime) + 1), what="planar (x, y, yaw) covariance", tol=psd_tolerance
    )
    return utime, planar


# --------------------------------------------------------------------------------------------------
# Odometry covariance: detection and differencing


@dataclass(frozen=True)
class CumulativeEvidence:
    """What :func:`detect_cumulative` measured on a session's planar covariances.

    Attributes:
        cumulative: the decision.
        nondecreasing_fraction: fraction of steps whose log-determinant does not decrease.
        rank_correlation: Spearman correlation of the log-determinant with time (NaN when constant).
        rows_used: rows with a positive-definite planar covariance that entered the statistics.
    """

    cumulative: bool
    nondecreasing_fraction: float
    rank_correlation: float
    rows_used: int


def detect_cumulative(
    covariance: FloatArray, *, min_nondecreasing: float = 0.9, min_rank_correlation: float = 0.9
) -> CumulativeEvidence:
    """Whether a stream of (N, 3, 3) planar covariances is cumulative (that of an integrated pose).

    A cumulative covariance obeys Σₖ = FₖΣₖ₋₁Fₖᵀ + Qₖ with det Fₖ = 1 (the SE(2) propagation Jacobian),
    so log det Σₖ never decreases; a per-step one goes up and down with the motion. Cumulative ⇔ the
    fraction of non-decreasing steps ≥ ``min_nondecreasing`` and the Spearman correlation of
    log det Σ with time ≥ ``min_rank_correlation``. Rows that are not positive definite are ignored.
    """
    sign, logdet = np.linalg.slogdet(covariance)
    usable = logdet[(sign > 0) & np.isfinite(logdet)]
    if usable.size < 3:
        return CumulativeEvidence(False, float("nan"), float("nan"), int(usable.size))
    frac = float(np.mean(np.diff(usable) >= 0.0))
    rho = _rank_correlation_with_index(usable)
    cumulative = bool(frac >= min_nondecreasing and np.isfinite(rho) and rho >= min_rank_correlation)
    return CumulativeEvidence(cumulative, frac, rho, int(usable.size))


def _average_ranks(x: FloatArray) -> FloatArray:
    """Ranks 0..N−1 of ``x``, ties given their average rank (as Spearman's correlation needs)."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    counts = np.diff(np.r_[starts, xs.size])
    ranks = np.empty(x.size)
    ranks[order] = np.repeat(starts + (counts - 1) / 2.0, counts)
    return ranks


def _rank_correlation_with_index(x: FloatArray) -> float:
    """Spearman's ρ between ``x`` (N,) and its index (time order); NaN when ``x`` is constant."""
    r = _average_ranks(x)
    t = np.arange(x.size, dtype=np.float64)
    r -= r.mean()
    t -= t.mean()
    denom = float(np.sqrt(np.dot(r, r) * np.dot(t, t)))
    return float(np.dot(r, t) / denom) if denom > 0 else float("nan")


def propagation_jacobian(pose: FloatArray) -> FloatArray:
    """(N−1, 3, 3) Jacobians Fₖ of pose k with respect to pose k−1 for a covariance on the odometry
    frame's (x, y, θ) axes: Fₖ = [[1, 0, −Δy], [0, 1, Δx], [0, 0, 1]] with (Δx, Δy) = tₖ − tₖ₋₁ in
    that frame (a heading error of pose k−1 swings the step's translation)."""
    d = np.diff(pose[:, :2], axis=0)
    f = np.broadcast_to(np.eye(3), (d.shape[0], 3, 3)).copy()
    f[:, 0, 2] = -d[:, 1]
    f[:, 1, 2] = d[:, 0]
    return f


def _floor_matrix(floor_m2: float, floor_rad2: float) -> FloatArray:
    return np.sqrt(np.array([floor_m2, floor_m2, floor_rad2]))


def floor_covariances(
    covariance: FloatArray, floor_m2: float, floor_rad2: float
) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
    """Project (N, 3, 3) matrices to the nearest PSD and floor them.

    The matrix is scaled to S = D⁻¹ΣD⁻¹ with D = diag(√floor_m2, √floor_m2, √floor_rad2), its eigenvalues
    are raised to at least 1 (geometry.nearest_psd), and it is scaled back, so Σ ⪰ diag(floors) in the
    scaled sense. Rows that already satisfy it are returned bit for bit.

    Returns:
        (covariance, not_psd (N,) rows that had a negative eigenvalue, changed (N,) rows modified).
    """
    if not (floor_m2 > 0 and floor_rad2 > 0 and np.isfinite(floor_m2) and np.isfinite(floor_rad2)):
        raise ConfigError(f"variance floors must be positive, got {floor_m2!r} m², {floor_rad2!r} rad²")
    d = _floor_matrix(floor_m2, floor_rad2)
    sym = symmetrize(covariance) / np.outer(d, d)
    changed = ~psd_mask(sym - np.eye(3))
    not_psd = changed.copy()
    not_psd[changed] = ~psd_mask(sym[changed])
    out = covariance.copy()
    if np.any(changed):
        fixed = nearest_psd(sym[changed], floor=1.0)
        out[changed] = fixed * d[:, None] * d[None, :]
    return out, np.asarray(not_psd), np.asarray(changed)


def step_noise_from_cumulative(pose: FloatArray, cumulative: FloatArray) -> FloatArray:
    """Per-step noise from a cumulative covariance, on each step's end-pose body axes (raw, unprojected).

    Assumes the cumulative covariance Σₖ of the integrated pose is on the odometry frame's (x, y, θ)
    axes and was propagated as Σₖ = FₖΣₖ₋₁Fₖᵀ + Qₖ (:func:`propagation_jacobian`). Then
    Qₖ = Σₖ − FₖΣₖ₋₁Fₖᵀ is the step noise in those axes, and A(θₖ) Qₖ A(θₖ)ᵀ with A = diag(R(θₖ)ᵀ, 1)
    puts it on the end pose's body axes (a GTSAM BetweenFactor<Pose2>'s tangent space).

    Args:
        pose: (N, 3) odom_T_body.
        cumulative: (N, 3, 3).

    Returns:
        (N, 3, 3); row 0 is zero (no step ends there).
    """
    from relocalize.geometry import covariance_world_to_body

    f = propagation_jacobian(pose)
    q = cumulative[1:] - np.einsum("nij,njk,nlk->nil", f, cumulative[:-1], f)
    out = np.zeros_like(cumulative)
    out[1:] = covariance_world_to_body(q, pose[1:, 2])
    return out


# --------------------------------------------------------------------------------------------------
# Odometry streams


def _matching_cov(mu_path: Path, mu_utime: IntArray, cov_path: Path, cov_utime: IntArray) -> None:
    if cov_utime.shape != mu_utime.shape:
        raise InputFormatError(
            cov_path,
            f"{cov_utime.size} rows, but {mu_path.name} has {mu_utime.size}; expected one row per pose",
        )
    diff = np.flatnonzero(cov_utime != mu_utime)
    if diff.size:
        i = int(diff[0])
        raise InputFormatError(
            cov_path,
            f"utime {int(cov_utime[i])} differs from {mu_path.name}'s {int(mu_utime[i])}",
            line=i + 1,
        )


def _floor_steps(
    cov: FloatArray, rows: slice, config: NcltReadConfig, label: str, notes: list[str]
) -> FloatArray:
    fixed, not_psd, changed = floor_covariances(
        cov[rows], config.step_variance_floor_m2, config.step_variance_floor_rad2
    )
    out = cov.copy()
    out[rows] = fixed
    if np.any(not_psd):
        notes.append(f"{label}: {int(not_psd.sum())} step covariances projected to the nearest PSD")
    floored = int(changed.sum() - not_psd.sum())
    if floored:
        notes.append(f"{label}: {floored} step covariances raised to the variance floor")
    return out


def read_odometry_100hz(
    mu_path: str | Path, cov_path: str | Path | None, config: NcltReadConfig = NcltReadConfig()
) -> tuple[Odometry, tuple[str, ...]]:
    """``odometry_mu_100hz.csv`` (+ ``odometry_cov_100hz.csv``) as an absolute planar stream.

    Returns:
        (stream named ``"odometry_100hz"``, notes).
    """
    mu = Path(mu_path)
    utime, rows = _read_pose_rows(mu, "odometry file")
    pose = np.stack([rows[:, 0], rows[:, 1], _planar_heading(rows[:, 3], rows[:, 4], rows[:, 5])], axis=1)
    notes: list[str] = []
    label = ODOMETRY_COV_100HZ
    if cov_path is None:
        notes.append(f"{label} missing: odometry_100hz has no covariance; the configured noise model applies")
        return Odometry(utime, pose, "absolute", None, "missing", name="odometry_100hz"), tuple(notes)
    cp = Path(cov_path)
    cov_utime, triu = _read_cov_rows(cp, "odometry covariance file")
    _matching_cov(mu, utime, cp, cov_utime)
    if not np.any(triu):
        notes.append(f"{label}: every covariance is zero; the configured noise model applies")
        return Odometry(utime, pose, "absolute", None, "zero", name="odometry_100hz"), tuple(notes)
    planar = planar_from_triu(triu)
    lines = np.arange(1, utime.size + 1)
    require_psd(cp, planar, lines=lines, what="planar (x, y, yaw) covariance", tol=config.psd_tolerance)
    evidence = detect_cumulative(
        planar,
        min_nondecreasing=config.cumulative_min_nondecreasing,
        min_rank_correlation=config.cumulative_min_rank_correlation,
    )
    mode = config.odometry_covariance
    decided = mode if mode != "auto" else ("cumulative" if evidence.cumulative else "per-step")
    how = "detected" if mode == "auto" else "configured"
    notes.append(
        f"{label}: {how} {decided} (log det of the planar covariance non-decreasing in "
        f"{100 * evidence.nondecreasing_fraction:.1f}% of steps, rank correlation with time "
        f"{evidence.rank_correlation:.3f})"
    )
    if decided == "cumulative":
        step = step_noise_from_cumulative(pose, planar)
        bad = np.flatnonzero(~np.isfinite(step).all(axis=(1, 2)))
        if bad.size:
            raise InputFormatError(cp, "covariance too large to difference", line=int(bad[0]) + 1)
        notes.append(f"{label}: per-step noise Qk = Σk − Fk Σk−1 Fkᵀ, rotated to each step's end axes")
    else:
        step = planar.copy()
        step[0] = 0.0
    step = _floor_steps(step, slice(1, None), config, label, notes)
    step[0] = 0.0
    return Odometry(utime, pose, "absolute", step, decided, name="odometry_100hz"), tuple(notes)


def _rotation_rpy(rpy: FloatArray) -> FloatArray:
    """(N, 3, 3) R = Rz(yaw)·Ry(pitch)·Rx(roll) from (N, 3) (roll, pitch, yaw)."""
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    r = np.empty((rpy.shape[0], 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


def compose_se3_increments(rows: FloatArray) -> FloatArray:
    """Prefix products T_k = ΔT_0·ΔT_1·…·ΔT_k of (N, 6) body-frame increments (x, y, z, r, p, y).

    Vectorised as a parallel prefix scan (log₂N batched matrix products), not a Python loop.

    Returns:
        (N, 4, 4) poses relative to the frame before row 0.
    """
    n = rows.shape[0]
    t = np.zeros((n, 4, 4))
    t[:, :3, :3] = _rotation_rpy(rows[:, 3:6])
    t[:, :3, 3] = rows[:, :3]
    t[:, 3, 3] = 1.0
    shift = 1
    while shift < n:
        t[shift:] = np.matmul(t[:-shift], t[shift:])
        shift *= 2
    return t


def planar_increments(rows: FloatArray) -> FloatArray:
    """(N, 3) planar increments prev_T_curr of (N, 6) relative 6-DoF rows (``odometry_mu.csv``).

    The rows are composed in SE(3), each integrated pose is projected to the plane (x, y, azimuth of the
    body x axis) and consecutive planar poses are differenced in SE(2): never a sum of rows. When every
    row has roll = pitch = 0 the SE(3) composition is planar and the rows' (x, y, yaw) are the exact
    answer, used as they are.
    """
    if not np.any(rows[:, 3:5]):
        return np.stack([rows[:, 0], rows[:, 1], _planar_heading(rows[:, 3], rows[:, 4], rows[:, 5])], axis=1)
    t = compose_se3_increments(rows)
    planar = np.stack([t[:, 0, 3], t[:, 1, 3], np.arctan2(t[:, 1, 0], t[:, 0, 0])], axis=1)
    out = np.empty_like(planar)
    out[0] = planar[0]
    out[1:] = between(planar[:-1], planar[1:])
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def read_odometry_relative(
    mu_path: str | Path, cov_path: str | Path | None, config: NcltReadConfig = NcltReadConfig()
) -> tuple[Odometry, tuple[str, ...]]:
    """``odometry_mu.csv`` (+ ``odometry_cov.csv``) as a relative planar stream named ``"odometry_rel"``.

    The covariance is per step; its planar block is taken as the increment's covariance on the end
    pose's axes (docs/formats.md states this assumption).
    """
    mu = Path(mu_path)
    utime, rows = _read_pose_rows(mu, "odometry file")
    pose = planar_increments(rows)
    notes: list[str] = []
    if np.any(rows[:, 3:5]):
        notes.append(f"{ODOMETRY_REL}: increments composed in SE(3) and projected to the plane")
    if cov_path is None:
        notes.append(
            f"{ODOMETRY_COV_REL} missing: odometry_rel has no covariance; the configured noise model applies"
        )
        return Odometry(utime, pose, "relative", None, "missing", name="odometry_rel"), tuple(notes)
    cp = Path(cov_path)
    cov_utime, triu = _read_cov_rows(cp, "odometry covariance file")
    _matching_cov(mu, utime, cp, cov_utime)
    if not np.any(triu):
        notes.append(f"{ODOMETRY_COV_REL}: every covariance is zero; the configured noise model applies")
        return Odometry(utime, pose, "relative", None, "zero", name="odometry_rel"), tuple(notes)
    planar = planar_from_triu(triu)
    require_psd(
        cp,
        planar,
        lines=np.arange(1, utime.size + 1),
        what="planar (x, y, yaw) covariance",
        tol=config.psd_tolerance,
    )
    notes.append(f"{ODOMETRY_COV_REL}: per-step covariances of the relative increments")
    step = _floor_steps(planar, slice(None), config, ODOMETRY_COV_REL, notes)
    return Odometry(utime, pose, "relative", step, "per-step", name="odometry_rel"), tuple(notes)


# --------------------------------------------------------------------------------------------------
# Images


def _tiff_loader(folder: Path, names: list[str]) -> Callable[[int], NDArray[np.uint8]]:
    def load(i: int) -> NDArray[np.uint8]:
        import cv2

        path = folder / names[i]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            state = "missing" if not path.exists() else "unreadable or not an image"
            raise InputFormatError(path, f"cannot load the image ({state}); expected a 3-channel TIFF")
        upright = cv2.rotate(image, cv2.ROTATE_90_CLOCKWISE)
        return np.ascontiguousarray(cv2.cvtColor(upright, cv2.COLOR_BGR2RGB), dtype=np.uint8)

    return load


def image_stream(folder: Path, filenames: Iterable[str], camera: int) -> tuple[ImageStream, int]:
    """The frames ``<utime>.tiff`` of one camera folder, loaded lazily, upright, RGB.

    Returns:
        (stream, number of files skipped because they are not named ``<utime>.tiff``).
    """
    pairs: list[tuple[int, str]] = []
    skipped = 0
    for name in filenames:
        m = _IMAGE_NAME.fullmatch(name)
        if m is None:
            skipped += 1
        else:
            pairs.append((int(m.group(1)), name))
    pairs.sort()
    utime = np.array([u for u, _ in pairs], dtype=np.int64)
    dup = np.flatnonzero(np.diff(utime) == 0)
    if dup.size:
        i = int(dup[0])
        raise InputFormatError(
            folder / pairs[i + 1][1], f"a second image for utime {pairs[i][0]} ({pairs[i][1]})"
        )
    names = [n for _, n in pairs]
    stream = ImageStream(utime, camera, _tiff_loader(folder, names), source=str(folder))
    return stream, skipped


def _read_images(
    found: _Found, session: str, config: NcltReadConfig, notes: list[str]
) -> dict[int, ImageStream]:
    cams = dict(found.cameras.get(session, {}))
    if not cams and None in found.cameras:
        cams = dict(found.cameras[None])
        if cams:
            notes.append(f"images: camera folders found outside a folder named {session}; used for it")
    wanted = sorted(cams) if not config.cameras else list(config.cameras)
    out: dict[int, ImageStream] = {}
    for k in wanted:
        if k not in cams:
            if cams:
                present = ", ".join(f"Cam{c}" for c in sorted(cams))
                notes.append(f"images: Cam{k} requested but absent (present: {present})")
            continue
        entries = cams[k]
        if len(entries) > 1:
            raise InputFormatError(
                entries[0][0], f"Cam{k} found more than once (also {entries[1][0]}); keep one copy"
            )
        folder, names = entries[0]
        stream, skipped = image_stream(folder, names, k)
        out[k] = stream
        notes.append(f"images: Cam{k} {len(stream)} frames")
        if skipped:
            notes.append(f"images: {skipped} files in {folder} not named <utime>.tiff, skipped")
    others = sorted(set(cams) - set(out) - set(wanted))
    if others:
        notes.append(f"images: {', '.join(f'Cam{c}' for c in others)} present, not loaded (cameras={wanted})")
    return out


# --------------------------------------------------------------------------------------------------
# The reader


def _odometry_path(found: _Found, session: str, name: str, notes: list[str]) -> Path | None:
    path = _one(found.odometry.get(session, {}).get(name), name)
    if path is None and None in found.odometry:
        path = _one(found.odometry[None].get(name), name)
        if path is not None:
            notes.append(
                f"{name} found at {path.parent}, a folder not named after the session; used for {session}"
            )
    return path


def _gt_notes(gt: PoseSeries, dropped: int, config: NcltReadConfig) -> list[str]:
    notes = [f"groundtruth: {len(gt)} rows, {dropped} NaN rows dropped"]
    if len(gt) > 1:
        gaps = np.diff(gt.utime) / 1e6
        big = gaps > config.max_gt_gap_s
        if np.any(big):
            notes.append(
                f"groundtruth: {int(big.sum())} gaps > {config.max_gt_gap_s:g} s "
                f"(largest {gaps.max():.3f} s); queries inside them are refused"
            )
    return notes


def read_session(
    root: str | Path, date: str | None = None, *, config: NcltReadConfig = NcltReadConfig()
) -> Session:
    """Read one NCLT session found by file name anywhere under ``root``.

    Looks for ``groundtruth_<date>.csv``, ``cov_<date>.csv``, ``measurements_<date>.csv`` and
    ``events_<date>.csv`` anywhere; ``odometry_mu_100hz.csv``, ``odometry_cov_100hz.csv``,
    ``odometry_mu.csv`` and ``odometry_cov.csv`` in a folder named ``<date>`` or ``<date>_sen`` (or any
    folder inside ``sensor_data``); images in ``<date>/lb3/Cam<k>/<utime>.tiff``.

    Args:
        root: a folder holding one or more sessions in any of the downloaders' layouts.
        date: the session; required when several are present.
        config: reading policy (cameras, covariance interpretation, floors).

    Returns:
        The session in NED, with ``notes`` listing every count and decision.

    Raises:
        MissingInputError: no session, several sessions and no date, or no odometry stream.
        InputFormatError: a malformed file, naming file and line.
    """
    base = Path(root)
    if not base.is_dir():
        raise MissingInputError(f"{base}: not a folder (expected the root of an NCLT log)")
    found = _scan(base)
    session = _choose_session(base, found, date)
    notes: list[str] = []
    odometry: dict[str, Odometry] = {}
    mu100 = _odometry_path(found, session, ODOMETRY_100HZ, notes)
    if mu100 is not None:
        cov100 = _odometry_path(found, session, ODOMETRY_COV_100HZ, notes)
        odometry["odometry_100hz"], n100 = read_odometry_100hz(mu100, cov100, config)
        notes.extend(n100)
    murel = _odometry_path(found, session, ODOMETRY_REL, notes)
    if murel is not None:
        covrel = _odometry_path(found, session, ODOMETRY_COV_REL, notes)
        odometry["odometry_rel"], nrel = read_odometry_relative(murel, covrel, config)
        notes.extend(nrel)
    if not odometry:
        raise MissingInputError(
            f"{base}: session {session} has no odometry ({ODOMETRY_100HZ} or {ODOMETRY_REL} in a folder "
            f"named {session} or {session}_sen)"
        )
    groundtruth = None
    gt_path = _one(found.named.get("groundtruth", {}).get(session), f"groundtruth_{session}.csv")
    if gt_path is not None:
        groundtruth, dropped = read_groundtruth(gt_path)
        notes.extend(_gt_notes(groundtruth, dropped, config))
    else:
        notes.append(f"groundtruth_{session}.csv missing: no evaluation against ground truth")
    node_utime = node_cov = None
    cov_path = _one(found.named.get("cov", {}).get(session), f"cov_{session}.csv")
    if cov_path is not None:
        node_utime, node_cov = read_groundtruth_covariance(cov_path, config.psd_tolerance)
        notes.append(f"cov_{session}.csv: {node_utime.size} ground-truth graph nodes")
    measurements = _read_measurements(found, session, config, notes)
    events = None
    ev_path = _one(found.named.get("events", {}).get(session), f"events_{session}.csv")
    if ev_path is not None:
        events = read_events(ev_path)
        notes.append(f"events_{session}.csv: {len(events)} events")
    images = _read_images(found, session, config, notes)
    for note in notes:
        log.debug("%s: %s", session, note)
    return Session(
        name=session,
        world_frame="NED",
        odometry=odometry,
        groundtruth=groundtruth,
        groundtruth_node_utimes=node_utime,
        groundtruth_node_covariance=node_cov,
        measurements=measurements,
        events=events,
        images=images,
        notes=tuple(notes),
    )


def _read_measurements(
    found: _Found, session: str, config: NcltReadConfig, notes: list[str]
) -> Measurements | None:
    path = _one(found.named.get("measurements", {}).get(session), f"measurements_{session}.csv")
    if path is None:
        return None
    fallback = None
    if config.measurement_fallback_sigmas is not None:
        fallback = np.diag(np.square(np.asarray(config.measurement_fallback_sigmas, dtype=np.float64)))
    result = read_measurements(path, fallback_covariance=fallback)
    notes.extend(result.notes)
    return result.measurements


# --------------------------------------------------------------------------------------------------
# The writer


def _six_dof_lines(utime: IntArray, pose: FloatArray) -> Iterable[str]:
    """Rows ``utime,x,y,0.0,0.0,0.0,θ`` (repr floats: they read back exactly)."""
    for k in range(utime.shape[0]):
        x, y, theta = float(pose[k, 0]), float(pose[k, 1]), float(pose[k, 2])
        yield f"{int(utime[k])},{x!r},{y!r},0.0,0.0,0.0,{theta!r}\n"


def _cov_lines(utime: IntArray, planar: FloatArray | None) -> Iterable[str]:
    """Rows ``utime`` + the 21 upper-triangle entries of the 6×6 holding ``planar`` (x, y, yaw) and
    :data:`TINY_VARIANCE` for z, roll and pitch; all zero when ``planar`` is None."""
    tiny = "0.0" if planar is None else repr(TINY_VARIANCE)
    slot_of = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(TRIU6_ROWS, TRIU6_COLS, strict=True))}
    template = ["0.0"] * 21
    for i in (2, 3, 4):
        template[slot_of[(i, i)]] = tiny
    slots = [(a, b, slot_of[(int(_PLANAR[a]), int(_PLANAR[b]))]) for a in range(3) for b in range(a, 3)]
    for k in range(utime.shape[0]):
        fields = list(template)
        if planar is not None:
            for a, b, s in slots:
                fields[s] = repr(float(planar[k, a, b]))
        yield f"{int(utime[k])}," + ",".join(fields) + "\n"


def _write_lines(path: Path, lines: Iterable[str]) -> None:
    with atomic_write(path) as f:
        chunk: list[str] = []
        for line in lines:
            chunk.append(line)
            if len(chunk) >= 8192:
                f.write("".join(chunk))
                chunk.clear()
        f.write("".join(chunk))


def _require_finite_covariance(name: str, covariance: FloatArray) -> None:
    bad = np.flatnonzero(~np.isfinite(covariance).all(axis=(1, 2)))
    if bad.size:
        raise DataError(f"{name}: covariance of row {int(bad[0])} is not finite; it cannot be written")


def _write_odometry(folder: Path, odometry: Mapping[str, Odometry]) -> None:
    by_kind: dict[str, Odometry] = {}
    for name, stream in odometry.items():
        if stream.kind in by_kind:
            raise DataError(
                f"odometry streams {by_kind[stream.kind].name!r} and {name!r} are both {stream.kind}; "
                "the NCLT layout holds one of each kind"
            )
        by_kind[stream.kind] = stream
    for kind, stream in by_kind.items():
        mu_name, cov_name = (
            (ODOMETRY_100HZ, ODOMETRY_COV_100HZ) if kind == "absolute" else (ODOMETRY_REL, ODOMETRY_COV_REL)
        )
        if stream.step_covariance is not None:
            _require_finite_covariance(stream.name, stream.step_covariance)
        _write_lines(folder / mu_name, _six_dof_lines(stream.utime, stream.pose))
        if stream.step_covariance is not None:
            _write_lines(folder / cov_name, _cov_lines(stream.utime, stream.step_covariance))
        elif stream.covariance_source == "zero":
            _write_lines(folder / cov_name, _cov_lines(stream.utime, None))


def _write_images(root: Path, session: Session, progress: bool) -> None:
    import cv2

    for camera, stream in sorted(session.images.items()):
        folder = root / "images" / session.name / "lb3" / f"Cam{int(camera)}"
        frames: Iterable[int] = range(len(stream))
        if progress:
            from relocalize.progress import progress as shown

            frames = shown(frames, desc=f"Cam{camera}", unit="frame", enabled=True)
        for i in frames:
            image = np.asarray(stream.load(i))
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise DataError(
                    f"images (camera {camera}): frame {i} must be an (H, W, 3) uint8 array, "
                    f"got {image.dtype} {image.shape}"
                )
            stored = cv2.rotate(cv2.cvtColor(image, cv2.COLOR_RGB2BGR), cv2.ROTATE_90_COUNTERCLOCKWISE)
            ok, encoded = cv2.imencode(".tiff", stored)
            if not ok:
                raise DataError(f"images (camera {camera}): frame {i} could not be encoded as TIFF")
            write_bytes_atomic(folder / f"{int(stream.utime[i])}.tiff", encoded.tobytes())


def write_session(root: str | Path, session: Session, *, progress: bool = False) -> None:
    """Write ``session`` in the project's NCLT layout (DESIGN.md "Contracts") under ``root``.

    Writes ``groundtruth_<name>.csv``, ``cov_<name>.csv`` (ground-truth nodes), ``sensor_data/<name>/``
    odometry files (an absolute stream as ``odometry_mu_100hz.csv`` + ``odometry_cov_100hz.csv``, a
    relative one as ``odometry_mu.csv`` + ``odometry_cov.csv``; per-step covariances as 6×6 upper
    triangles), ``images/<name>/lb3/Cam<k>/<utime>.tiff`` (stored rotated 90° counter-clockwise from
    upright, as NCLT stores them), ``measurements_<name>.csv`` and ``events_<name>.csv``, each only when
    the session has it. Planar poses become 6-DoF rows with z = roll = pitch = 0. Every file is written
    atomically; ``read_session`` reads the result back exactly.

    Args:
        root: output folder (created).
        session: at least one odometry stream; images are rendered through their loaders.
        progress: show a tqdm progress bar while writing images.

    Raises:
        DataError: no odometry, two streams of the same kind, an unsafe session name, or a frame that
            is not an (H, W, 3) uint8 array.
    """
    base = Path(root)
    name = session.name
    if _SAFE_NAME.fullmatch(name) is None or name.endswith(("_sen", "_lb3")):
        raise DataError(f"session name {name!r} cannot be a file name (letters, digits and _.- only)")
    if not session.odometry:
        raise DataError(f"session {name}: no odometry stream to write")
    _write_odometry(base / "sensor_data" / name, session.odometry)
    if session.groundtruth is not None:
        _write_lines(
            base / f"groundtruth_{name}.csv",
            _six_dof_lines(session.groundtruth.utime, session.groundtruth.pose),
        )
    if session.groundtruth_node_utimes is not None:
        node_utime = np.asarray(session.groundtruth_node_utimes, dtype=np.int64)
        node_cov = session.groundtruth_node_covariance
        if node_cov is None or np.shape(node_cov) != (node_utime.size, 3, 3):
            raise DataError(f"session {name}: groundtruth_node_covariance must be ({node_utime.size}, 3, 3)")
        node_cov = np.asarray(node_cov, dtype=np.float64)
        _require_finite_covariance("groundtruth_node_covariance", node_cov)
        _write_lines(base / f"cov_{name}.csv", _cov_lines(node_utime, node_cov))
    if session.measurements is not None:
        write_measurements(base / f"measurements_{name}.csv", session.measurements)
    if session.events is not None:
        write_events(base / f"events_{name}.csv", session.events)
    _write_images(base, session, progress)
    log.info("wrote session %s under %s", name, base)


__all__ = [
    "NcltReadConfig",
    "detect_cumulative",
    "read_groundtruth",
    "read_groundtruth_covariance",
    "read_odometry_100hz",
    "read_odometry_relative",
    "read_session",
    "step_noise_from_cumulative",
    "write_session",
]
