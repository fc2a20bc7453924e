"""The metrics of one replay (``metrics.json``; schema in docs/formats.md, "metrics.json").

Trajectories evaluated against ground truth at the frames it covers — inside its time span and in no gap
longer than the replay's ``max_groundtruth_gap_s`` — with :func:`relocalize.evaluation.frame_errors`, the
error every score uses (the report's, a sweep's); the other frames are not scored, and
``groundtruth_coverage`` says how many and why: the online estimate, the smoothed
trajectory, the raw measurements and odometry alone (anchored at the first ground-truth pose). For each:
ATE (absolute translation and heading error, without alignment — the map frame is the reference — and
after an SE(2) Umeyama alignment, as evo's ``-a``) and RPE over consecutive frames (evo's RPE with
delta = 1 frame). On NCLT also at the ground truth's graph-node times, where it is precise. Consistency:
NEES of the online estimate (dof 3) and NIS of each measurement (dof 3 full pose, 2 position-only), with
two-sided 95 % χ² bounds of their means and the fraction of single values inside the per-sample bounds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.evaluation import (
    FrameErrors,
    ReferenceCoverage,
    ape,
    chi2_mean_bounds,
    compute_statistics,
    frame_errors,
    nees,
    reference_coverage,
    rpe,
    rpe_errors,
)
from relocalize.stats import chi2_quantile
from relocalize.types import Estimates, Measurements, PoseSeries, Session, interpolate_poses

FloatArray = NDArray[np.float64]

SCHEMA = "relocalize.replay.metrics/1"
#: Two-sided probability of the χ² bounds reported.
BOUND_PROBABILITY = 0.95


def _stats(values: FloatArray) -> dict[str, float | int] | None:
    v = values[np.isfinite(values)]
    return compute_statistics(v).as_dict() if v.size else None


def trajectory_errors(
    errors: FrameErrors, frames: NDArray[np.int64] | None = None, name: str = "estimate"
) -> dict[str, Any]:
    """An errors block (docs/formats.md §9) of a trajectory's per-frame errors, with relocalize.evaluation's
    evo definitions: APE translation and heading without alignment (the scored frames' errors), APE
    translation after SE(2) alignment, RPE over one frame.

    ``frames``: every frame time of the replay (sorted), scored or not; given, the RPE pairs only rows
    that are consecutive frames, so that a pair never spans frames left out (a ground-truth gap).
    """
    scored = errors.scored
    n = int(np.count_nonzero(scored))
    out: dict[str, Any] = {"n": n}
    if n == 0:
        return out
    what = f"APE of {name}"
    out["ate"] = {
        "translation_m": compute_statistics(errors.position_m[scored], what=what).as_dict(),
        "heading_rad": compute_statistics(errors.heading_rad[scored], what=what).as_dict(),
    }
    est, ref = errors.scored_series(name)
    if n >= 3:
        aligned = ape(est, ref, kind="trans_part", align="se2")
        out["ate_aligned"] = {
            "translation_m": aligned.statistics.as_dict(),
            "alignment": aligned.alignment.as_dict() if aligned.alignment is not None else None,
        }
    if frames is not None:
        block = _rpe_consecutive_frames(est, ref, frames)
        if block is not None:
            out["rpe"] = block
    elif n >= 2:
        out["rpe"] = {
            "delta_frames": 1,
            "translation_m": rpe(est, ref, delta="1f", kind="trans_part").statistics.as_dict(),
            "heading_rad": rpe(est, ref, delta="1f", kind="angle_rad").statistics.as_dict(),
        }
    return out


def _rpe_consecutive_frames(
    est: PoseSeries, ref: PoseSeries, frames: NDArray[np.int64]
) -> dict[str, Any] | None:
    """evo's RPE with delta = 1 frame over the rows ``est`` and ``ref`` share exactly, pairing only
    rows that are consecutive in ``frames``; None when no such pair exists."""
    common, i, j = np.intersect1d(est.utime, ref.utime, assume_unique=True, return_indices=True)
    k = np.searchsorted(frames, common)
    start = np.flatnonzero(np.diff(k) == 1)
    if start.size == 0:
        return None
    pairs = np.stack([start, start + 1], axis=1).astype(np.int64)
    p, q = est.pose[i], ref.pose[j]
    return {
        "delta_frames": 1,
        "translation_m": compute_statistics(rpe_errors(p, q, pairs, "trans_part")).as_dict(),
        "heading_rad": compute_statistics(rpe_errors(p, q, pairs, "angle_rad")).as_dict(),
    }


def measurement_errors(errors: FrameErrors) -> dict[str, Any]:
    """The errors block of raw measurements' per-frame errors: APE translation (and heading where
    measured), no RPE — a position-only measurement has no relative pose."""
    scored = errors.scored
    out: dict[str, Any] = {"n": int(np.count_nonzero(scored))}
    if out["n"] == 0:
        return out
    out["ate"] = {
        "translation_m": _stats(errors.position_m[scored]),
        "heading_rad": _stats(errors.heading_rad[scored]),
    }
    return out


def _chi2_summary(values: FloatArray, dof: int) -> dict[str, Any] | None:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    lo_p, hi_p = (1 - BOUND_PROBABILITY) / 2, (1 + BOUND_PROBABILITY) / 2
    single = (chi2_quantile(lo_p, dof), chi2_quantile(hi_p, dof))
    return {
        "dof": dof,
        "n": int(v.size),
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "mean_bounds_95": list(chi2_mean_bounds(int(v.size), dof, BOUND_PROBABILITY)),
        "sample_bounds_95": list(single),
        "fraction_inside_95": float(np.mean((v >= single[0]) & (v <= single[1]))),
        "fraction_above_95": float(np.mean(v > single[1])),
    }


def _coverage_block(coverage: ReferenceCoverage | None) -> dict[str, Any] | None:
    """metrics.json's ``groundtruth_coverage``: the gap rule, the frames scored, the others and why."""
    if coverage is None:
        return None
    counts = coverage.counts()
    scored = counts.pop("scored")
    gap_s = None if coverage.max_gap_us is None else coverage.max_gap_us / 1e6
    return {"max_gap_s": gap_s, "frames_scored": scored, "frames_not_scored": counts}


def _nees(online: PoseSeries, errors: FrameErrors) -> dict[str, Any] | None:
    """The χ² block of the online estimate's NEES at its scored frames (relocalize.evaluation.nees, dof 3,
    world axes); ``errors`` are the errors of ``online``'s rows."""
    if not np.any(errors.scored):
        return None
    _, truth = errors.scored_series()
    try:
        result = nees(online.slice(errors.scored), truth, dof=3, confidence=BOUND_PROBABILITY)
    except DataError:
        return None
    return _chi2_summary(result.values, 3)


def _at_nodes(
    session: Session,
    trajectories: dict[str, PoseSeries],
    groundtruth: PoseSeries | None,
    max_gap_us: int | None,
) -> dict[str, Any] | None:
    nodes = session.groundtruth_node_utimes
    if nodes is None or session.groundtruth is None or groundtruth is None or len(groundtruth) < 2:
        return None
    within = nodes[(nodes >= groundtruth.utime[0]) & (nodes <= groundtruth.utime[-1])]
    if within.size == 0:
        return None
    coverage = reference_coverage(session.groundtruth, within, max_gap_us=max_gap_us)
    q = within[coverage.covered]
    out: dict[str, Any] = {
        "n_nodes": int(q.size),
        "n_nodes_in_groundtruth_gap": int(np.count_nonzero(coverage.in_gap)),
    }
    if q.size == 0:
        return out
    for name, series in trajectories.items():
        if len(series) < 2 or not np.all(np.isfinite(series.pose[:, 2])):
            continue
        inside = (q >= series.utime[0]) & (q <= series.utime[-1])
        if np.any(inside):
            at_nodes = interpolate_poses(series, q[inside])
            errors = frame_errors(session.groundtruth, q[inside], at_nodes, max_gap_us=max_gap_us)
            out[name] = trajectory_errors(errors, frames=within, name=name)
    return out


def declared_kidnaps(online: Estimates) -> list[dict[str, Any]]:
    """The frames whose status is ``kidnap``: utime, frame index and the re-localized pose (x, y, θ)."""
    rows = [i for i, st in enumerate(online.status) if st == "kidnap"]
    return [
        {"utime": int(online.utime[i]), "frame": i, "pose": [float(v) for v in online.pose[i]]} for i in rows
    ]


def compute_metrics(
    *,
    session: Session,
    measurements: Measurements,
    online: Estimates,
    smoothed: PoseSeries,
    odometry_only: PoseSeries,
    groundtruth: PoseSeries | None,
    nis: FloatArray,
    nis_dimension: NDArray[np.int64],
    counts: dict[str, int | None],
    odometry_noise: dict[str, str],
    timing_s: dict[str, float],
    groundtruth_coverage: ReferenceCoverage | None = None,
    trust: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The metrics.json dictionary (plain JSON types; NaN never appears, absent values are null).

    ``groundtruth`` holds the ground truth at the frames it covers (``groundtruth_coverage`` says which
    and why the others are not); every error and NEES is computed at those frames only, by
    :func:`relocalize.evaluation.frame_errors` from the session's ground truth under the same gap rule.
    ``trust`` is the measurement-trust summary (:meth:`relocalize.replay.trust.TrustTrack.summary`).
    """
    every_frame = {"online": online.as_series(), "smoothed": smoothed, "odometry": odometry_only}
    out: dict[str, Any] = {
        "schema": SCHEMA,
        "session": session.name,
        "world_frame": session.world_frame,
        "frames": len(online),
        "first_estimate_utime": int(online.utime[online.valid][0]) if np.any(online.valid) else None,
        "counts": counts,
        "kidnaps_declared": declared_kidnaps(online),
        "odometry_noise": odometry_noise,
        "groundtruth": groundtruth is not None,
        "groundtruth_coverage": _coverage_block(groundtruth_coverage),
        "trajectories": {},
        "at_groundtruth_nodes": None,
        "consistency": {"nees": None, "nis": {}},
        "timing_s": timing_s,
        "trust": trust,
    }
    if groundtruth is not None and session.groundtruth is not None:
        max_gap_us = groundtruth_coverage.max_gap_us if groundtruth_coverage is not None else None
        errors = {
            name: frame_errors(session.groundtruth, series.utime, series.pose, max_gap_us=max_gap_us)
            for name, series in every_frame.items()
        }
        for name, e in errors.items():
            out["trajectories"][name] = trajectory_errors(e, frames=online.utime, name=name)
        out["trajectories"]["measurements"] = measurement_errors(
            frame_errors(session.groundtruth, measurements.utime, measurements.pose, max_gap_us=max_gap_us)
        )
        # Estimates exist at every frame: interpolated at the nodes from all of them, not across a hole.
        out["at_groundtruth_nodes"] = _at_nodes(session, every_frame, groundtruth, max_gap_us)
        out["consistency"]["nees"] = _nees(every_frame["online"], errors["online"])
    for dim, name in ((3, "full_pose"), (2, "position_only")):
        summary = _chi2_summary(nis[nis_dimension == dim], dim)
        if summary is not None:
            out["consistency"]["nis"][name] = summary
    return _clean(out)


def _clean(obj: Any) -> Any:
    """NaN/inf → None, numpy scalars → Python, recursively."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj
