"""Figures: functions that draw on a Matplotlib ``Axes`` they are given.

This is the only package of the library that imports matplotlib. Nothing here touches global state:
no ``pyplot``, no style sheets, no ``rcParams``. Figures are plain :class:`matplotlib.figure.Figure`
objects on the Agg canvas (:func:`new_figure`), and :func:`save_png` writes one atomically.

The figure families, one module each:

- :mod:`~relocalize.plots.figure`: new figures, PNG files, the series' colours and names;
- :mod:`~relocalize.plots.plan`: plan views (trajectories with covariance ellipses, measurements by
  status) and their geometry, in the log's world frame;
- :mod:`~relocalize.plots.errors`: an error over time with its claimed band, error CDFs, kidnap recovery;
- :mod:`~relocalize.plots.consistency`: NEES/NIS with χ² bounds;
- :mod:`~relocalize.plots.sweeps`: the heatmap of a two-parameter sweep;
- :mod:`~relocalize.plots.compare`: several runs side by side.

Plan views follow the log's world frame (docs/conventions.md): for a NED log (x north, y east) east
is drawn on the horizontal axis and north on the vertical one, so the map looks like a map; for an ENU
log x (east) is horizontal and y (north) vertical. Covariances are (x, y, θ)-ordered, in world axes.
Times on the horizontal axis of time plots are seconds since a reference utime (µs).
"""

from relocalize.plots.compare import plot_errors_over_time, plot_trajectory_overlay, run_colors
from relocalize.plots.consistency import chi2_bounds, plot_consistency
from relocalize.plots.errors import plot_error_cdf, plot_error_over_time, plot_kidnap_recovery
from relocalize.plots.figure import (
    COLORS,
    LABELS,
    STATUS_COLORS,
    Figure,
    legend_outside,
    new_figure,
    save_png,
    seconds_since,
)
from relocalize.plots.plan import (
    auto_ellipse_scale,
    covariance_ellipse,
    covariance_to_plan,
    ellipse_parameters,
    finish_plan_view,
    plan_axes_labels,
    plot_measurements,
    plot_trajectories,
    to_plan,
)
from relocalize.plots.sweeps import plot_heatmap

__all__ = [
    "COLORS",
    "LABELS",
    "STATUS_COLORS",
    "Figure",
    "auto_ellipse_scale",
    "chi2_bounds",
    "covariance_ellipse",
    "covariance_to_plan",
    "ellipse_parameters",
    "finish_plan_view",
    "legend_outside",
    "new_figure",
    "plan_axes_labels",
    "plot_consistency",
    "plot_error_cdf",
    "plot_error_over_time",
    "plot_errors_over_time",
    "plot_heatmap",
    "plot_kidnap_recovery",
    "plot_measurements",
    "plot_trajectories",
    "plot_trajectory_overlay",
    "run_colors",
    "save_png",
    "seconds_since",
    "to_plan",
]
