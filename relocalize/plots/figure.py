"""Figures, files and the shared look of every plot: series colours and names, the legend beside the axes.

Figures are plain :class:`matplotlib.figure.Figure` objects on the Agg canvas (:func:`new_figure`), and
:func:`save_png` writes one atomically. Times on the horizontal axis of time plots are seconds since a
reference utime (µs): :func:`seconds_since`.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure as Figure  # re-exported: the type the figure functions return
from numpy.typing import ArrayLike, NDArray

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


def seconds_since(utime: ArrayLike, t0_utime: int) -> FloatArray:
    """(utime − t0) in seconds."""
    return (np.asarray(utime, dtype=np.int64) - int(t0_utime)).astype(np.float64) / 1e6


def legend_outside(ax: Axes) -> None:
    """A legend to the right of the axes, so that it never hides data of a time plot."""
    ax.legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False, borderaxespad=0.0
    )
