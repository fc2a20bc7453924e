"""Several runs side by side (``relocalize compare``): a colour per run, their trajectories over one
ground truth, their errors on one time axis."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.colors import to_hex
from numpy.typing import ArrayLike, NDArray

from relocalize.plots.figure import COLORS, legend_outside
from relocalize.plots.plan import finish_plan_view, to_plan

FloatArray = NDArray[np.float64]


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
    finish_plan_view(ax, world_frame, title)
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
        legend_outside(ax)
