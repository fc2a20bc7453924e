"""Consistency: NEES or NIS per frame against the χ² bounds a calibrated covariance keeps."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from numpy.typing import ArrayLike

from relocalize.evaluation.consistency import chi2_mean_bounds
from relocalize.plots.figure import COLORS, legend_outside


def chi2_bounds(dof: int, *, confidence: float = 0.95, samples: int = 1) -> tuple[float, float]:
    """Two-sided χ² bounds of the mean of ``samples`` independent NEES values with ``dof`` each (the
    evaluation's :func:`~relocalize.evaluation.consistency.chi2_mean_bounds`, in the figures' argument
    order)."""
    return chi2_mean_bounds(samples, dof, confidence)


def plot_consistency(
    ax: Axes,
    time_s: ArrayLike,
    values: ArrayLike,
    dof: int,
    *,
    confidence: float = 0.95,
    window: int = 50,
    label: str = "NEES",
    title: str | None = None,
    color: str = COLORS["online"],
    xlabel: str | None = "time [s]",
) -> None:
    """NEES or NIS per frame on a log scale, with per-frame and windowed-mean χ² bounds.

    A consistent estimator keeps about ``confidence`` of the per-frame values inside the light bounds
    and its windowed mean near ``dof``, inside the dark bounds.

    Args:
        time_s: (N,) seconds.
        values: (N,) NEES/NIS (dimensionless); non-finite values are dropped.
        dof: the dimension of the error (3 for a pose, 2 for a position).
        window: frames in the (centred) running mean.
        xlabel: the time axis label; None leaves it off (upper panels of a stack).
    """
    t = np.asarray(time_s, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v) & (v > 0)
    t, v = t[ok], v[ok]
    lo1, hi1 = chi2_bounds(dof, confidence=confidence)
    inside = float(np.mean((v >= lo1) & (v <= hi1))) if v.size else float("nan")
    ax.plot(
        t,
        v,
        ls="none",
        marker=".",
        ms=2.5,
        color=color,
        alpha=0.5,
        label=f"{label} per frame ({100 * inside:.0f} % inside)",
    )
    if v.size >= window > 1:
        kernel = np.ones(window) / window
        mean = np.convolve(v, kernel, mode="valid")
        centre = window // 2  # a centred window: the mean sits on the frames it averages
        ax.plot(
            t[centre : centre + mean.size],
            mean,
            color=color,
            lw=1.8,
            label=f"{label} mean of {window} frames",
        )
        lo_w, hi_w = chi2_bounds(dof, confidence=confidence, samples=window)
        ax.axhspan(
            lo_w, hi_w, color="#2ca02c", alpha=0.18, lw=0, label=f"{100 * confidence:g} % bounds of the mean"
        )
    ax.axhline(
        lo1, color="#2ca02c", lw=0.9, ls="--", label=f"{100 * confidence:g} % per-frame χ²({dof}) bounds"
    )
    ax.axhline(hi1, color="#2ca02c", lw=0.9, ls="--")
    ax.axhline(dof, color="#555555", lw=0.8, ls=":", label=f"expected value {dof}")
    ax.set_yscale("log")
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{label} (dimensionless, log scale)")
    ax.grid(True, which="major", color="#dddddd", lw=0.6)
    ax.set_title(title or f"{label} with χ²({dof}) bounds")
    legend_outside(ax)
