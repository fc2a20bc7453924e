"""Plan views: trajectories with their covariance ellipses, measurements by status, and the plan-view
geometry they share.

Plan views follow the log's world frame (docs/conventions.md): for a NED log (x north, y east) east is
drawn on the horizontal axis and north on the vertical one, so the map looks like a map; for an ENU log
x (east) is horizontal and y (north) vertical. Covariances are (x, y, θ)-ordered, in world axes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch
from numpy.typing import ArrayLike, NDArray

from relocalize.plots.figure import COLORS, LABELS, STATUS_COLORS

FloatArray = NDArray[np.float64]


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
    finish_plan_view(ax, world_frame, title)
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
    finish_plan_view(ax, world_frame, title)
    ax.legend(loc="best", fontsize="small", framealpha=0.85, markerscale=1.5)


def finish_plan_view(ax: Axes, world_frame: str, title: str) -> None:
    """Axis labels of ``world_frame``, equal aspect, a light grid and a title naming the frame."""
    h, v = plan_axes_labels(world_frame)
    ax.set_xlabel(h)
    ax.set_ylabel(v)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, color="#dddddd", lw=0.6)
    ax.set_title(f"{title} — {world_frame} world frame")
