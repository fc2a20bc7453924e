"""Calibration of predicted covariances and the consistency statistics (NEES, χ² coverage).

Position (2 dof) and heading (1 dof) get separate scale factors, fitted on a validation split so that
the **median** NEES of each part equals the median of its χ² distribution, which is robust to the
heavy tails a regressor's errors have (a few look-alike places give huge errors). The scales multiply
the position block, the heading variance, and (by their geometric mean) the cross terms.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from relocalize.errors import DataError
from relocalize.geometry import wrap_angle
from relocalize.types import FloatArray

COVERAGE_LEVELS: tuple[float, ...] = (0.68, 0.95, 0.99)


def pose_errors(mean: FloatArray, truth: FloatArray) -> FloatArray:
    """(N, 3) errors (x̂ − x, ŷ − y, wrap(θ̂ − θ)) in metres and radians."""
    e = np.asarray(mean, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def nees_parts(error: FloatArray, covariance: FloatArray) -> dict[str, FloatArray]:
    """Per-frame NEES of the position block (2 dof), heading (1 dof) and the full pose (3 dof).

    Args:
        error: (N, 3) errors; covariance: (N, 3, 3) world axes.
    """
    if error.shape[0] != covariance.shape[0]:
        raise DataError(f"{error.shape[0]} errors but {covariance.shape[0]} covariances")
    ep = error[:, :2, None]
    pos = (np.transpose(ep, (0, 2, 1)) @ np.linalg.solve(covariance[:, :2, :2], ep))[:, 0, 0]
    head = error[:, 2] ** 2 / covariance[:, 2, 2]
    e = error[:, :, None]
    full = (np.transpose(e, (0, 2, 1)) @ np.linalg.solve(covariance, e))[:, 0, 0]
    return {"position": pos, "heading": head, "pose": full}


def fit_calibration(error: FloatArray, covariance: FloatArray) -> tuple[float, float]:
    """Scales (a, b) for the position block and the heading variance such that the median position NEES
    is χ²₂'s median and the median heading NEES is χ²₁'s median."""
    if error.shape[0] < 2:
        raise DataError(f"calibration needs at least 2 validation frames, got {error.shape[0]}")
    parts = nees_parts(error, covariance)
    a = float(np.median(parts["position"]) / stats.chi2.ppf(0.5, 2))
    b = float(np.median(parts["heading"]) / stats.chi2.ppf(0.5, 1))
    return max(a, 1e-12), max(b, 1e-12)


def apply_calibration(covariance: FloatArray, scales: tuple[float, float]) -> FloatArray:
    """(N, 3, 3) covariances with the position block × a, heading × b, cross terms × √(ab)."""
    s = np.sqrt(np.array([scales[0], scales[0], scales[1]]))
    return np.asarray(covariance) * s[None, :, None] * s[None, None, :]


def consistency(error: FloatArray, covariance: FloatArray) -> dict[str, float]:
    """Mean and median NEES of each part and the fraction of frames inside the 68/95/99 % χ² regions."""
    out: dict[str, float] = {}
    dofs = {"position": 2, "heading": 1, "pose": 3}
    for name, values in nees_parts(error, covariance).items():
        out[f"{name}_nees_mean"] = float(np.mean(values))
        out[f"{name}_nees_median"] = float(np.median(values))
        for level in COVERAGE_LEVELS:
            bound = stats.chi2.ppf(level, dofs[name])
            out[f"{name}_coverage_{round(level * 100)}"] = float(np.mean(values <= bound))
    return out
