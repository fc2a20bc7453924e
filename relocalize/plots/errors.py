"""Errors over time and their distribution: one error signal with the band the estimator claims, the
empirical CDF of several series, and the position error around teleports (kidnap recovery)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.axes import Axes
from numpy.typing import ArrayLike, NDArray

from relocalize.plots.figure import COLORS, LABELS, STATUS_COLORS, legend_outside

FloatArray = NDArray[np.float64]


def plot_error_over_time(
    ax: Axes,
    time_s: ArrayLike,
    error: ArrayLike,
    sigma: ArrayLike | None = None,
    *,
    n_sigma: float = 3.0,
    signed: bool = True,
    label: str = "error",
    ylabel: str = "error [m]",
    title: str | None = None,
    color: str = COLORS["online"],
    others: Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    xlabel: str | None = "time [s]",
) -> None:
    """An error signal over time with its ±n·σ band.

    Args:
        time_s: (N,) seconds.
        error: (N,) error in the unit of ``ylabel`` (signed per-axis error, or a non-negative norm).
        sigma: (N,) standard deviation of that error as the estimator claims it (per axis, or the
            covariance projected on the error direction for a norm), or None for no band.
        signed: True draws ±n·σ around zero; False (a norm) draws [0, n·σ].
        others: further series to compare, key → (time_s, error), drawn as thin lines without a band.
        xlabel: the time axis label; None leaves it off (inner panels of a stack sharing the time axis).
    """
    t = np.asarray(time_s, dtype=np.float64)
    e = np.asarray(error, dtype=np.float64)
    series = [
        (np.asarray(t_o, dtype=np.float64), np.asarray(e_o, dtype=np.float64))
        for t_o, e_o in (others or {}).values()
    ]
    top = max(
        (float(np.nanmax(np.abs(v))) for _, v in [(t, e), *series] if np.any(np.isfinite(v))), default=0.0
    )
    if sigma is not None:
        s = n_sigma * np.asarray(sigma, dtype=np.float64)
        if np.any(np.isfinite(s)):
            top = max(top, float(np.nanpercentile(s, 90)))
        # The band is drawn clipped so that the axes scale to the errors, not to a band that is huge
        # while the estimator is still uninformed; the limits stay automatic (a caller may go log).
        cap = 1.15 * top if top > 0 else np.inf
        shown = np.minimum(s, cap)
        band = ax.fill_between(
            t,
            -shown if signed else np.zeros_like(shown),
            shown,
            color=color,
            alpha=0.18,
            lw=0,
            label=f"±{n_sigma:g}σ claimed" if signed else f"{n_sigma:g}σ claimed",
        )
        if not signed:
            band.sticky_edges.y.append(0.0)
        outside = np.abs(e) > s
        if np.any(outside):
            frac = float(np.mean(outside[np.isfinite(s)])) if np.any(np.isfinite(s)) else 0.0
            ax.plot(
                t[outside],
                e[outside],
                ls="none",
                marker=".",
                ms=2,
                alpha=0.6,
                color=COLORS["threshold"],
                label=f"outside the band ({100 * frac:.1f} %)",
                zorder=3,
            )
    ax.plot(t, e, color=color, lw=1.0, label=label)
    for key, (t_o, e_o) in zip((others or {}).keys(), series, strict=True):
        ax.plot(t_o, e_o, lw=0.9, alpha=0.9, color=COLORS.get(key), label=LABELS.get(key, key))
    if signed:
        ax.axhline(0.0, color="#888888", lw=0.6)
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, color="#dddddd", lw=0.6)
    if title:
        ax.set_title(title)
    legend_outside(ax)


def plot_error_cdf(
    ax: Axes,
    errors: Mapping[str, ArrayLike],
    *,
    xlabel: str = "position error [m]",
    title: str = "Cumulative distribution of the position error",
    log_x: bool | None = None,
    colors: Mapping[str, str] | None = None,
    linestyles: Mapping[str, str] | None = None,
) -> bool:
    """Empirical CDFs of non-negative errors, one curve per series, with the median marked.

    Args:
        errors: series key (``online``, ``smoothed``, ``measurements``, ``odometry`` or any name) →
            (N,) errors; NaNs are dropped.
        log_x: a logarithmic error axis; None chooses it when the series' errors span more than a
            factor 30 (a fused estimate next to raw measurements with gross outliers).
        colors: colour of each key (default: :data:`COLORS`, else Matplotlib's cycle).
        linestyles: line style of each key (default: solid).

    Returns:
        Whether the error axis is logarithmic.
    """
    series: dict[str, FloatArray] = {}
    for key, values in errors.items():
        v = np.sort(np.asarray(values, dtype=np.float64))
        v = v[np.isfinite(v)]
        if v.size:
            series[key] = v
    if not series:
        ax.text(0.5, 0.5, "no errors to show", transform=ax.transAxes, ha="center", va="center")
        ax.set_title(title)
        return False
    medians = [float(np.median(v)) for v in series.values()]
    top = max(float(v[-1]) for v in series.values())
    positive = [float(np.quantile(v[v > 0], 0.01)) for v in series.values() if np.any(v > 0)]
    low = min(positive) if positive else 0.0
    if log_x is None:
        log_x = low > 0 and top / max(min(medians), 1e-12) > 30.0
    for (key, v), median in zip(series.items(), medians, strict=True):
        frac = np.arange(1, v.size + 1) / v.size
        colour = (colors or {}).get(key) or COLORS.get(key)
        label = f"{LABELS.get(key, key)} (median {median:.3g})"
        style = (linestyles or {}).get(key, "-")
        ax.step(v, frac, where="post", color=colour, lw=1.6, ls=style, label=label)
        ax.plot([median], [0.5], marker="o", ms=4, color=colour)
    ax.axhline(0.5, color="#aaaaaa", lw=0.6, ls=":")
    ax.set_ylim(0.0, 1.01)
    if log_x:
        ax.set_xscale("log")
        ax.set_xlim(0.8 * low, 1.25 * top)
        ax.grid(True, which="minor", axis="x", color="#eeeeee", lw=0.5)
    else:
        ax.set_xlim(0.0, 1.05 * top if top > 0 else 1.0)
    ax.set_xlabel(xlabel + (" (log scale)" if log_x else ""))
    ax.set_ylabel("fraction of frames with a smaller error")
    ax.grid(True, which="major", color="#dddddd", lw=0.6)
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize="small", framealpha=0.85)
    return bool(log_x)


def plot_kidnap_recovery(
    ax: Axes,
    time_s: ArrayLike,
    position_error_m: ArrayLike,
    event_time_s: ArrayLike,
    threshold_m: float,
    *,
    declared_time_s: ArrayLike | None = None,
    window_s: tuple[float, float] | None = None,
    focus_event: int = 0,
    legend: bool = True,
    title: str = "Kidnap recovery",
) -> list[float | None]:
    """Position error around teleports, with the recovery threshold and the time to recover.

    Recovery after an event is the first time the error drops below ``threshold_m`` (and the next event
    has not happened yet); the interval from event to recovery is shaded and annotated.

    Args:
        time_s: (N,) seconds, increasing.
        position_error_m: (N,) position error (m).
        event_time_s: (K,) seconds of the teleports.
        threshold_m: error below which the robot counts as re-localized.
        declared_time_s: seconds at which the back end declared a kidnap, marked on the curve, or None.
        window_s: (before, after) seconds around event ``focus_event`` to zoom on, or None for all.
        focus_event: which event (in time order) ``window_s`` centres on.
        legend: draw the legend (off for the zoomed panels under an overview).

    Returns:
        The recovery time (s) after each event, None where it never recovered.
    """
    t = np.asarray(time_s, dtype=np.float64)
    e = np.asarray(position_error_m, dtype=np.float64)
    ev = np.sort(np.asarray(event_time_s, dtype=np.float64))
    ax.plot(t, e, color=COLORS["online"], lw=1.2, label="position error, online")
    ax.axhline(
        threshold_m, color=COLORS["threshold"], ls="--", lw=1.0, label=f"recovery threshold {threshold_m:g} m"
    )
    recoveries: list[float | None] = []
    for k, te in enumerate(ev):
        end = ev[k + 1] if k + 1 < ev.size else np.inf
        after = np.flatnonzero((t > te) & (t < end) & (e < threshold_m))
        ax.axvline(te, color=COLORS["event"], lw=1.2, alpha=0.8, label="teleport" if k == 0 else None)
        if after.size == 0:
            recoveries.append(None)
            ax.annotate(
                "not recovered",
                (te, threshold_m),
                xytext=(4, 8),
                textcoords="offset points",
                fontsize="small",
                color=COLORS["event"],
            )
            continue
        tr = float(t[after[0]])
        recoveries.append(tr - te)
        ax.axvspan(
            te, tr, color=COLORS["event"], alpha=0.10, lw=0, label="until recovered" if k == 0 else None
        )
        ax.annotate(
            f"recovered after {tr - te:.1f} s",
            (tr, threshold_m),
            xytext=(4, 8),
            textcoords="offset points",
            fontsize="small",
        )
    if declared_time_s is not None:
        d = np.asarray(declared_time_s, dtype=np.float64)
        if d.size:
            ax.plot(
                d,
                np.interp(d, t, e),
                ls="none",
                marker="v",
                ms=7,
                color=STATUS_COLORS["kidnap"],
                label="kidnap declared",
            )
    shown = np.ones(t.shape, dtype=bool)
    if window_s is not None and ev.size:
        centre = float(ev[min(max(focus_event, 0), ev.size - 1)])
        ax.set_xlim(centre - window_s[0], centre + window_s[1])
        shown = (t >= centre - window_s[0]) & (t <= centre + window_s[1])
    ax.set_yscale("log")
    floor = 0.01 * threshold_m
    visible = e[shown & (e > 0)]
    ax.set_ylim(bottom=max(floor, float(np.nanmin(visible)) * 0.8) if visible.size else floor)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [m] (log scale)")
    ax.grid(True, which="major", color="#dddddd", lw=0.6)
    ax.set_title(title)
    if legend:
        legend_outside(ax)
    return recoveries
