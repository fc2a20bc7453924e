"""Errors of a folder's series against its ground truth, under the replay's gap rule."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.evaluation import DEFAULT_MAX_GROUNDTRUTH_GAP_US, frame_errors
from relocalize.report.folder import ReplayFolder
from relocalize.types import PoseSeries

FloatArray = NDArray[np.float64]

#: Largest gap (µs) of ground truth across which an error is still computed by interpolation, unless
#: metrics.json records the replay's own (``groundtruth_coverage.max_gap_s``): the replay's rule.
GROUNDTRUTH_MAX_GAP_US = DEFAULT_MAX_GROUNDTRUTH_GAP_US


@dataclass(frozen=True)
class ErrorSeries:
    """Errors of one series against ground truth at the series' own times (world axes).

    Attributes:
        utime: (N,) µs of the frames inside the ground truth's coverage.
        error: (N, 3) estimate − truth: dx, dy (m) and wrapped dθ (rad, NaN where the series has none).
        covariance: (N, 3, 3) the series' world-axes covariance at those frames, or None.
    """

    utime: NDArray[np.int64]
    error: FloatArray
    covariance: FloatArray | None = None
    in_groundtruth_gap: int = 0
    """How many frames with an estimate were left out because they lie in a ground-truth gap."""

    @property
    def position_error(self) -> FloatArray:
        """(N,) Euclidean position error (m), as :func:`relocalize.evaluation.frame_errors` computes it."""
        e = self.error[:, :2]
        return np.asarray(np.sqrt(np.sum(e * e, axis=1)))

    def position_sigma_along_error(self) -> FloatArray | None:
        """(N,) σ of the claimed covariance along the error direction: √(eᵀΣe)/|e| (m)."""
        if self.covariance is None:
            return None
        e = self.error[:, :2]
        n2 = np.sum(e * e, axis=1)
        quad = np.einsum("ni,nij,nj->n", e, self.covariance[:, :2, :2], e)
        # Along a zero error any direction is as good: use the mean position variance.
        iso = 0.5 * (self.covariance[:, 0, 0] + self.covariance[:, 1, 1])
        return np.sqrt(np.where(n2 > 0, quad / np.where(n2 > 0, n2, 1.0), iso))

    def nees(self) -> tuple[FloatArray, int] | None:
        """(N,) NEES eᵀΣ⁻¹e and its dimension (3, or 2 where headings are absent), or None."""
        if self.covariance is None:
            return None
        has_heading = np.all(np.isfinite(self.error[:, 2]))
        dof = 3 if has_heading else 2
        e = self.error[:, :dof]
        cov = self.covariance[:, :dof, :dof]
        good = np.all(np.isfinite(cov), axis=(1, 2)) & np.all(np.isfinite(e), axis=1)
        out = np.full(e.shape[0], np.nan)
        if np.any(good):
            sol = np.linalg.solve(cov[good], e[good][..., None])[..., 0]
            out[good] = np.sum(e[good] * sol, axis=1)
        return out, dof


def errors_against(
    groundtruth: PoseSeries,
    utime: NDArray[np.int64],
    pose: FloatArray,
    covariance: FloatArray | None = None,
    *,
    max_gap_us: int = GROUNDTRUTH_MAX_GAP_US,
) -> ErrorSeries:
    """Errors of poses at ``utime`` against ``groundtruth`` interpolated there
    (:func:`relocalize.evaluation.frame_errors`, the replay's error and gap rule); frames without an
    estimate, outside the ground truth's span or in gaps longer than ``max_gap_us`` are left out (those
    with an estimate in a gap counted)."""
    errors = frame_errors(groundtruth, utime, pose, max_gap_us=max_gap_us)
    ok = errors.scored
    cov = None if covariance is None else covariance[ok]
    in_gap = int(np.count_nonzero(errors.coverage.in_gap & ~errors.no_estimate))
    return ErrorSeries(errors.utime[ok], errors.error[ok], cov, in_gap)


def groundtruth_max_gap_us(metrics: Mapping[str, Any]) -> int:
    """The gap rule the replay recorded in metrics.json (``groundtruth_coverage.max_gap_s``), else
    :data:`GROUNDTRUTH_MAX_GAP_US`."""
    block = metrics.get("groundtruth_coverage")
    gap_s = block.get("max_gap_s") if isinstance(block, Mapping) else None
    if isinstance(gap_s, (int, float)) and not isinstance(gap_s, bool) and 0 < gap_s < 1e9:
        return round(gap_s * 1e6)
    return GROUNDTRUTH_MAX_GAP_US


def error_statistics(values: FloatArray) -> dict[str, float]:
    """RMSE, mean, median, 95th percentile, maximum and count of the finite values; empty when none."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {}
    return {
        "rmse": float(np.sqrt(np.mean(v * v))),
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "p95": float(np.quantile(v, 0.95)),
        "max": float(np.max(v)),
        "frames": float(v.size),
    }


def errors_by_series(folder: ReplayFolder) -> dict[str, ErrorSeries]:
    """The errors of every series the folder holds (online, smoothed, measurements, odometry), those with
    at least one scored frame."""
    gt = folder.groundtruth
    if gt is None or len(gt) == 0:
        return {}
    out: dict[str, ErrorSeries] = {}
    gap = groundtruth_max_gap_us(folder.metrics)
    if folder.estimates is not None:
        est = folder.estimates
        out["online"] = errors_against(gt, est.utime, est.pose, est.covariance, max_gap_us=gap)
    elif folder.online is not None:
        out["online"] = errors_against(gt, folder.online.utime, folder.online.pose, max_gap_us=gap)
    if folder.smoothed is not None:
        out["smoothed"] = errors_against(gt, folder.smoothed.utime, folder.smoothed.pose, max_gap_us=gap)
    if folder.measurements is not None:
        m = folder.measurements
        out["measurements"] = errors_against(gt, m.utime, m.pose, m.covariance, max_gap_us=gap)
    if folder.odometry is not None:
        out["odometry"] = errors_against(gt, folder.odometry.utime, folder.odometry.pose, max_gap_us=gap)
    return {k: v for k, v in out.items() if v.utime.size}
