"""The metrics of one replay (``metrics.json``; schema in docs/formats.md, "metrics.json").

Trajectories evaluated against ground truth at the frames it covers: the online estimate, the smoothed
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
from scipy.stats import chi2

from relocalize.errors import DataError
from relocalize.evaluation import ape, ape_errors, chi2_mean_bounds, compute_statistics, nees, rpe
from relocalize.types import Estimates, Measurements, PoseSeries, Session, interpolate_poses

FloatArray = NDArray[np.float64]

SCHEMA = "relocalize.replay.metrics/1"
#: Two-sided probability of the χ² bounds reported.
BOUND_PROBABILITY = 0.95


def _stats(values: FloatArray) -> dict[str, float | int] | None:
    v = values[np.isfinite(values)]
    return compute_statistics(v).as_dict() if v.size else None


def _match(
    utime: NDArray[np.int64], pose: FloatArray, reference: PoseSeries
) -> tuple[FloatArray, FloatArray]:
    """Rows of ``pose`` and ``reference`` at the utimes both have (exact matches)."""
    _, i, j = np.intersect1d(utime, reference.utime, assume_unique=True, return_indices=True)
    return pose[i], reference.pose[j]


def trajectory_errors(est: PoseSeries, ref: PoseSeries) -> dict[str, Any]:
    """An errors block (docs/formats.md §9) with relocalize.evaluation's evo definitions: APE
    translation and heading without alignment, APE translation after SE(2) alignment, RPE over one frame."""
    out: dict[str, Any] = {"n": 0}
    if len(est) == 0:
        return out
    try:
        ate = ape(est, ref, kind="trans_part")
    except DataError:
        return out  # nothing associated
    out["n"] = ate.statistics.n
    out["ate"] = {
        "translation_m": ate.statistics.as_dict(),
        "heading_rad": ape(est, ref, kind="angle_rad").statistics.as_dict(),
    }
    if ate.statistics.n >= 3:
        aligned = ape(est, ref, kind="trans_part", align="se2")
        out["ate_aligned"] = {
            "translation_m": aligned.statistics.as_dict(),
            "alignment": aligned.alignment.as_dict() if aligned.alignment is not None else None,
        }
    if ate.statistics.n >= 2:
        out["rpe"] = {
            "delta_frames": 1,
            "translation_m": rpe(est, ref, delta="1f", kind="trans_part").statistics.as_dict(),
            "heading_rad": rpe(est, ref, delta="1f", kind="angle_rad").statistics.as_dict(),
        }
    return out


def measurement_errors(measurements: Measurements, ref: PoseSeries) -> dict[str, Any]:
    """The errors block of raw measurements: APE translation (and heading where measured), no RPE —
    a position-only measurement has no relative pose."""
    est, truth = _match(measurements.utime, measurements.pose, ref)
    out: dict[str, Any] = {"n": int(est.shape[0])}
    if est.shape[0] == 0:
        return out
    full = np.isfinite(est[:, 2])
    heading = ape_errors(est[full], truth[full], "angle_rad") if np.any(full) else np.zeros(0)
    out["ate"] = {
        "translation_m": _stats(ape_errors(est, truth, "trans_part")),
        "heading_rad": _stats(heading),
    }
    return out


def _chi2_summary(values: FloatArray, dof: int) -> dict[str, Any] | None:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return None
    lo_p, hi_p = (1 - BOUND_PROBABILITY) / 2, (1 + BOUND_PROBABILITY) / 2
    single = (float(chi2.ppf(lo_p, dof)), float(chi2.ppf(hi_p, dof)))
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


def _nees(online: Estimates, groundtruth: PoseSeries) -> dict[str, Any] | None:
    """The χ² block of the online estimate's NEES (relocalize.evaluation.nees, dof 3, world axes)."""
    series = online.as_series()
    if len(series) == 0:
        return None
    try:
        result = nees(series, groundtruth, dof=3, confidence=BOUND_PROBABILITY)
    except DataError:
        return None
    return _chi2_summary(result.values, 3)


def _at_nodes(
    session: Session, trajectories: dict[str, PoseSeries], groundtruth: PoseSeries | None
) -> dict[str, Any] | None:
    nodes = session.groundtruth_node_utimes
    if nodes is None or session.groundtruth is None or groundtruth is None or len(groundtruth) < 2:
        return None
    q = nodes[(nodes >= groundtruth.utime[0]) & (nodes <= groundtruth.utime[-1])]
    if q.size == 0:
        return None
    ref = interpolate_poses(session.groundtruth, q)
    out: dict[str, Any] = {"n_nodes": int(q.size)}
    for name, series in trajectories.items():
        if len(series) < 2 or not np.all(np.isfinite(series.pose[:, 2])):
            continue
        inside = (q >= series.utime[0]) & (q <= series.utime[-1])
        if np.any(inside):
            est = PoseSeries(q[inside], interpolate_poses(series, q[inside]), name=name)
            out[name] = trajectory_errors(est, PoseSeries(q[inside], ref[inside], name="groundtruth"))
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
) -> dict[str, Any]:
    """The metrics.json dictionary (plain JSON types; NaN never appears, absent values are null)."""
    trajectories = {"online": online.as_series(), "smoothed": smoothed, "odometry": odometry_only}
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
        "trajectories": {},
        "at_groundtruth_nodes": None,
        "consistency": {"nees": None, "nis": {}},
        "timing_s": timing_s,
    }
    if groundtruth is not None:
        for name, series in trajectories.items():
            out["trajectories"][name] = trajectory_errors(series, groundtruth)
        out["trajectories"]["measurements"] = measurement_errors(measurements, groundtruth)
        out["at_groundtruth_nodes"] = _at_nodes(session, trajectories, groundtruth)
        out["consistency"]["nees"] = _nees(online, groundtruth)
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
