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
from relocalize.errors import DataError, MissingInputError
from relocalize.geometry import nearest_psd, wrap_angle
from relocalize.io.csvfiles import EstimatesJournal
from relocalize.odometry import RelativePoses, accumulate, coverage_mask, integrate
from relocalize.replay.config import ReplayConfig, parse_prior_mode
from relocalize.replay.metrics import compute_metrics
from relocalize.types import Estimates, Measurements, Odometry, PoseSeries, Session, interpolate_poses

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
        groundtruth: ground truth at the frames it covers, or None.
        nis: (N,) NIS of each frame's measurement (NaN without one); ``nis_dimension`` (N,) its dimension.
        counts: dropped, used, down-weighted, rejected, missing, recoveries, ...
        odometry_noise: where the odometry covariance came from (announced in logs and metrics).
        metrics: the metrics.json content.
        timing_s: wall-clock seconds of each stage (accumulate, online, smoothing).
    """

    session: Session
    config: ReplayConfig
    measurements: Measurements
    online: Estimates
    smoothed: PoseSeries
    odometry_only: PoseSeries
    groundtruth: PoseSeries | None
    nis: FloatArray
    nis_dimension: NDArray[np.int64]
    counts: dict[str, int | None]
    odometry_noise: str
    metrics: dict[str, Any]
    timing_s: dict[str, float]


def condition_measurements(measurements: Measurements, config: ReplayConfig) -> Measurements:
    """Scale and floor measurement covariances (world axes); the caller's arrays are not modified."""
    m = config.measurements
    cov = measurements.covariance * m.covariance_scale
    if m.floor_position_sigma_m > 0:
        cov[:, :2, :2] = nearest_psd(cov[:, :2, :2], floor=m.floor_position_sigma_m**2)
    if m.floor_heading_sigma_rad > 0:
        full = measurements.has_heading
        cov[full, 2, 2] = np.maximum(cov[full, 2, 2], m.floor_heading_sigma_rad**2)
    return Measurements(measurements.utime, measurements.pose, cov, name=measurements.name)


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
        if groundtruth is None or not (groundtruth.utime[0] <= first.utime[0] <= groundtruth.utime[-1]):
            raise MissingInputError(
                f"--prior truth: no ground truth at the first frame (utime {int(first.utime[0])})"
            )
        pose = interpolate_poses(groundtruth, first.utime[:1])[0]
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
        from tqdm import tqdm

        yield from tqdm(items, total=total, unit="frame", desc="replay")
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


def _groundtruth_at(session: Session, utime: NDArray[np.int64]) -> PoseSeries | None:
    gt = session.groundtruth
    if gt is None or len(gt) < 2:
        return None
    inside = (utime >= gt.utime[0]) & (utime <= gt.utime[-1])
    if not np.any(inside):
        return None
    q = utime[inside]
    return PoseSeries(q, interpolate_poses(gt, q), name="groundtruth")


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
    frames, dropped = _frames(session, condition_measurements(measurements, cfg), cfg)
    odometry = session.primary_odometry(cfg.odometry_stream)
    t0 = time.perf_counter()
    relative = accumulate(odometry, frames.utime, cfg.accumulator)
    t_acc = time.perf_counter() - t0
    logger.info("odometry noise: %s", relative.covariance_detail)
    gt = _groundtruth_at(session, frames.utime)
    prior = initial_prior(cfg, frames.slice(slice(0, 1)), session.groundtruth)
    log = EstimatesJournal(journal) if journal is not None else None
    result, timing = run_backend(frames, relative, prior, cfg, log)
    timing["accumulate"] = t_acc
    online = Estimates(
        frames.utime, result.online_pose, result.online_covariance, result.status, name="online"
    )
    valid = np.all(np.isfinite(result.smoothed_pose), axis=1)
    smoothed = PoseSeries(frames.utime[valid], result.smoothed_pose[valid], name="smoothed")
    odometry_only = _odometry_only(odometry, frames.utime, gt, online, cfg)
    counts: dict[str, int | None] = {"dropped_outside_odometry": dropped, **result.counts}
    metrics = compute_metrics(
        session=session,
        measurements=frames,
        online=online,
        smoothed=smoothed,
        odometry_only=odometry_only,
        groundtruth=gt,
        nis=result.nis,
        nis_dimension=result.nis_dimension,
        counts=counts,
        odometry_noise={"source": relative.covariance_source, "detail": relative.covariance_detail},
        timing_s=timing,
    )
    return ReplayResult(
        session=session,
        config=cfg,
        measurements=frames,
        online=online,
        smoothed=smoothed,
        odometry_only=odometry_only,
        groundtruth=gt,
        nis=result.nis,
        nis_dimension=result.nis_dimension,
        counts=counts,
        odometry_noise=relative.covariance_detail,
        metrics=metrics,
        timing_s=timing,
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
