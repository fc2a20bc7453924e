"""Filter consistency: NEES/ANEES of estimates against ground truth, NIS of measurements.

NEES of an estimate x̂ with covariance P against the truth x: ε = eᵀ P⁻¹ e. The covariances of estimates
in this project are in **world axes** (Estimates, PoseSeries), so the error vector is taken in the same
tangent convention: e = (x̂ − x, ŷ − y, wrap(θ̂ − θ)), the position difference on the world axes and the
wrapped heading difference. How that matches GTSAM: its marginal Σ_body is the covariance of ξ with
x = x̂ ⊕ Exp(ξ) on x̂'s body axes; to first order x − x̂ = (R(θ̂) ξ_xy, ξ_θ) = Aᵀ ξ with A = diag(R(θ̂)ᵀ, 1),
so −e has covariance Aᵀ Σ_body A = Σ_world, exactly the rotation the back end applies before writing a
marginal (``geometry.covariance_body_to_world``). An unrotated body-axes covariance fails this test as soon
as the covariance is anisotropic and the heading turns. ``dof = 2`` uses the position part only
(position-only estimates or measurements).

For N samples of a consistent estimator N · ANEES ~ χ²(N · d), so the two-sided 95 % bounds of the mean
are ``chi2.ppf([0.025, 0.975], N·d) / N``; the per-sample bounds ``chi2.ppf([0.025, 0.975], d)`` give the
fraction of samples inside, which should be close to 0.95. The same holds for NIS with the innovation
covariance S = Σ_meas + Σ_pred (mixed dimensions: d is summed over the samples).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize import geometry
from relocalize.errors import DataError
from relocalize.evaluation.association import DEFAULT_MAX_TIME_DIFF_US, associate
from relocalize.stats import chi2_quantile
from relocalize.types import FloatArray, IntArray, Measurements, PoseSeries


@dataclass(frozen=True, eq=False)
class ConsistencyResult:
    """Normalised squared errors and their χ² test.

    Attributes:
        statistic: ``"nees"`` or ``"nis"``.
        values: (N,) ε_i.
        dof: (N,) dimension of each sample.
        utime: (N,) time of each sample.
        mean: ANEES / ANIS = mean(ε).
        bounds: two-sided bounds of the mean at ``confidence`` for a consistent estimator.
        fraction_inside: fraction of samples inside their own per-sample bounds.
        confidence: e.g. 0.95.
    """

    statistic: str
    values: FloatArray
    dof: IntArray
    utime: IntArray
    mean: float
    bounds: tuple[float, float]
    fraction_inside: float
    confidence: float

    @property
    def n(self) -> int:
        return int(self.values.shape[0])

    @property
    def consistent(self) -> bool:
        """Whether the mean lies inside its bounds."""
        return bool(self.bounds[0] <= self.mean <= self.bounds[1])

    @property
    def verdict(self) -> str:
        """``"consistent"``, ``"overconfident"`` (mean above the bounds) or ``"underconfident"``."""
        if self.mean > self.bounds[1]:
            return "overconfident"
        return "underconfident" if self.mean < self.bounds[0] else "consistent"

    def as_dict(self) -> dict[str, object]:
        return {
            "statistic": self.statistic,
            "n": self.n,
            "dof": sorted({int(d) for d in self.dof}),
            "mean": self.mean,
            "bounds": list(self.bounds),
            "confidence": self.confidence,
            "fraction_inside": self.fraction_inside,
            "verdict": self.verdict,
        }


def chi2_mean_bounds(n: int, dof: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the mean of n χ²(dof) samples: chi2.ppf([α/2, 1 − α/2], n·dof) / n."""
    if n <= 0 or dof <= 0:
        raise DataError(f"chi² bounds need n > 0 and dof > 0, got n = {n}, dof = {dof}")
    alpha = 1.0 - confidence
    lo, hi = chi2_quantile([alpha / 2.0, 1.0 - alpha / 2.0], n * dof) / n
    return float(lo), float(hi)


def _quadratic_forms(e: FloatArray, cov: FloatArray, what: str, utime: IntArray) -> FloatArray:
    """eᵢᵀ Σᵢ⁻¹ eᵢ for (N, d) errors and (N, d, d) covariances, naming the first singular one."""
    try:
        sol = np.linalg.solve(cov, e[..., None])[..., 0]
    except np.linalg.LinAlgError:
        bad = [i for i in range(cov.shape[0]) if np.linalg.matrix_rank(cov[i]) < cov.shape[-1]]
        raise DataError(
            f"{what}: covariance at utime {int(utime[bad[0]]) if bad else '?'} is singular"
        ) from None
    return np.asarray(np.einsum("...i,...i->...", e, sol))


def _result(
    statistic: str, values: FloatArray, dof: IntArray, utime: IntArray, confidence: float
) -> ConsistencyResult:
    n = values.shape[0]
    if n == 0:
        raise DataError(f"{statistic}: no samples")
    total = int(dof.sum())
    alpha = 1.0 - confidence
    lo_all, hi_all = chi2_quantile([alpha / 2.0, 1.0 - alpha / 2.0], total) / n
    lo = chi2_quantile(alpha / 2.0, dof)
    hi = chi2_quantile(1.0 - alpha / 2.0, dof)
    inside = float(np.mean((values >= lo) & (values <= hi)))
    return ConsistencyResult(
        statistic,
        values,
        dof,
        utime,
        float(np.mean(values)),
        (float(lo_all), float(hi_all)),
        inside,
        confidence,
    )


def pose_error_world(est_pose: FloatArray, true_pose: FloatArray) -> FloatArray:
    """(N, 3) e = (x̂ − x, ŷ − y, wrap(θ̂ − θ)): the world-axes tangent error of the module docstring."""
    e = est_pose - true_pose
    e[:, 2] = geometry.wrap_angle(e[:, 2])
    return e


def nees(
    est: PoseSeries,
    truth: PoseSeries,
    *,
    dof: Literal[2, 3] = 3,
    max_time_diff_us: int = DEFAULT_MAX_TIME_DIFF_US,
    confidence: float = 0.95,
) -> ConsistencyResult:
    """NEES of estimates (with world-axes covariances) against associated ground truth.

    Args:
        est: estimates; ``covariance`` (N, 3, 3) in world axes is required.
        truth: ground truth, associated by nearest time (evo's rule) within ``max_time_diff_us``.
        dof: 3 for the full pose, 2 for position only.
        confidence: of the χ² bounds.

    Raises:
        DataError: no covariance, nothing associated, or a singular covariance.
    """
    if est.covariance is None:
        raise DataError(f"NEES: {est.name} has no covariance")
    if dof not in (2, 3):
        raise DataError(f"NEES: dof must be 2 or 3, got {dof}")
    assoc = associate(est, truth, max_time_diff_us=max_time_diff_us)
    e = pose_error_world(est.pose[assoc.est_index], truth.pose[assoc.ref_index])[:, :dof]
    cov = est.covariance[assoc.est_index][:, :dof, :dof]
    utime = est.utime[assoc.est_index]
    values = _quadratic_forms(e, cov, f"NEES of {est.name}", utime)
    return _result("nees", values, np.full(values.shape, dof, np.int64), utime, confidence)


def nis(
    innovation: FloatArray,
    innovation_covariance: FloatArray,
    *,
    utime: IntArray | None = None,
    confidence: float = 0.95,
) -> ConsistencyResult:
    """NIS of innovations ν (N, d) with covariances S (N, d, d): νᵀ S⁻¹ ν (heading parts already wrapped)."""
    nu = np.asarray(innovation, dtype=np.float64)
    s = np.asarray(innovation_covariance, dtype=np.float64)
    if nu.ndim != 2 or s.shape != (*nu.shape, nu.shape[1]):
        raise DataError(
            f"NIS: innovation (N, d) and covariance (N, d, d) expected, got {nu.shape}, {s.shape}"
        )
    t = np.arange(nu.shape[0], dtype=np.int64) if utime is None else np.asarray(utime, dtype=np.int64)
    values = _quadratic_forms(nu, s, "NIS", t)
    return _result("nis", values, np.full(values.shape, nu.shape[1], np.int64), t, confidence)


def measurement_nis(
    measurements: Measurements,
    predicted: PoseSeries,
    *,
    max_time_diff_us: int = DEFAULT_MAX_TIME_DIFF_US,
    confidence: float = 0.95,
) -> ConsistencyResult:
    """NIS of measurements against predicted poses: ν = z − x̂ (world axes, heading wrapped),
    S = Σ_z + Σ_x̂ (both world axes). Full-pose rows use d = 3, position-only rows d = 2.

    Args:
        measurements: absolute measurements (world-axes covariance; θ NaN for position-only).
        predicted: predicted poses with world-axes covariance, associated by nearest time.
    """
    if predicted.covariance is None:
        raise DataError(f"NIS: {predicted.name} has no covariance")
    meas_series = PoseSeries(measurements.utime, np.nan_to_num(measurements.pose), name=measurements.name)
    assoc = associate(meas_series, predicted, max_time_diff_us=max_time_diff_us)
    z = measurements.pose[assoc.est_index]
    x = predicted.pose[assoc.ref_index]
    s = np.nan_to_num(measurements.covariance[assoc.est_index]) + predicted.covariance[assoc.ref_index]
    full: NDArray[np.bool_] = np.isfinite(z[:, 2])
    nu = z - x
    nu[:, 2] = geometry.wrap_angle(np.nan_to_num(nu[:, 2]))
    utime = measurements.utime[assoc.est_index]
    values = np.empty(z.shape[0])
    if np.any(full):
        values[full] = _quadratic_forms(nu[full], s[full], "NIS", utime[full])
    if np.any(~full):
        values[~full] = _quadratic_forms(nu[~full, :2], s[~full, :2, :2], "NIS", utime[~full])
    return _result("nis", values, np.where(full, 3, 2).astype(np.int64), utime, confidence)
