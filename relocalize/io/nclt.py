"""NCLT logs read into a :class:`~relocalize.types.Session`: files found by name under a root, in any of the
downloaders' layouts (:mod:`relocalize.io.nclt_layout`), and the writer of the project's layout beside it
(:func:`write_session`, from :mod:`relocalize.io.nclt_write`).

File formats are those of docs/formats.md §1 (NCLT's own description, made exact): headerless comma CSV,
column 0 ``utime`` (int64 µs), 6-DoF rows ``x, y, z, roll, pitch, yaw`` (m, rad, NED / FRD,
R = Rz(yaw)·Ry(pitch)·Rx(roll)), covariances as the 21-entry row-major upper triangle of a 6×6 in the
order (x, y, z, roll, pitch, yaw). Everything is reduced to planar (x, y, θ) with θ the azimuth of the
body x axis, in the log's own NED world frame (:mod:`relocalize.io.nclt_planar`, which also turns a
cumulative odometry covariance into per-step noise).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import InputFormatError, MissingInputError
from relocalize.io.csvfiles import read_events, read_measurements
from relocalize.io.nclt_layout import (
    COV_COLUMNS,
    IMAGE_NAME,
    ODOMETRY_100HZ,
    ODOMETRY_COV_100HZ,
    ODOMETRY_COV_REL,
    ODOMETRY_REL,
    POSE_COLUMNS,
    FoundFiles,
    choose_session,
    find_files,
    one_path,
)
from relocalize.io.nclt_planar import (
    detect_cumulative,
    floor_covariances,
    planar_from_triu,
    planar_heading,
    planar_increments,
    step_noise_from_cumulative,
)
from relocalize.io.nclt_write import write_session
from relocalize.io.textio import parse_numeric_file, require_finite, require_psd, utime_column
from relocalize.types import ImageStream, Measurements, Odometry, PoseSeries, Session

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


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
# Ground truth


def _read_pose_rows(path: Path, what: str) -> tuple[IntArray, FloatArray]:
    """A 7-column pose file (no NaN allowed) as utime (N,) and rows (N, 6)."""
    table = parse_numeric_file(path, POSE_COLUMNS, what)
    utime = utime_column(path, table[:, 0])
    require_finite(path, table, POSE_COLUMNS)
    return utime, table[:, 1:]


def _read_cov_rows(path: Path, what: str) -> tuple[IntArray, FloatArray]:
    """A 22-column covariance file as utime (N,) and the (N, 21) upper triangles (finite)."""
    table = parse_numeric_file(path, COV_COLUMNS, what)
    utime = utime_column(path, table[:, 0])
    require_finite(path, table, COV_COLUMNS)
    return utime, table[:, 1:]


def read_groundtruth(path: str | Path, *, name: str = "groundtruth") -> tuple[PoseSeries, int]:
    """``groundtruth_<date>.csv`` as planar poses in NED.

    Rows holding NaN in any pose column are dropped (docs/formats.md §1.3: NCLT files start with some);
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
    theta = planar_heading(kept[:, 4], kept[:, 5], kept[:, 6])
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
    pose = np.stack([rows[:, 0], rows[:, 1], planar_heading(rows[:, 3], rows[:, 4], rows[:, 5])], axis=1)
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
        m = IMAGE_NAME.fullmatch(name)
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
    found: FoundFiles, session: str, config: NcltReadConfig, notes: list[str]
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


def _odometry_path(found: FoundFiles, session: str, name: str, notes: list[str]) -> Path | None:
    path = one_path(found.odometry.get(session, {}).get(name), name)
    if path is None and None in found.odometry:
        path = one_path(found.odometry[None].get(name), name)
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
    found = find_files(base)
    session = choose_session(base, found, date)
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
    gt_path = one_path(found.named.get("groundtruth", {}).get(session), f"groundtruth_{session}.csv")
    if gt_path is not None:
        groundtruth, dropped = read_groundtruth(gt_path)
        notes.extend(_gt_notes(groundtruth, dropped, config))
    else:
        notes.append(f"groundtruth_{session}.csv missing: no evaluation against ground truth")
    node_utime = node_cov = None
    cov_path = one_path(found.named.get("cov", {}).get(session), f"cov_{session}.csv")
    if cov_path is not None:
        node_utime, node_cov = read_groundtruth_covariance(cov_path, config.psd_tolerance)
        notes.append(f"cov_{session}.csv: {node_utime.size} ground-truth graph nodes")
    measurements = _read_measurements(found, session, config, notes)
    events = None
    ev_path = one_path(found.named.get("events", {}).get(session), f"events_{session}.csv")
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
    found: FoundFiles, session: str, config: NcltReadConfig, notes: list[str]
) -> Measurements | None:
    path = one_path(found.named.get("measurements", {}).get(session), f"measurements_{session}.csv")
    if path is None:
        return None
    fallback = None
    if config.measurement_fallback_sigmas is not None:
        fallback = np.diag(np.square(np.asarray(config.measurement_fallback_sigmas, dtype=np.float64)))
    result = read_measurements(path, fallback_covariance=fallback)
    notes.extend(result.notes)
    return result.measurements


__all__ = [
    "NcltReadConfig",
    "read_groundtruth",
    "read_groundtruth_covariance",
    "read_odometry_100hz",
    "read_odometry_relative",
    "read_session",
    "write_session",
]
