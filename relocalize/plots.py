"""Figures: functions that draw on a Matplotlib ``Axes`` they are given.

This is the only module of the library that imports matplotlib. Nothing here touches global state:
no ``pyplot``, no style sheets, no ``rcParams``. Figures are plain :class:`matplotlib.figure.Figure`
objects on the Agg canvas (:func:`new_figure`), and :func:`save_png` writes one atomically.

Plan views follow the log's world frame (docs/conventions.md): for a NED log (x north, y east) east
is drawn on the horizontal axis and north on the vertical one, so the map looks like a map; for an ENU
log x (east) is horizontal and y (north) vertical. Covariances are (x, y, θ)-ordered, in world axes.
Times on the horizontal axis of time plots are seconds since a reference utime (µs).
"""

from __future__ import annotations

import io
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PatchCollection
from matplotlib.colors import to_hex
from matplotlib.figure import Figure as Figure  # re-exported: the type the figure functions return
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from relocalize.io.atomic import write_bytes_atomic

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Colours of the series, the same in every figure.
COLORS: Mapping[str, str] = {
    "groundtruth": "#222222",
    "online": "#1f77b4",
    "smoothed": "#2ca02c",
    "measurements": "#7f7f7f",
    "odometry": "#9467bd",
    "threshold": "#d62728",
    "event": "#d62728",
}
#: Colours of measurement statuses (``Estimates.status``).
STATUS_COLORS: Mapping[str, str] = {
    "used": "#2ca02c",
    "down-weighted": "#ff7f0e",
    "rejected": "#d62728",
    "kidnap": "#9467bd",
    "missing": "#bbbbbb",
}
#: Readable names of the series keys used by the report.
LABELS: Mapping[str, str] = {
    "groundtruth": "ground truth",
    "online": "fused, online",
    "smoothed": "fused, smoothed",
    "measurements": "measurements only",
    "odometry": "odometry only",
}


# ---------------------------------------------------------------------------------------------------------
# Figures and files


def new_figure(
    width_in: float = 8.0, height_in: float = 6.0, *, nrows: int = 1, ncols: int = 1, sharex: bool = False
) -> tuple[Figure, list[Axes]]:
    """A new Agg-backed figure with a constrained layout and its axes, row-major in a flat list."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, [ax for row in axes for ax in row]


def save_png(fig: Figure, path: str | Path, *, dpi: int = 110) -> Path:
    """Render ``fig`` to PNG and write it atomically to ``path`` (complete or absent). Returns the path."""
    target = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, facecolor="white")
    write_bytes_atomic(target, buf.getvalue())
    logger.debug("wrote %s", target)
    return target


# ---------------------------------------------------------------------------------------------------------
# Plan-view geometry


def plan_axes_labels(world_frame: str) -> tuple[str, str]:
    """(horizontal, vertical) axis labels of a plan view in ``world_frame`` ("NED" or "ENU")."""
    if world_frame == "NED":
        return "east, y [m]", "north, x [m]"
    return "x (east) [m]", "y (north) [m]"


def to_plan(xy: ArrayLike, world_frame: str) -> FloatArray:
    """World (x, y) positions of shape (..., 2) as plan-view (horizontal, vertical) coordinates."""
    a = np.asarray(xy, dtype=np.float64)[..., :2]
    return a[..., ::-1].copy() if world_frame == "NED" else a.copy()


def covariance_to_plan(covariance: ArrayLike, world_frame: str) -> FloatArray:
    """World-axes position covariances (..., ≥2, ≥2) as (..., 2, 2) plan-view covariances."""
    c = np.asarray(covariance, dtype=np.float64)[..., :2, :2]
    return c[..., ::-1, ::-1].copy() if world_frame == "NED" else c.copy()


def ellipse_parameters(covariance_2x2: ArrayLike, n_sigma: float) -> tuple[float, float, float]:
    """Full width, full height and angle (degrees, counter-clockwise from +horizontal) of the n-σ ellipse.

    The ellipse is {p : pᵀ Σ⁻¹ p = n²}: its semi-axes are n·√λ along the eigenvectors of Σ. Width is
    along the major axis, so width ≥ height.
    """
    c = np.asarray(covariance_2x2, dtype=np.float64)
    c = 0.5 * (c + c.T)
    w, v = np.linalg.eigh(c)
    w = np.maximum(w, 0.0)
    major = v[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0])))
    # An ellipse is symmetric under a half turn: report the angle in (−90°, 90°].
    if angle <= -90.0:
        angle += 180.0
    elif angle > 90.0:
        angle -= 180.0
    return 2.0 * n_sigma * float(np.sqrt(w[1])), 2.0 * n_sigma * float(np.sqrt(w[0])), angle


def covariance_ellipse(
    center: ArrayLike, covariance_2x2: ArrayLike, n_sigma: float = 3.0, **kwargs: object
) -> Ellipse:
    """An n-σ covariance ellipse patch in the coordinates of ``center`` and ``covariance_2x2``."""
    width, height, angle = ellipse_parameters(covariance_2x2, n_sigma)
    c = np.asarray(center, dtype=np.float64)
    return Ellipse((float(c[0]), float(c[1])), width, height, angle=angle, **kwargs)  # type: ignore[arg-type]


def _legend_outside(ax: Axes) -> None:
    """A legend to the right of the axes, so that it never hides data of a time plot."""
    ax.legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False, borderaxespad=0.0
    )


def _every(n: int, target: int) -> int:
    return max(1, int(np.ceil(n / max(target, 1))))


# ---------------------------------------------------------------------------------------------------------
# Plan views


_SERIES_ORDER = ("groundtruth", "online", "smoothed", "odometry", "measurements")
_NICE_SCALES = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)


def auto_ellipse_scale(extent_m: float, covariances: FloatArray, n_sigma: float) -> float:
    """The smallest of 1, 2, 5, 10, … that makes the median n-σ ellipse at least 1.5 % of ``extent_m``.

    Position uncertainties of a fused estimate are often centimetres on a map of hundreds of metres; a
    stated magnification keeps their shape and changes along the route visible.
    """
    if covariances.shape[0] == 0 or not extent_m > 0:
        return 1.0
    major = np.sqrt(np.maximum(np.linalg.eigvalsh(covariances[:, :2, :2])[:, -1], 0.0))
    typical = 2.0 * n_sigma * float(np.median(major))
    if typical <= 0:
        return 1.0
    for scale in _NICE_SCALES:
        if typical * scale >= 0.015 * extent_m:
            return scale
    return _NICE_SCALES[-1]


def _extent(points: FloatArray) -> float:
    """The larger side (m) of the bounding box of (N, 2) points, NaN rows (line breaks) ignored."""
    ok = points[np.all(np.isfinite(points), axis=1)]
    return float(np.max(np.ptp(ok, axis=0))) if ok.size else 0.0


def plot_trajectories(
    ax: Axes,
    trajectories: Mapping[str, FloatArray],
    *,
    world_frame: str = "NED",
    covariance: FloatArray | None = None,
    covariance_of: str = "online",
    n_sigma: float = 3.0,
    ellipse_every: int | None = None,
    ellipse_scale: float | None = 1.0,
    teleports: tuple[FloatArray, FloatArray] | None = None,
    title: str = "Trajectory",
) -> float:
    """Plan view of trajectories with n-σ position covariance ellipses on one of them.

    Args:
        ax: where to draw.
        trajectories: series key (``groundtruth``, ``online``, ``smoothed``, ``odometry`` or any name) →
            (N, ≥2) world positions in metres; a NaN row breaks the line (e.g. at a teleport). Ground truth
            is drawn first, as a dark line under the others.
        world_frame: ``"NED"`` or ``"ENU"``; decides which world axis is drawn horizontally.
        covariance: (N, 3, 3) world-axes covariance of ``trajectories[covariance_of]``, or None.
        covariance_of: the series the ellipses belong to.
        n_sigma: ellipse size in standard deviations (2 or 3).
        ellipse_every: draw an ellipse every n-th frame (default: about 40 ellipses).
        ellipse_scale: magnification of the ellipses, stated in the legend; None chooses one with
            :func:`auto_ellipse_scale`.
        teleports: (K, ≥2) true positions just before and (K, ≥2) just after each teleport, drawn as
            dashed arrows; or None.
        title: axes title.

    Returns:
        The ellipse magnification used.
    """
    order = sorted(trajectories, key=lambda k: (_SERIES_ORDER.index(k) if k in _SERIES_ORDER else 99, k))
    for key in order:
        p = to_plan(trajectories[key], world_frame)
        if p.shape[0] == 0:
            continue
        is_gt = key == "groundtruth"
        ax.plot(
            p[:, 0],
            p[:, 1],
            color=COLORS.get(key),
            lw=2.2 if is_gt else 1.4,
            alpha=0.55 if is_gt else 0.95,
            label=LABELS.get(key, key),
            zorder=1 if is_gt else 3,
        )
    handles, _ = ax.get_legend_handles_labels()
    scale = 1.0 if ellipse_scale is None else float(ellipse_scale)
    if covariance is not None and covariance_of in trajectories:
        pos = np.asarray(trajectories[covariance_of], dtype=np.float64)
        ok = np.all(np.isfinite(pos[:, :2]), axis=1) & np.all(np.isfinite(covariance[:, :2, :2]), axis=(1, 2))
        idx = np.flatnonzero(ok)
        if ellipse_scale is None:
            every = np.concatenate([to_plan(t, world_frame) for t in trajectories.values() if len(t)])
            extent = _extent(every)
            scale = auto_ellipse_scale(extent, covariance[idx], n_sigma)
        idx = idx[:: ellipse_every or _every(idx.size, 40)]
        centres = to_plan(pos[idx], world_frame)
        covs = covariance_to_plan(covariance[idx], world_frame) * scale**2
        omitted = 0
        if scale != 1.0:
            # Magnified, the few wide ellipses of an uninformed start would cover the map.
            every = np.concatenate([to_plan(t, world_frame) for t in trajectories.values() if len(t)])
            extent = _extent(every)
            width = 2.0 * n_sigma * np.sqrt(np.maximum(np.linalg.eigvalsh(covs)[:, -1], 0.0))
            keep = width <= 0.15 * extent
            omitted = int(np.sum(~keep))
            centres, covs = centres[keep], covs[keep]
        colour = COLORS.get(covariance_of, "#1f77b4")
        patches = [covariance_ellipse(c, s, n_sigma) for c, s in zip(centres, covs, strict=True)]
        ax.add_collection(
            PatchCollection(patches, facecolor=colour, edgecolor=colour, alpha=0.16, lw=0.8, zorder=2)
        )
        name = LABELS.get(covariance_of, covariance_of)
        magnified = f", drawn ×{scale:g}" if scale != 1.0 else ""
        if omitted:
            magnified += f"; {omitted} wider than 15 % of the map left out"
        handles.append(
            Patch(
                facecolor=colour,
                edgecolor=colour,
                alpha=0.35,
                label=f"{n_sigma:g}σ position covariance ({name}{magnified})",
            )
        )
    if teleports is not None and len(teleports[0]):
        for a, b in zip(to_plan(teleports[0], world_frame), to_plan(teleports[1], world_frame), strict=True):
            ax.annotate(
                "",
                xy=(float(b[0]), float(b[1])),
                xytext=(float(a[0]), float(a[1])),
                arrowprops={"arrowstyle": "->", "color": COLORS["event"], "ls": "--", "lw": 1.2},
                zorder=4,
            )
        handles.append(Line2D([], [], color=COLORS["event"], ls="--", label="teleport (odometry unaware)"))
    if "groundtruth" in trajectories and len(trajectories["groundtruth"]):
        start = to_plan(trajectories["groundtruth"][0], world_frame)
        ax.plot(*start, marker="o", ms=7, color="black", ls="none", zorder=4)
        handles.append(Line2D([], [], marker="o", color="black", ls="none", label="start"))
        gt = np.asarray(trajectories["groundtruth"], dtype=np.float64)
        last = gt[np.all(np.isfinite(gt[:, :2]), axis=1)][-1]
        ax.plot(*to_plan(last, world_frame), marker="s", ms=6, color="black", ls="none", zorder=4)
        handles.append(Line2D([], [], marker="s", color="black", ls="none", label="end"))
    _plan_finish(ax, world_frame, title)
    ax.legend(handles=handles, loc="best", fontsize="small", framealpha=0.85)
    return scale


def plot_measurements(
    ax: Axes,
    positions: FloatArray,
    status: Sequence[str],
    *,
    world_frame: str = "NED",
    groundtruth: FloatArray | None = None,
    title: str = "Measurements by status",
) -> None:
    """Scatter of measured positions coloured by what the back end did with each.

    Args:
        positions: (N, ≥2) measured world positions (m); rows with NaN are skipped.
        status: N status strings (``used``, ``down-weighted``, ``rejected``, ``kidnap``, ``missing``).
        groundtruth: (M, ≥2) world positions drawn faintly underneath, or None.
    """
    if len(status) != len(positions):
        raise ValueError(f"{len(status)} status values for {len(positions)} positions")
    if groundtruth is not None and len(groundtruth):
        g = to_plan(groundtruth, world_frame)
        ax.plot(g[:, 0], g[:, 1], color=COLORS["groundtruth"], lw=1.5, alpha=0.35, label="ground truth")
    st = np.asarray(status, dtype=object)
    p = to_plan(positions, world_frame)
    finite = np.all(np.isfinite(p), axis=1)
    for name, colour in STATUS_COLORS.items():
        sel = (st == name) & finite
        if not np.any(sel):
            continue
        big = name in ("rejected", "kidnap")
        ax.scatter(
            p[sel, 0],
            p[sel, 1],
            s=22 if big else 9,
            c=colour,
            marker="x" if big else "o",
            lw=1.2 if big else 0.0,
            alpha=0.9,
            label=f"{name} ({int(np.sum(sel))})",
            zorder=3 if big else 2,
        )
    _plan_finish(ax, world_frame, title)
    ax.legend(loc="best", fontsize="small", framealpha=0.85, markerscale=1.5)


def _plan_finish(ax: Axes, world_frame: str, title: str) -> None:
    h, v = plan_axes_labels(world_frame)
    ax.set_xlabel(h)
    ax.set_ylabel(v)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, color="#dddddd", lw=0.6)
    ax.set_title(f"{title} — {world_frame} world frame")


# ---------------------------------------------------------------------------------------------------------
# Time plots


def seconds_since(utime: ArrayLike, t0_utime: int) -> FloatArray:
    """(utime − t0) in seconds."""
    return (np.asarray(utime, dtype=np.int64) - int(t0_utime)).astype(np.float64) / 1e6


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
    _legend_outside(ax)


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


def chi2_bounds(dof: int, *, confidence: float = 0.95, samples: int = 1) -> tuple[float, float]:
    """Two-sided χ² bounds of the mean of ``samples`` independent NEES values with ``dof`` each."""
    a = (1.0 - confidence) / 2.0
    n = dof * samples
    return float(chi2.ppf(a, n)) / samples, float(chi2.ppf(1.0 - a, n)) / samples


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
    _legend_outside(ax)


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
        _legend_outside(ax)
    return recoveries


# ---------------------------------------------------------------------------------------------------------
# Sweeps


def plot_heatmap(
    ax: Axes,
    values: ArrayLike,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    *,
    row_title: str = "prior sigma",
    col_title: str = "prior offset",
    colorbar_label: str = "final position error [m]",
    title: str = "Prior sweep",
    fmt: str = "{:.2f}",
    cmap: str = "viridis",
    log_scale: bool = False,
) -> None:
    """An annotated heatmap of a 2-D sweep (rows × columns); NaN cells (failed runs) are grey, marked "–".

    Args:
        values: (R, C) numbers, e.g. final error or convergence time.
        row_labels: R tick labels (e.g. prior sigmas), col_labels: C tick labels (e.g. prior offsets).
        log_scale: colour by log10 of the values (positive values), for results spanning decades.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (len(row_labels), len(col_labels)):
        raise ValueError(f"values of shape {v.shape} for {len(row_labels)} × {len(col_labels)} labels")
    shown = np.where(v > 0, v, np.nan) if log_scale else v
    masked = np.ma.masked_invalid(shown)
    colours = colormaps[cmap].with_extremes(bad="#cccccc")
    im = ax.imshow(
        masked,
        cmap=colours,
        aspect="auto",
        origin="lower",
        interpolation="nearest",
        norm="log" if log_scale else "linear",
    )
    for i in range(v.shape[0]):
        for j in range(v.shape[1]):
            x = v[i, j]
            if not np.isfinite(shown[i, j]):
                ax.text(
                    j,
                    i,
                    "–" if not np.isfinite(x) else fmt.format(x),
                    ha="center",
                    va="center",
                    fontsize="small",
                    color="#333333",
                )
                continue
            # Dark text on the bright end of the colour map, light text on the dark end.
            colour = "black" if float(np.asarray(im.norm(x))) > 0.55 else "white"
            ax.text(j, i, fmt.format(x), ha="center", va="center", fontsize="small", color=colour)
    ax.set_xticks(range(len(col_labels)), labels=list(col_labels))
    ax.set_yticks(range(len(row_labels)), labels=list(row_labels))
    ax.set_xlabel(col_title)
    ax.set_ylabel(row_title)
    ax.set_title(title)
    fig = ax.get_figure()
    if fig is not None:
        fig.colorbar(im, ax=ax, label=colorbar_label)


# ---------------------------------------------------------------------------------------------------------
# Several runs side by side


def run_colors(labels: Sequence[str]) -> dict[str, str]:
    """A distinct colour per run label, in order (tab10, or tab20 beyond ten runs), for every figure of
    a comparison."""
    cmap, count = (colormaps["tab10"], 10) if len(labels) <= 10 else (colormaps["tab20"], 20)
    return {label: to_hex(cmap(i % count)) for i, label in enumerate(labels)}


def plot_trajectory_overlay(
    ax: Axes,
    runs: Mapping[str, FloatArray],
    *,
    groundtruth: FloatArray | None = None,
    world_frame: str = "NED",
    colors: Mapping[str, str] | None = None,
    title: str = "Trajectories",
) -> None:
    """Plan view of several runs' trajectories over one ground truth.

    Args:
        runs: run label → (N, ≥2) world positions (m); a NaN row breaks the line.
        groundtruth: (M, ≥2) world positions drawn once, dark, under the runs; or None.
        world_frame: ``"NED"`` or ``"ENU"``; decides which world axis is drawn horizontally.
        colors: run label → colour (default: :func:`run_colors`).
    """
    colours = dict(colors) if colors is not None else run_colors(list(runs))
    if groundtruth is not None and len(groundtruth):
        g = to_plan(groundtruth, world_frame)
        ax.plot(
            g[:, 0], g[:, 1], color=COLORS["groundtruth"], lw=2.4, alpha=0.45, label="ground truth", zorder=1
        )
        first = g[np.all(np.isfinite(g), axis=1)][0]
        ax.plot(*first, marker="o", ms=7, color="black", ls="none", label="start", zorder=4)
    for label, positions in runs.items():
        p = to_plan(positions, world_frame)
        if p.shape[0]:
            ax.plot(p[:, 0], p[:, 1], color=colours.get(label), lw=1.3, alpha=0.95, label=label, zorder=3)
    _plan_finish(ax, world_frame, title)
    ax.legend(loc="best", fontsize="small", framealpha=0.85)


def plot_errors_over_time(
    ax: Axes,
    runs: Mapping[str, tuple[ArrayLike, ArrayLike]],
    *,
    colors: Mapping[str, str] | None = None,
    ylabel: str = "position error [m]",
    title: str | None = None,
    xlabel: str | None = "time [s]",
) -> None:
    """Several runs' non-negative errors over time, one line each, on one time axis.

    Args:
        runs: run label → ((N,) seconds, (N,) error in the unit of ``ylabel``).
        colors: run label → colour (default: :func:`run_colors`).
        xlabel: the time axis label; None leaves it off (inner panels of a stack sharing the time axis).
    """
    colours = dict(colors) if colors is not None else run_colors(list(runs))
    for label, (t, e) in runs.items():
        ax.plot(np.asarray(t, dtype=np.float64), np.asarray(e, dtype=np.float64), lw=1.0,
                color=colours.get(label), label=label)  # fmt: skip
    if not runs:
        ax.text(0.5, 0.5, "no errors to show", transform=ax.transAxes, ha="center", va="center")
    ax.set_ylim(bottom=0.0)
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, color="#dddddd", lw=0.6)
    if title:
        ax.set_title(title)
    if runs:
        _legend_outside(ax)
