"""The replay loop: Session + Measurements → accumulator → back end → estimates, metrics.

:func:`replay` is pure (no files); :func:`relocalize.replay.outputs.write_outputs` writes the results.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.backend import Backend, BackendResult, InitialPrior
from relocalize.backend.kidnap import FrameModes
from relocalize.errors import DataError, MissingInputError
from relocalize.evaluation import ReferenceCoverage, reference_at, reference_coverage
from relocalize.geometry import nearest_psd, wrap_angle
from relocalize.io.csvfiles import EstimatesJournal
from relocalize.odometry import RelativePoses, accumulate, coverage_mask, integrate
from relocalize.replay.config import ReplayConfig, parse_prior_mode
from relocalize.replay.metrics import compute_metrics
from relocalize.replay.trust import TrustTrack, apply_trust, measurement_trust
from relocalize.types import (
    MIN_MEASUREMENT_VARIANCE,
    Estimates,
    MeasurementModes,
    Measurements,
    Odometry,
    PoseSeries,
    Session,
    interpolate_poses,
)

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Replays with more frames than this show a progress bar (when ``config.progress``).
PROGRESS_MIN_FRAMES = 2000


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """What one replay produced.

    Attributes:
        session: the session replayed (for the MCAP writer).
        config: the resolved config.
        measurements: the raw measurements at the frames (after conditioning), world axes.
        online: online estimates, one row per frame (NaN rows before the first estimate).
        smoothed: whole-session smoothing, one row per frame (no covariance).
        odometry_only: dead-reckoned trajectory at the frames, anchored at the first ground-truth pose
            (or, without ground truth, at the first online estimate).
        groundtruth: ground truth at the frames it covers (inside its span and in no gap longer than
            ``config.max_groundtruth_gap_s``), or None when it covers none.
        groundtruth_coverage: which frames the ground truth covers and why the others are not scored;
            None without ground truth.
        nis: (N,) NIS of each frame's measurement (NaN without one); ``nis_dimension`` (N,) its dimension.
        counts: dropped, used, down-weighted, rejected, missing, recoveries, ...
        odometry_noise: where the odometry covariance came from (announced in logs and metrics).
        metrics: the metrics.json content.
        trust: the factors applied to each frame's stated covariance (``config.trust``; all 1 when off).
        timing_s: wall-clock seconds of each stage (accumulate, online, smoothing).
    """

    session: Session
    config: ReplayConfig
    measurements: Measurements
    online: Estimates
    smoothed: PoseSeries
    odometry_only: PoseSeries
    groundtruth: PoseSeries | None
    groundtruth_coverage: ReferenceCoverage | None
    nis: FloatArray
    nis_dimension: NDArray[np.int64]
    counts: dict[str, int | None]
    odometry_noise: str
    metrics: dict[str, Any]
    timing_s: dict[str, float]
    trust: TrustTrack | None = None


def condition_measurements(measurements: Measurements, config: ReplayConfig) -> Measurements:
    """Scale and floor measurement covariances (world axes); the caller's arrays are not modified."""
    return _condition(measurements, config)[0]


def _condition(measurements: Measurements, config: ReplayConfig) -> tuple[Measurements, dict[str, int]]:
    """:func:`condition_measurements` and how many rows each floor raised (``floored_position_sigma``:
    rows whose scaled position block had an eigenvalue below the floor's σ²; ``floored_heading_sigma``:
    full-pose rows whose scaled heading variance was below it)."""
    m = config.measurements
    cov = measurements.covariance * m.covariance_scale
    counts = {"floored_position_sigma": 0, "floored_heading_sigma": 0}
    if m.floor_position_sigma_m > 0 and len(measurements):
        floor = m.floor_position_sigma_m**2
        smallest = np.linalg.eigvalsh(cov[:, :2, :2])[:, 0]
        counts["floored_position_sigma"] = int(np.count_nonzero(smallest < floor))
        cov[:, :2, :2] = nearest_psd(cov[:, :2, :2], floor=floor)
    if m.floor_heading_sigma_rad > 0:
        full = measurements.has_heading
        floor = m.floor_heading_sigma_rad**2
        counts["floored_heading_sigma"] = int(np.count_nonzero(cov[full, 2, 2] < floor))
        cov[full, 2, 2] = np.maximum(cov[full, 2, 2], floor)
    for key, n in counts.items():
        if n:
            logger.info("%s: %d of %d measurements %s", measurements.name, n, len(measurements), key)
    modes = measurements.modes
    if modes is not None:
        modes = MeasurementModes(
            modes.row,
            modes.mode,
            modes.weight,
            modes.pose,
            _conditioned(modes.pose, modes.covariance, config),
        )
    conditioned = Measurements(
        measurements.utime, measurements.pose, cov, name=measurements.name, modes=modes
    )
    return conditioned, counts


def _conditioned(pose: FloatArray, covariance: FloatArray, config: ReplayConfig) -> FloatArray:
    """Covariances (M, 3, 3) scaled and floored as measurements' are (the modes of multimodal ones)."""
    m = config.measurements
    cov = covariance * m.covariance_scale
    if m.floor_position_sigma_m > 0 and len(cov):
        cov[:, :2, :2] = nearest_psd(cov[:, :2, :2], floor=m.floor_position_sigma_m**2)
    if m.floor_heading_sigma_rad > 0:
        full = np.isfinite(pose[:, 2])
        cov[full, 2, 2] = np.maximum(cov[full, 2, 2], m.floor_heading_sigma_rad**2)
    return cov


def require_positive_definite(frames: Measurements) -> None:
    """Refuse a frame whose measurement covariance (after scale and floors) has an eigenvalue below
    :data:`~relocalize.types.MIN_MEASUREMENT_VARIANCE`: the back end would otherwise floor it there
    without a word and trust the measurement to a micrometre.

    Raises:
        DataError: naming the measurements, the frame, its utime and the smallest eigenvalue.
    """
    w = frames.smallest_variance()
    bad = np.flatnonzero(~(w >= MIN_MEASUREMENT_VARIANCE))
    if bad.size == 0:
        return
    k = int(bad[0])
    raise DataError(
        f"{frames.name}: the covariance of the measurement at frame {k} (utime {int(frames.utime[k])}) is "
        f"not positive definite: smallest eigenvalue {w[k]:g} < {MIN_MEASUREMENT_VARIANCE:g} ({bad.size} "
        "frame(s) so); give the measurements their real covariance, or floor them with "
        "measurements.floor_position_sigma_m / floor_heading_sigma_rad (counted in metrics.json)"
    )


def initial_prior(
    config: ReplayConfig, first: Measurements, groundtruth: PoseSeries | None
) -> InitialPrior | None:
    """The back end's prior from ``config.prior`` (None for ``none``).

    Args:
        config: the resolved config.
        first: the first frame's measurement (one row).
        groundtruth: for ``truth``.

    Raises:
        MissingInputError: ``truth`` without ground truth covering the first frame.
    """
    p = config.prior
    explicit = parse_prior_mode(p.mode)
    if p.mode == "none":
        return None
    heading_known = True
    consumes = False
    if p.mode == "first":
        pose = first.pose[0].copy()
        cov = first.covariance[0] * p.first_inflation
        consumes = True
        if not np.isfinite(pose[2]):
            heading_known = False
            pose[2] = 0.0
            cov = cov.copy()
            cov[2, :] = cov[:, 2] = 0.0
            cov[2, 2] = p.uninformative_heading_sigma_rad**2
    elif p.mode == "truth":
        max_gap_us = groundtruth_max_gap_us(config)
        if (
            groundtruth is None
            or not reference_coverage(groundtruth, first.utime[:1], max_gap_us=max_gap_us).covered[0]
        ):
            raise MissingInputError(
                f"--prior truth: no ground truth at the first frame (utime {int(first.utime[0])}: outside "
                "the ground truth or in a gap longer than max_groundtruth_gap_s = "
                f"{config.max_groundtruth_gap_s:g} s)"
            )
        pose = interpolate_poses(groundtruth, first.utime[:1], max_gap_us=max_gap_us)[0]
        cov = np.diag(np.square(p.default_sigmas))
    else:
        assert explicit is not None
        pose = np.array(explicit, dtype=np.float64)
        cov = np.diag(np.square(p.default_sigmas))
    if p.sigmas is not None:
        # For a position-only first measurement the heading stays unknown: σθ is then the spread of the
        # heading prior around 0 rad.
        cov = np.diag(np.square(p.sigmas))
    pose = pose + np.asarray(p.offset, dtype=np.float64)
    pose[2] = float(wrap_angle(pose[2]))
    return InitialPrior(pose, cov, heading_known=heading_known, consumes_first_measurement=consumes)


def _frames(session: Session, measurements: Measurements, config: ReplayConfig) -> tuple[Measurements, int]:
    """The measurements inside odometry coverage (the frames) and how many were dropped."""
    odometry = session.primary_odometry(config.odometry_stream)
    inside = coverage_mask(odometry, measurements.utime, max_gap_us=int(config.max_odometry_gap_s * 1e6))
    dropped = int(np.count_nonzero(~inside))
    if dropped:
        logger.info(
            "%d of %d measurements lie outside the odometry coverage and are dropped", dropped, len(inside)
        )
    frames = measurements.slice(inside)
    if len(frames) == 0:
        raise DataError(f"none of the {len(measurements)} measurements lies inside the odometry coverage")
    return frames, dropped


def _progress(items: Iterable[int], total: int, enabled: bool) -> Iterator[int]:
    if enabled and total >= PROGRESS_MIN_FRAMES:
        from relocalize.progress import progress

        yield from progress(items, total=total, unit="frame", desc="replay", enabled=True)
    else:
        yield from items


def run_backend(
    frames: Measurements,
    relative: RelativePoses,
    prior: InitialPrior | None,
    config: ReplayConfig,
    journal: EstimatesJournal | None = None,
) -> tuple[BackendResult, dict[str, float]]:
    """Feed every frame to the back end, then smooth the whole session; each frame's online estimate
    also goes to ``journal`` when one is given (what survives an interruption)."""
    backend = Backend(config.backend_config(), prior)  # the strategy's preset, resolved now
    n = len(frames)
    t0 = time.perf_counter()
    try:
        for k in _progress(range(n), n, config.progress):
            backend.add_frame(
                int(frames.utime[k]),
                relative.delta[k - 1] if k else None,
                relative.covariance[k - 1] if k else None,
                frames.pose[k],
                frames.covariance[k],
                FrameModes.of(frames.modes, k),
            )
            if journal is not None:
                journal.append(int(frames.utime[k]), *backend.latest())
    finally:
        if journal is not None:
            journal.close()
    t1 = time.perf_counter()
    smoothed = backend.smooth()
    t2 = time.perf_counter()
    return backend.result(smoothed), {"online": t1 - t0, "smoothing": t2 - t1}


def groundtruth_max_gap_us(config: ReplayConfig) -> int:
    """``config.max_groundtruth_gap_s`` in µs: the gap rule of every error against ground truth."""
    return round(config.max_groundtruth_gap_s * 1e6)


def _groundtruth_at(
    session: Session, utime: NDArray[np.int64], max_gap_us: int
) -> tuple[PoseSeries | None, ReferenceCoverage | None]:
    """Ground truth at the frames it covers (None when it covers none) and the coverage of every frame
    (None without ground truth)."""
    gt = session.groundtruth
    if gt is None:
        return None, None
    series, coverage = reference_at(gt, utime, max_gap_us=max_gap_us, name="groundtruth")
    c = coverage.counts()
    if c["scored"] < len(utime):
        logger.info(
            "%d of %d frames are not scored against ground truth: %d inside gaps longer than %g s, "
            "%d outside its time span",
            len(utime) - c["scored"],
            len(utime),
            c["groundtruth_gap"],
            max_gap_us / 1e6,
            c["outside_groundtruth"],
        )
    return (series if len(series) else None), coverage


def replay(
    session: Session,
    measurements: Measurements,
    config: ReplayConfig | None = None,
    *,
    journal: str | Path | None = None,
) -> ReplayResult:
    """Replay one session: accumulate odometry between measurement frames, fuse, smooth, evaluate.

    Args:
        session: odometry (and ground truth, when present) in the log's world frame.
        measurements: absolute pose measurements (world-axes covariances); frames are their utimes
            inside the odometry coverage.
        config: the replay config (resolved here).
        journal: when given, an estimates CSV written frame by frame during the online pass (flushed
            every 200 frames), so that an interrupted replay keeps its online estimates so far; the
            caller removes it once the final outputs are written (``EstimatesJournal.discard``).

    Returns:
        A :class:`ReplayResult`.

    Raises:
        DataError, MissingInputError, SolverError: naming the frame where relevant.
    """
    cfg = (config if config is not None else ReplayConfig()).resolved()
    raw_frames, dropped = _frames(session, measurements, cfg)
    frames, floored = _condition(raw_frames, cfg)
    require_positive_definite(frames)
    odometry = session.primary_odometry(cfg.odometry_stream)
    t0 = time.perf_counter()
    relative = accumulate(odometry, frames.utime, cfg.accumulator)
    t_acc = time.perf_counter() - t0
    logger.info("odometry noise: %s", relative.covariance_detail)
    t0 = time.perf_counter()
    trust = measurement_trust(frames, relative, cfg.trust)
    t_trust = time.perf_counter() - t0
    if trust.online is not None:
        logger.info(
            "measurement trust (%s%s): %d of %d frames rescaled, %d guarded",
            cfg.trust.mode,
            ", do-no-harm guard" if cfg.trust.guard else "",
            int(trust.valid.sum()),
            len(frames),
            int(trust.guarded.sum()),
        )
    gt, gt_coverage = _groundtruth_at(session, frames.utime, groundtruth_max_gap_us(cfg))
    prior = initial_prior(cfg, frames.slice(slice(0, 1)), session.groundtruth)
    log = EstimatesJournal(journal) if journal is not None else None
    result, timing = run_backend(apply_trust(frames, trust), relative, prior, cfg, log)
    timing["accumulate"] = t_acc
    timing["trust"] = t_trust
    online = Estimates(
        frames.utime,
        result.online_pose,
        result.online_covariance,
        result.status,
        name="online",
        mode=result.mode,
        trust=np.column_stack([trust.position_factor, trust.heading_factor]) if cfg.trust.active else None,
    )
    valid = np.all(np.isfinite(result.smoothed_pose), axis=1)
    smoothed = PoseSeries(frames.utime[valid], result.smoothed_pose[valid], name="smoothed")
    odometry_only = _odometry_only(odometry, frames.utime, gt, online, cfg)
    counts: dict[str, int | None] = {"dropped_outside_odometry": dropped, **floored, **result.counts}
    metrics = compute_metrics(
        session=session,
        measurements=frames,
        online=online,
        smoothed=smoothed,
        odometry_only=odometry_only,
        groundtruth=gt,
        groundtruth_coverage=gt_coverage,
        nis=result.nis,
        nis_dimension=result.nis_dimension,
        counts=counts,
        odometry_noise={"source": relative.covariance_source, "detail": relative.covariance_detail},
        timing_s=timing,
        trust=trust.summary() if cfg.trust.active else None,
    )
    return ReplayResult(
        session=session,
        config=cfg,
        measurements=frames,
        online=online,
        smoothed=smoothed,
        odometry_only=odometry_only,
        groundtruth=gt,
        groundtruth_coverage=gt_coverage,
        nis=result.nis,
        nis_dimension=result.nis_dimension,
        counts=counts,
        odometry_noise=relative.covariance_detail,
        metrics=metrics,
        timing_s=timing,
        trust=trust,
    )


def _odometry_only(
    odometry: Odometry, utime: NDArray[np.int64], gt: PoseSeries | None, online: Estimates, cfg: ReplayConfig
) -> PoseSeries:
    """Dead reckoning from the first ground-truth frame (else the first online estimate)."""
    if gt is not None:
        start_idx = int(np.searchsorted(utime, gt.utime[0]))
        start = gt.pose[0]
    else:
        valid = np.flatnonzero(online.valid)
        if valid.size == 0:
            return PoseSeries(np.zeros(0, np.int64), np.zeros((0, 3)), name="odometry")
        start_idx = int(valid[0])
        start = online.pose[start_idx]
    series = integrate(odometry, utime[start_idx:], start, cfg.accumulator)
    return PoseSeries(series.utime, series.pose, series.covariance, name="odometry")
