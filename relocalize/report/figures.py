"""The report's figures: each drawn from a replay folder and its errors, saved as PNG beside report.md."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from relocalize import plots
from relocalize.plots import Figure
from relocalize.report.folder import ReplayFolder
from relocalize.report.metrics import SERIES, recovery_threshold
from relocalize.report.scoring import ErrorSeries
from relocalize.types import Events, PoseSeries

FloatArray = NDArray[np.float64]

#: Close-ups of the kidnap figure: at most this many teleports, each from 10 s before to 40 s after.
KIDNAP_ZOOM_PANELS = 3
KIDNAP_WINDOW_S = (10.0, 40.0)
#: Resolution of the report's PNG figures.
FIGURE_DPI = 110
#: The ellipse size drawn on the trajectory, in standard deviations.
ELLIPSE_N_SIGMA = 3.0


def write_figures(
    folder: ReplayFolder, errors: Mapping[str, ErrorSeries], dpi: int
) -> tuple[dict[str, str], list[float | None] | None]:
    """Draw and save each figure the folder's content allows.

    Returns:
        {figure key: file name}, and the recovery time (s) after each teleport (None: not recovered),
        or None when there is no kidnap figure (no teleports, or no ground truth to measure by).
    """
    figures: dict[str, Figure] = {"trajectory": _figure_trajectory(folder)}
    recoveries: list[float | None] | None = None
    if folder.estimates is not None:
        figures["measurements"] = _figure_status(folder)
    if "online" in errors:
        figures["error_over_time"] = _figure_error_time(folder, errors)
    if errors:
        figures["error_cdf"] = _figure_cdf(errors)
    if any(e.covariance is not None for e in errors.values()):
        figures["consistency"] = _figure_consistency(folder, errors)
    if folder.events is not None and len(folder.events) and "online" in errors:
        figures["kidnap"], recoveries = _figure_kidnap(folder, errors)
    out = {}
    for key, fig in figures.items():
        plots.save_png(fig, folder.path / f"{key}.png", dpi=dpi)
        out[key] = f"{key}.png"
    return out, recoveries


def _figure_trajectory(folder: ReplayFolder) -> Figure:
    fig, (ax,) = plots.new_figure(8.5, 7.5)
    traj: dict[str, FloatArray] = {}
    cov = None
    if folder.groundtruth is not None:
        traj["groundtruth"] = _broken_at_events(folder.groundtruth, folder.events)
    if folder.estimates is not None:
        v = folder.estimates.valid
        traj["online"] = folder.estimates.pose[v]
        cov = folder.estimates.covariance[v]
    elif folder.online is not None:
        traj["online"] = folder.online.pose
    if folder.smoothed is not None:
        traj["smoothed"] = folder.smoothed.pose
    if folder.odometry is not None:
        traj["odometry"] = folder.odometry.pose
    plots.plot_trajectories(
        ax,
        traj,
        world_frame=folder.world_frame,
        covariance=cov,
        n_sigma=ELLIPSE_N_SIGMA,
        ellipse_scale=None,
        teleports=None if folder.events is None else (folder.events.pose_from, folder.events.pose_to),
        title="Trajectory",
    )
    return fig


def _broken_at_events(series: PoseSeries, events: Events | None) -> FloatArray:
    """(N + k, 3) poses with a NaN row before each of the k teleports, so no line crosses the map."""
    if events is None or len(events) == 0:
        return series.pose
    at = np.unique(np.searchsorted(series.utime, events.utime))
    at = at[(at > 0) & (at < len(series))]
    return np.insert(series.pose, at, np.nan, axis=0)


def _figure_status(folder: ReplayFolder) -> Figure:
    est = folder.estimates
    assert est is not None
    fig, (ax,) = plots.new_figure(8.5, 7.5)
    positions = est.pose[:, :2]
    what = "online estimate"
    if folder.measurements is not None:
        index = {int(u): i for i, u in enumerate(folder.measurements.utime)}
        rows = [index.get(int(u), -1) for u in est.utime]
        if all(r >= 0 for r in rows):
            positions = folder.measurements.pose[rows, :2]
            what = "measured position"
    gt = _broken_at_events(folder.groundtruth, folder.events) if folder.groundtruth is not None else None
    plots.plot_measurements(
        ax,
        positions,
        est.status,
        world_frame=folder.world_frame,
        groundtruth=gt,
        title=f"Status of each frame, at its {what}",
    )
    return fig


def _figure_error_time(folder: ReplayFolder, errors: Mapping[str, ErrorSeries]) -> Figure:
    t0 = folder.t0_utime
    online = errors["online"]
    fig, axes = plots.new_figure(10.0, 10.0, nrows=4, sharex=True)
    t = plots.seconds_since(online.utime, t0)
    others = {
        k: (plots.seconds_since(e.utime, t0), e.position_error)
        for k, e in errors.items()
        if k in ("smoothed",)
    }
    plots.plot_error_over_time(
        axes[0],
        t,
        online.position_error,
        online.position_sigma_along_error(),
        n_sigma=3.0,
        signed=False,
        label="online",
        ylabel="position error [m]",
        xlabel=None,
        title="Position error (band: claimed σ along the error direction)",
        others=others,
    )
    names = ("north (x)", "east (y)") if folder.world_frame == "NED" else ("x (east)", "y (north)")
    sig = None if online.covariance is None else np.sqrt(np.abs(np.diagonal(online.covariance, 0, 1, 2)))
    for k, name in enumerate(names):
        plots.plot_error_over_time(
            axes[k + 1],
            t,
            online.error[:, k],
            None if sig is None else sig[:, k],
            label="online",
            ylabel=f"{name} error [m]",
            title=f"{name} error",
            xlabel=None,
        )
    heading_sig = None if sig is None else np.degrees(sig[:, 2])
    plots.plot_error_over_time(
        axes[3],
        t,
        np.degrees(online.error[:, 2]),
        heading_sig,
        label="online",
        ylabel="heading error [deg]",
        title="Heading error",
    )
    fig.suptitle("Online error against ground truth, with the ±3σ the estimator claims")
    return fig


def _figure_cdf(errors: Mapping[str, ErrorSeries]) -> Figure:
    fig, (ax,) = plots.new_figure(8.0, 5.5)
    plots.plot_error_cdf(ax, {k: errors[k].position_error for k in SERIES if k in errors})
    return fig


def _figure_consistency(folder: ReplayFolder, errors: Mapping[str, ErrorSeries]) -> Figure:
    t0 = folder.t0_utime
    keys = [k for k in ("online", "measurements") if k in errors and errors[k].covariance is not None]
    fig, axes = plots.new_figure(10.0, 4.2 * len(keys), nrows=len(keys), sharex=True)
    titles = {
        "online": "NEES of the online estimate (marginal covariance vs ground truth)",
        "measurements": "Measurement NEES (claimed measurement covariance vs ground truth)",
    }
    for ax, key in zip(axes, keys, strict=True):
        nees = errors[key].nees()
        assert nees is not None
        values, dof = nees
        plots.plot_consistency(
            ax,
            plots.seconds_since(errors[key].utime, t0),
            values,
            dof,
            label="NEES",
            title=titles[key],
            color=plots.COLORS[key],
            xlabel="time [s]" if key == keys[-1] else None,
        )
    return fig


def _figure_kidnap(
    folder: ReplayFolder, errors: Mapping[str, ErrorSeries]
) -> tuple[Figure, list[float | None]]:
    t0 = folder.t0_utime
    ev = folder.events
    assert ev is not None
    online = errors["online"]
    declared = None
    if folder.estimates is not None:
        st = np.asarray(folder.estimates.status, dtype=object)
        declared = plots.seconds_since(folder.estimates.utime[st == "kidnap"], t0)
    threshold = recovery_threshold(folder.metrics)
    zooms = min(len(ev), KIDNAP_ZOOM_PANELS)
    fig, axes = plots.new_figure(10.0, 4.0 + 2.6 * zooms, nrows=1 + zooms)
    args = (plots.seconds_since(online.utime, t0), online.position_error, plots.seconds_since(ev.utime, t0))
    recoveries = plots.plot_kidnap_recovery(
        axes[0], *args, threshold, declared_time_s=declared, title="Kidnap recovery: the whole session"
    )
    for k, ax in enumerate(axes[1:]):
        plots.plot_kidnap_recovery(
            ax,
            *args,
            threshold,
            declared_time_s=declared,
            window_s=KIDNAP_WINDOW_S,
            focus_event=k,
            legend=False,
            title=f"Teleport {k + 1} ({ev.kind[k]}), close up",
        )
    return fig, recoveries
