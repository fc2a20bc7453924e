"""The replay report: ``report.md`` and its PNG figures, written from a replay's output folder.

:func:`write_report` reads only files (the outputs of docs/architecture.md: ``estimates.csv``,
``trajectory_online.tum``, ``trajectory_smoothed.tum``, ``groundtruth.tum`` when ground truth exists,
``metrics.json``, ``config.toml``, and, when present, a measurements CSV, an events CSV and
``trajectory_odometry.tum``), so a report can be made again later from any result folder. Without ground
truth it draws no error figures and says so. ``metrics.json`` is shown as it is: its numbers are
tabulated by series (online, smoothed, measurements, odometry) where their keys say which, the rest as
they come.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize import plots
from relocalize.errors import InputFormatError, MissingInputError, RelocalizeError
from relocalize.evaluation import DEFAULT_MAX_GROUNDTRUTH_GAP_US, frame_errors
from relocalize.io.atomic import write_text_atomic
from relocalize.io.csvfiles import read_estimates, read_events, read_measurements
from relocalize.io.tum import read_tum
from relocalize.plots import Figure
from relocalize.types import MEASUREMENT_STATUSES, Estimates, Events, Measurements, PoseSeries, Session

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Series the report knows, in table order; metrics.json keys naming them are tabulated by series.
SERIES: tuple[str, ...] = ("online", "smoothed", "measurements", "odometry")
_SERIES_ALIASES: Mapping[str, str] = {
    "online": "online",
    "smoothed": "smoothed",
    "measurements": "measurements",
    "measurement": "measurements",
    "measurements_only": "measurements",
    "regressor": "measurements",
    "odometry": "odometry",
    "odometry_only": "odometry",
    "dead_reckoning": "odometry",
}
#: Largest gap (µs) of ground truth across which an error is still computed by interpolation, unless
#: metrics.json records the replay's own (``groundtruth_coverage.max_gap_s``): the replay's rule.
GROUNDTRUTH_MAX_GAP_US = DEFAULT_MAX_GROUNDTRUTH_GAP_US
#: Position error (m) below which the robot counts as re-localized after a teleport, unless metrics.json
#: names its own ``recovery_threshold_m``.
RECOVERY_THRESHOLD_M = 5.0
#: Close-ups of the kidnap figure: at most this many teleports, each from 10 s before to 40 s after.
KIDNAP_ZOOM_PANELS = 3
KIDNAP_WINDOW_S = (10.0, 40.0)
#: Resolution of the report's PNG figures.
FIGURE_DPI = 110
#: The ellipse size drawn on the trajectory, in standard deviations.
ELLIPSE_N_SIGMA = 3.0


# ---------------------------------------------------------------------------------------------------------
# Reading the folder


@dataclass(frozen=True)
class ReplayFolder:
    """What a replay's output folder holds; every part is optional except the folder itself."""

    path: Path
    estimates: Estimates | None = None
    online: PoseSeries | None = None
    smoothed: PoseSeries | None = None
    groundtruth: PoseSeries | None = None
    odometry: PoseSeries | None = None
    measurements: Measurements | None = None
    events: Events | None = None
    """The true teleports of the session (events of kind ``teleport…``); declared kidnaps are in
    ``estimates.status``."""
    metrics: Mapping[str, Any] = field(default_factory=dict)
    config_text: str | None = None
    world_frame: str = "NED"
    notes: tuple[str, ...] = ()


def read_replay_folder(out_dir: str | Path) -> ReplayFolder:
    """Read whatever of a replay's outputs ``out_dir`` holds.

    Raises:
        MissingInputError: when the folder does not exist or holds none of the replay outputs.
        InputFormatError: when a file is present but malformed (naming the file and line).
    """
    root = Path(out_dir)
    if not root.is_dir():
        raise MissingInputError(f"{root}: no such folder (expected a replay's output folder)")
    notes: list[str] = []

    def tum(name: str) -> PoseSeries | None:
        p = root / name
        return read_tum(p) if p.is_file() else None

    estimates = read_estimates(root / "estimates.csv") if (root / "estimates.csv").is_file() else None
    online, smoothed = tum("trajectory_online.tum"), tum("trajectory_smoothed.tum")
    groundtruth, odometry = tum("groundtruth.tum"), tum("trajectory_odometry.tum")
    if estimates is None and online is None and smoothed is None:
        raise MissingInputError(
            f"{root}: none of estimates.csv, trajectory_online.tum, trajectory_smoothed.tum found; "
            "is this a replay's output folder?"
        )
    metrics: dict[str, Any] = {}
    if (root / "metrics.json").is_file():
        metrics = _read_metrics(root / "metrics.json")
    else:
        notes.append("metrics.json is absent: no metrics table from the replay.")
    config_text = None
    if (root / "config.toml").is_file():
        config_text = (root / "config.toml").read_text(encoding="utf-8")
    else:
        notes.append("config.toml is absent: the configuration of this run is unknown.")
    from_mcap = _McapContent(root / "replay.mcap", notes)
    measurements = _find_measurements(root, notes, from_mcap)
    events = _find_events(root, notes, from_mcap)
    frame = _find_world_frame(metrics, config_text)
    if frame is None:
        notes.append("The world frame is recorded neither in metrics.json nor in config.toml; NED assumed.")
        frame = "NED"
    return ReplayFolder(
        root,
        estimates,
        online,
        smoothed,
        groundtruth,
        odometry,
        measurements,
        teleports(events),
        metrics,
        config_text,
        frame,
        tuple(notes),
    )


class _McapContent:
    """The replay's MCAP, read once and only when a CSV beside it is missing."""

    def __init__(self, path: Path, notes: list[str]) -> None:
        self.path = path
        self.notes = notes
        self._session: Session | None = None
        self._tried = False

    def session(self) -> Session | None:
        if not self._tried:
            self._tried = True
            if self.path.is_file():
                from relocalize.io.mcap_read import read_mcap

                try:
                    self._session = read_mcap(self.path)
                except RelocalizeError as e:
                    self.notes.append(f"{self.path.name} could not be read: {e}")
        return self._session


def _find_measurements(root: Path, notes: list[str], from_mcap: _McapContent) -> Measurements | None:
    candidates = sorted(root.glob("measurements*.csv"))
    if not candidates:
        session = from_mcap.session()
        if session is None or session.measurements is None:
            return None
        notes.append(f"Measurements read from {from_mcap.path.name} (no measurements CSV in the folder).")
        return session.measurements
    if len(candidates) > 1:
        notes.append(f"Several measurements files; {candidates[0].name} used.")
    return read_measurements(candidates[0]).measurements


def _find_events(root: Path, notes: list[str], from_mcap: _McapContent) -> Events | None:
    candidates = sorted(root.glob("events*.csv"))
    if not candidates:
        session = from_mcap.session()
        if session is None or session.events is None or len(session.events) == 0:
            return None
        notes.append(f"Events read from {from_mcap.path.name} (no events CSV in the folder).")
        return session.events
    if len(candidates) > 1:
        notes.append(f"Several events files; {candidates[0].name} used.")
    return read_events(candidates[0])


def teleports(events: Events | None) -> Events | None:
    """The true teleports among ``events`` (kinds ``teleport…``), not what the back end declared."""
    if events is None:
        return None
    keep = np.asarray([k.startswith("teleport") for k in events.kind], dtype=bool)
    if not np.any(keep):
        return None
    return Events(
        events.utime[keep],
        tuple(k for k, w in zip(events.kind, keep, strict=True) if w),
        events.pose_from[keep],
        events.pose_to[keep],
    )


def _find_world_frame(metrics: Mapping[str, Any], config_text: str | None) -> str | None:
    for path, value in _leaves(metrics):
        if path and path[-1] == "world_frame" and value in ("NED", "ENU"):
            return str(value)
    if config_text:
        import tomllib

        try:
            cfg = tomllib.loads(config_text)
        except tomllib.TOMLDecodeError:
            return None
        for path, value in _leaves(cfg):
            if path and path[-1] == "world_frame" and value in ("NED", "ENU"):
                return str(value)
    return None


def _read_metrics(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise InputFormatError(path, f"not valid JSON: {e.msg}", line=e.lineno) from None
    if not isinstance(data, dict):
        raise InputFormatError(path, f"expected a JSON object at the top level, found {type(data).__name__}")
    return data


# ---------------------------------------------------------------------------------------------------------
# Errors against ground truth


@dataclass(frozen=True)
class ErrorSeries:
    """Errors of one series against ground truth at the series' own times (world axes).

    Attributes:
        utime: (N,) µs of the frames inside the ground truth's coverage.
        error: (N, 3) estimate − truth: dx, dy (m) and wrapped dθ (rad, NaN where the series has none).
        covariance: (N, 3, 3) the series' world-axes covariance at those frames, or None.
    """

    utime: NDArray[np.int64]
    error: FloatArray
    covariance: FloatArray | None = None
    in_groundtruth_gap: int = 0
    """How many frames with an estimate were left out because they lie in a ground-truth gap."""

    @property
    def position_error(self) -> FloatArray:
        """(N,) Euclidean position error (m), as :func:`relocalize.evaluation.frame_errors` computes it."""
        e = self.error[:, :2]
        return np.asarray(np.sqrt(np.sum(e * e, axis=1)))

    def position_sigma_along_error(self) -> FloatArray | None:
        """(N,) σ of the claimed covariance along the error direction: √(eᵀΣe)/|e| (m)."""
        if self.covariance is None:
            return None
        e = self.error[:, :2]
        n2 = np.sum(e * e, axis=1)
        quad = np.einsum("ni,nij,nj->n", e, self.covariance[:, :2, :2], e)
        # Along a zero error any direction is as good: use the mean position variance.
        iso = 0.5 * (self.covariance[:, 0, 0] + self.covariance[:, 1, 1])
        return np.sqrt(np.where(n2 > 0, quad / np.where(n2 > 0, n2, 1.0), iso))

    def nees(self) -> tuple[FloatArray, int] | None:
        """(N,) NEES eᵀΣ⁻¹e and its dimension (3, or 2 where headings are absent), or None."""
        if self.covariance is None:
            return None
        has_heading = np.all(np.isfinite(self.error[:, 2]))
        dof = 3 if has_heading else 2
        e = self.error[:, :dof]
        cov = self.covariance[:, :dof, :dof]
        good = np.all(np.isfinite(cov), axis=(1, 2)) & np.all(np.isfinite(e), axis=1)
        out = np.full(e.shape[0], np.nan)
        if np.any(good):
            sol = np.linalg.solve(cov[good], e[good][..., None])[..., 0]
            out[good] = np.sum(e[good] * sol, axis=1)
        return out, dof


def errors_against(
    groundtruth: PoseSeries,
    utime: NDArray[np.int64],
    pose: FloatArray,
    covariance: FloatArray | None = None,
    *,
    max_gap_us: int = GROUNDTRUTH_MAX_GAP_US,
) -> ErrorSeries:
    """Errors of poses at ``utime`` against ``groundtruth`` interpolated there
    (:func:`relocalize.evaluation.frame_errors`, the replay's error and gap rule); frames without an
    estimate, outside the ground truth's span or in gaps longer than ``max_gap_us`` are left out (those
    with an estimate in a gap counted)."""
    errors = frame_errors(groundtruth, utime, pose, max_gap_us=max_gap_us)
    ok = errors.scored
    cov = None if covariance is None else covariance[ok]
    in_gap = int(np.count_nonzero(errors.coverage.in_gap & ~errors.no_estimate))
    return ErrorSeries(errors.utime[ok], errors.error[ok], cov, in_gap)


def groundtruth_max_gap_us(metrics: Mapping[str, Any]) -> int:
    """The gap rule the replay recorded in metrics.json (``groundtruth_coverage.max_gap_s``), else
    :data:`GROUNDTRUTH_MAX_GAP_US`."""
    block = metrics.get("groundtruth_coverage")
    gap_s = block.get("max_gap_s") if isinstance(block, Mapping) else None
    if isinstance(gap_s, (int, float)) and not isinstance(gap_s, bool) and 0 < gap_s < 1e9:
        return round(gap_s * 1e6)
    return GROUNDTRUTH_MAX_GAP_US


def _statistics(values: FloatArray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {}
    return {
        "rmse": float(np.sqrt(np.mean(v * v))),
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "p95": float(np.quantile(v, 0.95)),
        "max": float(np.max(v)),
        "frames": float(v.size),
    }


# ---------------------------------------------------------------------------------------------------------
# metrics.json, shown as it is


def _leaves(data: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    if isinstance(data, Mapping):
        out: list[tuple[tuple[str, ...], Any]] = []
        for k, v in data.items():
            out.extend(_leaves(v, (*prefix, str(k))))
        return out
    return [(prefix, data)]


def metrics_by_series(metrics: Mapping[str, Any]) -> tuple[dict[str, dict[str, float]], dict[str, Any]]:
    """Split metrics.json into {metric: {series: value}} where a key names a series, and the rest.

    A numeric leaf at a path such as ``ate.online.rmse`` or ``online.ate_rmse_m`` goes to the table
    under the metric ``ate.rmse`` / ``ate_rmse_m`` and the series ``online``; other leaves are returned
    flat (``a.b.c`` → value).
    """
    table: dict[str, dict[str, float]] = {}
    rest: dict[str, Any] = {}
    for path, value in _leaves(metrics):
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        hits = [i for i, p in enumerate(path) if p in _SERIES_ALIASES]
        if numeric and len(hits) == 1:
            series = _SERIES_ALIASES[path[hits[0]]]
            metric = ".".join(p for i, p in enumerate(path) if i != hits[0]) or "value"
            table.setdefault(metric, {})[series] = float(value)
        else:
            rest[".".join(path)] = value
    return table, rest


# ---------------------------------------------------------------------------------------------------------
# The report


def write_report(out_dir: str | Path, *, title: str | None = None, dpi: int = FIGURE_DPI) -> Path:
    """Write ``report.md`` and its PNG figures into a replay's output folder; return the report's path.

    Args:
        out_dir: the folder written by ``relocalize.replay.write_outputs``.
        title: the report's heading (default: the folder's name).
        dpi: resolution of the PNG figures.

    Raises:
        MissingInputError, InputFormatError: from :func:`read_replay_folder`.
    """
    folder = read_replay_folder(out_dir)
    errors = _all_errors(folder)
    figures, recoveries = _write_figures(folder, errors, dpi)
    name = title or f"Replay report: {folder.path.resolve().name}"
    text = _markdown(folder, errors, figures, recoveries, name)
    path = folder.path / "report.md"
    write_text_atomic(path, text)
    logger.info("wrote %s with %d figures", path, len(figures))
    return path


def _all_errors(folder: ReplayFolder) -> dict[str, ErrorSeries]:
    gt = folder.groundtruth
    if gt is None or len(gt) == 0:
        return {}
    out: dict[str, ErrorSeries] = {}
    gap = groundtruth_max_gap_us(folder.metrics)
    if folder.estimates is not None:
        est = folder.estimates
        out["online"] = errors_against(gt, est.utime, est.pose, est.covariance, max_gap_us=gap)
    elif folder.online is not None:
        out["online"] = errors_against(gt, folder.online.utime, folder.online.pose, max_gap_us=gap)
    if folder.smoothed is not None:
        out["smoothed"] = errors_against(gt, folder.smoothed.utime, folder.smoothed.pose, max_gap_us=gap)
    if folder.measurements is not None:
        m = folder.measurements
        out["measurements"] = errors_against(gt, m.utime, m.pose, m.covariance, max_gap_us=gap)
    if folder.odometry is not None:
        out["odometry"] = errors_against(gt, folder.odometry.utime, folder.odometry.pose, max_gap_us=gap)
    return {k: v for k, v in out.items() if v.utime.size}


def _t0(folder: ReplayFolder) -> int:
    starts = [
        s.utime[0] for s in (folder.groundtruth, folder.estimates, folder.online) if s is not None and len(s)
    ]
    return int(min(starts)) if starts else 0


def _write_figures(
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
    t0 = _t0(folder)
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
    t0 = _t0(folder)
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
    t0 = _t0(folder)
    ev = folder.events
    assert ev is not None
    online = errors["online"]
    declared = None
    if folder.estimates is not None:
        st = np.asarray(folder.estimates.status, dtype=object)
        declared = plots.seconds_since(folder.estimates.utime[st == "kidnap"], t0)
    threshold = _recovery_threshold(folder.metrics)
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


def _recovery_threshold(metrics: Mapping[str, Any]) -> float:
    """The metrics' recovery threshold (a key ``recovery_threshold_m``), else :data:`RECOVERY_THRESHOLD_M`."""
    for path, value in _leaves(metrics):
        if path and path[-1] == "recovery_threshold_m" and isinstance(value, (int, float)):
            return float(value)
    return RECOVERY_THRESHOLD_M


# ---------------------------------------------------------------------------------------------------------
# Markdown


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value).replace("|", "\\|")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _markdown(
    folder: ReplayFolder,
    errors: Mapping[str, ErrorSeries],
    figures: Mapping[str, str],
    recoveries: Sequence[float | None] | None,
    title: str,
) -> str:
    lines = [f"# {title}", ""]
    lines += _section_summary(folder)
    if _is_replay_schema(folder.metrics):
        lines += _section_replay_metrics(folder)
        if not folder.metrics.get("trajectories"):
            lines += _section_errors(folder, errors)
    else:
        lines += _section_metrics(folder)
        lines += _section_errors(folder, errors)
    lines += _section_status(folder)
    lines += _section_kidnaps(folder, recoveries)
    lines += _section_noise(folder)
    lines += _section_figures(folder, figures)
    if folder.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in folder.notes] + [""]
    lines += ["## Configuration", ""]
    if folder.config_text is None:
        lines += ["config.toml is absent.", ""]
    else:
        lines += ["```toml", folder.config_text.rstrip(), "```", ""]
    if folder.metrics:
        lines += ["<details><summary>metrics.json as written by the replay</summary>", "", "```json"]
        lines += [json.dumps(folder.metrics, indent=1), "```", "", "</details>", ""]
    return "\n".join(lines)


REPLAY_SCHEMA_PREFIX = "relocalize.replay.metrics/"

#: Rows of the error table of a replay's metrics.json: (label, path below trajectories.<series>, unit factor).
_ERROR_ROWS: tuple[tuple[str, tuple[str, ...], float], ...] = (
    ("ATE translation RMSE [m]", ("ate", "translation_m", "rmse"), 1.0),
    ("ATE translation mean [m]", ("ate", "translation_m", "mean"), 1.0),
    ("ATE translation median [m]", ("ate", "translation_m", "median"), 1.0),
    ("ATE translation max [m]", ("ate", "translation_m", "max"), 1.0),
    ("ATE heading RMSE [deg]", ("ate", "heading_rad", "rmse"), 180.0 / math.pi),
    ("ATE translation RMSE, SE(2)-aligned [m]", ("ate_aligned", "translation_m", "rmse"), 1.0),
    ("RPE translation RMSE per frame [m]", ("rpe", "translation_m", "rmse"), 1.0),
    ("RPE heading RMSE per frame [deg]", ("rpe", "heading_rad", "rmse"), 180.0 / math.pi),
    ("frames evaluated", ("n",), 1.0),
)


def _is_replay_schema(metrics: Mapping[str, Any]) -> bool:
    return str(metrics.get("schema", "")).startswith(REPLAY_SCHEMA_PREFIX)


def _get(data: Any, path: Sequence[str]) -> Any:
    for key in path:
        if not isinstance(data, Mapping) or key not in data:
            return None
        data = data[key]
    return data


def _number(value: Any, factor: float = 1.0) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "–"
    if isinstance(value, int) and factor == 1.0:
        return str(value)
    v = float(value) * factor
    if not math.isfinite(v):
        return str(v)
    # Fixed decimals line the columns up; very small or large values keep three significant digits.
    return f"{v:.3f}" if v == 0 or 0.01 <= abs(v) < 1e5 else f"{v:.3g}"


def _series_table(block: Mapping[str, Any]) -> list[str]:
    present = [s for s in SERIES if isinstance(block.get(s), Mapping)]
    if not present:
        return []
    rows = [
        [label, *(_number(_get(block[s], path), factor) for s in present)]
        for label, path, factor in _ERROR_ROWS
        if any(_get(block[s], path) is not None for s in present)
    ]
    return _table(["metric", *(plots.LABELS.get(s, s) for s in present)], rows)


def _section_replay_metrics(folder: ReplayFolder) -> list[str]:
    m = folder.metrics
    lines = ["## Errors against ground truth (metrics.json)", ""]
    trajectories = m.get("trajectories") or {}
    if not m.get("groundtruth") or not trajectories:
        lines += ["The replay had no ground truth: no errors were computed.", ""]
    else:
        lines += [
            *_headline(trajectories, m.get("consistency") or {}),
            "Every series at the measurement frames; ATE without alignment (the map frame is the "
            "reference) and after an SE(2) alignment; RPE between consecutive frames.",
            "",
            *_not_scored(m.get("groundtruth_coverage")),
            *_series_table(trajectories),
            "",
        ]
        nodes = m.get("at_groundtruth_nodes")
        if isinstance(nodes, Mapping) and _series_table(nodes):
            lines += [
                f"At the {nodes.get('n_nodes', '?')} ground-truth graph nodes, where the ground truth is "
                "precise:",
                "",
                *_series_table(nodes),
                "",
            ]
    lines += _consistency_table(m.get("consistency") or {})
    return lines


def _not_scored(coverage: Any) -> list[str]:
    """The sentence saying which frames the replay did not score against ground truth, and why."""
    if not isinstance(coverage, Mapping) or not isinstance(coverage.get("frames_not_scored"), Mapping):
        return []
    gap, outside = (
        coverage["frames_not_scored"].get(k) or 0 for k in ("groundtruth_gap", "outside_groundtruth")
    )
    if not gap and not outside:
        return []
    total = gap + outside + (coverage.get("frames_scored") or 0)
    return [
        f"**{gap + outside} of {total} frames are not scored** (left out of every error and NEES below): "
        f"{gap} inside ground-truth gaps longer than {_fmt(coverage.get('max_gap_s'))} s, {outside} outside "
        "the ground truth's time span.",
        "",
    ]


def _headline(trajectories: Mapping[str, Any], consistency: Mapping[str, Any]) -> list[str]:
    """One sentence a reader looks for first: the fused error against what it was fused from."""
    rmse = {
        s: v
        for s in SERIES
        if isinstance(v := _get(trajectories.get(s), ("ate", "translation_m", "rmse")), (int, float))
    }
    if "online" not in rmse:
        return []
    parts = [f"**Position RMSE: online {rmse['online']:.3g} m**"]
    parts += [
        f"{plots.LABELS[s]} {rmse[s]:.3g} m" for s in ("smoothed", "measurements", "odometry") if s in rmse
    ]
    lines = ["; ".join(parts) + "."]
    nees = consistency.get("nees")
    if isinstance(nees, Mapping) and isinstance(nees.get("mean"), (int, float)):
        bounds = nees.get("mean_bounds_95") or [None, None]
        hi = bounds[1] if isinstance(bounds[1], (int, float)) else None
        verdict = ""
        if hi is not None:
            lo = bounds[0] if isinstance(bounds[0], (int, float)) else 0.0
            if nees["mean"] > hi:
                verdict = ": the online covariance is over-confident"
            elif nees["mean"] < lo:
                verdict = ": the online covariance is over-cautious"
            else:
                verdict = ": consistent"
        lines.append(
            f"Mean NEES of the online estimate {nees['mean']:.3g} (expected {nees.get('dof', 3)}){verdict}."
        )
    return [" ".join(lines), ""]


def _consistency_table(consistency: Mapping[str, Any]) -> list[str]:
    rows = []
    candidates = [("NEES, online estimate", consistency.get("nees"))]
    nis = consistency.get("nis") or {}
    candidates += [(f"NIS, {k.replace('_', ' ')} measurements", v) for k, v in nis.items()]
    for label, c in candidates:
        if not isinstance(c, Mapping):
            continue
        bounds = c.get("mean_bounds_95") or [None, None]
        rows.append(
            [
                label,
                _number(c.get("dof")),
                _number(c.get("n")),
                _number(c.get("mean")),
                f"{_number(bounds[0])} – {_number(bounds[1])}",
                _percent(c.get("fraction_inside_95")),
                _percent(c.get("fraction_above_95")),
            ]
        )
    if not rows:
        return []
    head = [
        "check",
        "dimension",
        "frames",
        "mean",
        "95 % bounds of the mean",
        "inside 95 % per frame",
        "above",
    ]
    return [
        "### Consistency",
        "",
        "A calibrated covariance gives a mean inside its bounds and about 95 % of the frames inside the "
        "per-frame χ² bounds; a mean far above them means the covariance claims more certainty than the "
        "errors show.",
        "",
        *_table(head, rows),
        "",
    ]


def _percent(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "–"
    return f"{100.0 * float(value):.1f} %"


def _section_summary(folder: ReplayFolder) -> list[str]:
    est = folder.estimates
    lines = [f"- folder: `{folder.path}`", f"- world frame: {folder.world_frame}"]
    if est is not None and len(est):
        span = (int(est.utime[-1]) - int(est.utime[0])) / 1e6
        lines.append(
            f"- frames: {len(est)} measurement frames over {span:.1f} s, "
            f"{int(np.sum(est.valid))} with an online estimate"
        )
    if folder.groundtruth is None:
        lines.append(
            "- ground truth: **absent** (groundtruth.tum not in the folder): no errors, error "
            "figures or NEES can be computed for this run"
        )
    else:
        lines.append(f"- ground truth: {len(folder.groundtruth)} poses")
    if folder.events is not None:
        lines.append(
            f"- events: {len(folder.events)} ({', '.join(sorted(set(folder.events.kind))) or 'none'})"
        )
    return ["## Run", "", *lines, ""]


def _section_metrics(folder: ReplayFolder) -> list[str]:
    lines = ["## Metrics (from metrics.json)", ""]
    if not folder.metrics:
        return [*lines, "metrics.json is absent or empty.", ""]
    table, rest = metrics_by_series(folder.metrics)
    present = [s for s in SERIES if any(s in row for row in table.values())]
    if table:
        lines += _table(
            ["metric", *present],
            [[m, *(_number(row[s]) if s in row else "–" for s in present)] for m, row in table.items()],
        )
        lines.append("")
    numeric_rest = {k: v for k, v in rest.items() if not isinstance(v, str)}
    if numeric_rest:
        lines += ["Other values:", ""]
        lines += _table(["key", "value"], [[k, _fmt(v)] for k, v in numeric_rest.items()])
        lines.append("")
    return lines


def _section_errors(folder: ReplayFolder, errors: Mapping[str, ErrorSeries]) -> list[str]:
    lines = ["## Position error computed from the files", ""]
    if folder.groundtruth is None:
        return [*lines, "Not available: this folder has no ground truth (groundtruth.tum).", ""]
    if not errors:
        return [*lines, "No frame of any trajectory lies inside the ground truth's coverage.", ""]
    lines += [
        "Errors against ground truth interpolated at each series' own times, in the world frame, "
        "without alignment (metres).",
        "",
    ]
    rows = []
    for key in SERIES:
        if key not in errors:
            continue
        s = _statistics(errors[key].position_error)
        rows.append(
            [
                plots.LABELS.get(key, key),
                str(int(s["frames"])),
                *(f"{s[k]:.3f}" for k in ("rmse", "mean", "median", "p95", "max")),
            ]
        )
    lines += _table(["series", "frames", "RMSE", "mean", "median", "95 %", "max"], rows)
    in_gap = {k: e.in_groundtruth_gap for k, e in errors.items() if e.in_groundtruth_gap}
    if in_gap:
        lines += [
            "",
            "Not scored, inside ground-truth gaps longer than "
            f"{groundtruth_max_gap_us(folder.metrics) / 1e6:g} s: "
            + ", ".join(f"{plots.LABELS.get(k, k)} {n} frames" for k, n in in_gap.items())
            + ".",
        ]
    nees_rows = []
    for key in ("online", "measurements"):
        if key in errors and (n := errors[key].nees()) is not None:
            values, dof = n
            lo, hi = plots.chi2_bounds(dof)
            v = values[np.isfinite(values)]
            if v.size:
                inside = 100.0 * float(np.mean((v >= lo) & (v <= hi)))
                nees_rows.append(
                    [plots.LABELS.get(key, key), str(dof), f"{float(np.mean(v)):.2f}", f"{inside:.1f} %"]
                )
    if nees_rows:
        lines += [
            "",
            "Consistency (a calibrated covariance gives a mean NEES near its dimension and about "
            "95 % of frames inside the per-frame bounds):",
            "",
        ]
        lines += _table(["series", "dimension", "mean NEES", "inside 95 % χ² bounds"], nees_rows)
    return [*lines, ""]


def _section_status(folder: ReplayFolder) -> list[str]:
    lines = ["## Measurement status", ""]
    if folder.estimates is None:
        lines += ["estimates.csv is absent: no per-frame status.", ""]
    else:
        st = folder.estimates.status
        n = max(len(st), 1)
        rows = [
            [name, str(st.count(name)), f"{100.0 * st.count(name) / n:.1f} %"]
            for name in MEASUREMENT_STATUSES
        ]
        lines += [*_table(["status (estimates.csv)", "frames", "share"], rows), ""]
    counts = folder.metrics.get("counts")
    if isinstance(counts, Mapping) and counts:
        lines += ["Counts reported by the replay (metrics.json):", ""]
        lines += [*_table(["count", "value"], [[str(k), _fmt(v)] for k, v in counts.items()]), ""]
    return lines


def _section_kidnaps(folder: ReplayFolder, recoveries: Sequence[float | None] | None) -> list[str]:
    """Teleports and what the back end made of them; nothing when the session has none."""
    ev = folder.events
    declared = folder.estimates.status.count("kidnap") if folder.estimates is not None else 0
    if (ev is None or len(ev) == 0) and declared == 0:
        return []
    lines = ["## Kidnaps", ""]
    if ev is not None and len(ev):
        t0 = _t0(folder)
        threshold = _recovery_threshold(folder.metrics)
        rows = []
        for k in range(len(ev)):
            jump = float(np.hypot(*(ev.pose_to[k, :2] - ev.pose_from[k, :2])))
            if recoveries is None:
                outcome = "unknown (no ground truth)"
            else:
                rec = recoveries[k] if k < len(recoveries) else None
                outcome = "not recovered" if rec is None else f"{rec:.1f}"
            rows.append([f"{(int(ev.utime[k]) - t0) / 1e6:.1f}", ev.kind[k], f"{jump:.1f}", outcome])
        lines += [
            f"Recovered: the online position error back below {threshold:g} m before the next teleport.",
            "",
            *_table(["teleport at [s]", "kind", "carried [m]", "recovered after [s]"], rows),
            "",
        ]
    lines += [f"The back end declared {declared} kidnap(s) (frames with status `kidnap`).", ""]
    return lines


def _section_noise(folder: ReplayFolder) -> list[str]:
    lines = ["## Noise models and settings", ""]
    found: dict[str, Any] = {}
    if _is_replay_schema(folder.metrics):
        odo = folder.metrics.get("odometry_noise")
        if isinstance(odo, Mapping):
            found["odometry covariance"] = odo.get("detail") or odo.get("source")
    else:
        _, rest = metrics_by_series(folder.metrics)
        keys = ("noise", "covariance_source", "model", "strategy", "kernel", "source", "fallback")
        found.update({k: v for k, v in rest.items() if isinstance(v, str) or any(w in k for w in keys)})
        found.pop("world_frame", None)
    cfg = _config(folder.config_text)
    meas = cfg.get("measurements")
    if isinstance(meas, Mapping):
        scale = _fmt(meas.get("covariance_scale", 1.0))
        floor_m = _fmt(meas.get("floor_position_sigma_m", 0.0))
        floor_rad = _fmt(meas.get("floor_heading_sigma_rad", 0.0))
        found["measurement covariance"] = (
            f"each measurement's own (world axes), × {scale}, floors σ ≥ {floor_m} m / {floor_rad} rad"
        )
    if "strategy" in cfg:
        found["strategy"] = cfg["strategy"]
    backend = cfg.get("backend")
    resolved = cfg.get("resolved", {}).get("backend") if isinstance(cfg.get("resolved"), Mapping) else None
    if isinstance(resolved, Mapping):  # what the strategy resolved to (config.toml's [resolved] table)
        backend = {**(backend if isinstance(backend, Mapping) else {}), **resolved}
    if isinstance(backend, Mapping):
        for key in ("kernel", "kernel_threshold", "gate", "gate_probability", "smoother", "lag_frames"):
            if key in backend:
                found[f"back end {key.replace('_', ' ')}"] = backend[key]
    prior = cfg.get("prior")
    if isinstance(prior, Mapping) and "mode" in prior:
        found["initial prior"] = f"{prior['mode']}, offset {_fmt(prior.get('offset', [0, 0, 0]))}"
    if not found:
        return [*lines, "Neither metrics.json nor config.toml names the noise models.", ""]
    return [*lines, *(f"- {k}: {_fmt(v)}" for k, v in found.items()), ""]


def _config(text: str | None) -> dict[str, Any]:
    import tomllib

    if not text:
        return {}
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}


_CAPTIONS: Mapping[str, str] = {
    "trajectory": "Trajectory in plan view, with the online estimate's 3σ position covariance ellipses "
    "(magnified as the legend states when they would be too small to see).",
    "measurements": "What the back end did with each measurement.",
    "error_over_time": "Online error over time with the ±3σ band the estimator claims.",
    "error_cdf": "Cumulative distribution of the position error of each series.",
    "consistency": "NEES over time with χ² bounds.",
    "kidnap": "Position error around teleports, with the recovery threshold.",
}


def _section_figures(folder: ReplayFolder, figures: Mapping[str, str]) -> list[str]:
    lines = ["## Figures", ""]
    for key, name in figures.items():
        lines += [f"### {_CAPTIONS[key]}", "", f"![{key}]({name})", ""]
    if folder.groundtruth is None:
        lines += ["Error over time, error CDF and NEES figures are not drawn: there is no ground truth.", ""]
    return lines
