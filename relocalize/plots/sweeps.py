"""Sweeps: an annotated heatmap of a two-parameter sweep."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from numpy.typing import ArrayLike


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
