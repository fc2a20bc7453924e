"""Several replay runs side by side: one table from their metrics.json and overlaid figures.

:func:`write_comparison` reads replay output folders (docs/formats.md §9) and writes into one folder
``compare.md`` (the table, the runs and the figures), ``compare.csv`` (the table, one row per run) and
three PNG figures: the runs' trajectories over the ground truth, their position error over time and its
cumulative distribution, each for the online and the smoothed estimate. The numbers of the table are
those of each run's metrics.json, unchanged (the CSV holds them bit for bit, in SI units; the markdown
shows headings in degrees); a value a run's metrics.json lacks is "—" (empty in the CSV). The errors of
the figures are computed from each run's files against its own ``groundtruth.tum``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize import plots
from relocalize.errors import ConfigError, InputFormatError, MissingInputError
from relocalize.io.atomic import atomic_write, check_output_dir, write_text_atomic
from relocalize.io.textio import read_text
from relocalize.report import (
    REPLAY_SCHEMA_PREFIX,
    ErrorSeries,
    ReplayFolder,
    errors_against,
    read_replay_folder,
)
from relocalize.types import Events, PoseSeries

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: What a missing value shows in the markdown table.
MISSING = "—"
#: Resolution of the PNG figures.
FIGURE_DPI = 110
#: The files written into the comparison folder.
MARKDOWN_NAME, CSV_NAME = "compare.md", "compare.csv"
FIGURE_NAMES: Mapping[str, str] = {
    "trajectories": "compare_trajectories.png",
    "error_over_time": "compare_error_over_time.png",
    "error_cdf": "compare_error_cdf.png",
}
#: The series the figures compare, with the line style of each in the CDF.
SERIES_STYLES: Mapping[str, str] = {"online": "-", "smoothed": "--"}


@dataclass(frozen=True)
class Column:
    """One value of the table.

    Attributes:
        key: the CSV column (its unit in the name; SI, as in metrics.json).
        label: the markdown row (its unit as shown).
        path: where metrics.json holds the value.
        shown_factor: the markdown shows value × this (e.g. rad → deg).
        percent: the markdown shows the value as a percentage.
    """

    key: str
    label: str
    path: tuple[str, ...]
    shown_factor: float = 1.0
    percent: bool = False


def _series_columns(series: str) -> tuple[Column, ...]:
    deg = 180.0 / math.pi
    block = ("trajectories", series)
    return (
        Column(f"ate_{series}_rmse_m", f"ATE RMSE, {series} [m]", (*block, "ate", "translation_m", "rmse")),
        Column(
            f"ate_heading_{series}_rmse_rad",
            f"ATE heading RMSE, {series} [deg]",
            (*block, "ate", "heading_rad", "rmse"),
            deg,
        ),
        Column(
            f"rpe_{series}_rmse_m",
            f"RPE RMSE per frame, {series} [m]",
            (*block, "rpe", "translation_m", "rmse"),
        ),
        Column(
            f"rpe_heading_{series}_rmse_rad",
            f"RPE heading RMSE per frame, {series} [deg]",
            (*block, "rpe", "heading_rad", "rmse"),
            deg,
        ),
    )


#: The table's values, in order: errors of the online and smoothed estimates, the online estimate's
#: consistency, and the measurement counts by status.
COLUMNS: tuple[Column, ...] = (
    *_series_columns("online"),
    *_series_columns("smoothed"),
    Column("anees_online", "ANEES, online (mean NEES)", ("consistency", "nees", "mean")),
    Column("nees_dof", "NEES dimension", ("consistency", "nees", "dof")),
    Column(
        "nees_online_inside_95",
        "NEES inside its 95 % bounds, online",
        ("consistency", "nees", "fraction_inside_95"),
        percent=True,
    ),
    Column("frames", "frames", ("counts", "frames")),
    Column("used", "used", ("counts", "used")),
    Column("down_weighted", "down-weighted", ("counts", "down_weighted")),
    Column("rejected", "rejected", ("counts", "rejected")),
    Column("kidnap", "kidnap (declared)", ("counts", "kidnaps_declared")),
    Column("missing", "missing", ("counts", "missing")),
)
CSV_HEADER: tuple[str, ...] = ("label", "folder", *(c.key for c in COLUMNS))


# ---------------------------------------------------------------------------------------------------------
# The table


@dataclass(frozen=True)
class Run:
    """One replay folder to compare: its label, its metrics.json and the strategy its config names."""

    label: str
    path: Path
    metrics: Mapping[str, Any]
    strategy: str | None = None


def read_run(path: str | Path, label: str | None = None) -> Run:
    """The metrics.json (and strategy) of a replay's output folder.

    Raises:
        MissingInputError: the folder, or its metrics.json, is absent (not a replay's output folder).
        InputFormatError: metrics.json is not JSON, not an object, or not of the replay's schema.
    """
    root = Path(path)
    if not root.is_dir():
        raise MissingInputError(f"{root}: no such folder (expected a replay's output folder)")
    metrics_path = root / "metrics.json"
    if not metrics_path.is_file():
        raise MissingInputError(
            f"{root}: not a replay's output folder (no metrics.json; relocalize replay --out writes one "
            "unless --outputs leaves metrics out)"
        )
    try:
        metrics = json.loads(read_text(metrics_path, "metrics file"))
    except json.JSONDecodeError as e:
        raise InputFormatError(metrics_path, f"not valid JSON: {e.msg}", line=e.lineno) from None
    schema = metrics.get("schema") if isinstance(metrics, dict) else None
    if not isinstance(schema, str) or not schema.startswith(REPLAY_SCHEMA_PREFIX):
        raise InputFormatError(
            metrics_path,
            f"expected a replay's metrics (schema {REPLAY_SCHEMA_PREFIX}…), found schema {schema!r}; "
            f"is {root} a replay's output folder?",
        )
    return Run(label or root.resolve().name, root, metrics, _strategy(root / "config.toml"))


def _strategy(config_path: Path) -> str | None:
    if not config_path.is_file():
        return None
    try:
        value = tomllib.loads(config_path.read_text(encoding="utf-8")).get("strategy")
    except tomllib.TOMLDecodeError as e:
        raise InputFormatError(config_path, f"not valid TOML: {e}") from None
    return value if isinstance(value, str) else None


def _lookup(data: Any, path: Sequence[str]) -> float | int | None:
    for key in path:
        if not isinstance(data, Mapping) or key not in data:
            return None
        data = data[key]
    if isinstance(data, bool) or not isinstance(data, (int, float)):
        return None
    return data


def run_values(metrics: Mapping[str, Any]) -> dict[str, float | int | None]:
    """The table's values of one run's metrics.json, by column key; None where it has none."""
    return {c.key: _lookup(metrics, c.path) for c in COLUMNS}


def _shown(value: float | int | None, column: Column) -> str:
    if value is None:
        return MISSING
    if column.percent:
        return f"{100.0 * float(value):.1f} %"
    if isinstance(value, int) and column.shown_factor == 1.0:
        return str(value)
    v = float(value) * column.shown_factor
    if not math.isfinite(v):
        return str(v)
    return f"{v:.3f}" if v == 0 or 0.01 <= abs(v) < 1e5 else f"{v:.3g}"


def markdown_table(runs: Sequence[Run]) -> list[str]:
    """The table as markdown lines: one row per value, one column per run."""
    values = [run_values(r.metrics) for r in runs]
    lines = ["| metric | " + " | ".join(_cell(r.label) for r in runs) + " |"]
    lines.append("|---|" + "|".join("---:" for _ in runs) + "|")
    for c in COLUMNS:
        lines.append(f"| {c.label} | " + " | ".join(_shown(v[c.key], c) for v in values) + " |")
    return lines


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def write_comparison_csv(path: str | Path, runs: Sequence[Run]) -> None:
    """``compare.csv``: the header :data:`CSV_HEADER`, one row per run; floats by ``repr``, missing empty."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_HEADER)
    for r in runs:
        values = run_values(r.metrics)
        writer.writerow(
            [r.label, str(r.path), *("" if values[k] is None else repr(values[k]) for k in CSV_HEADER[2:])]
        )
    with atomic_write(path) as f:
        f.write(buf.getvalue())


def read_comparison_csv(path: str | Path) -> list[dict[str, str | float | int | None]]:
    """The rows of a ``compare.csv``: label and folder as text, the values as written (int, float or None).

    Raises:
        InputFormatError: naming the line: another header, a wrong field count, a value not a number.
    """
    p = Path(path)
    rows = list(csv.reader(io.StringIO(read_text(p, "comparison table"))))
    if not rows or tuple(rows[0]) != CSV_HEADER:
        raise InputFormatError(p, f"expected the header {','.join(CSV_HEADER)}", line=1)
    out: list[dict[str, str | float | int | None]] = []
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(CSV_HEADER):
            raise InputFormatError(p, f"expected {len(CSV_HEADER)} fields, found {len(row)}", line=number)
        record: dict[str, str | float | int | None] = {"label": row[0], "folder": row[1]}
        for key, text in zip(CSV_HEADER[2:], row[2:], strict=True):
            record[key] = _parse_value(p, number, key, text)
        out.append(record)
    return out


def _parse_value(path: Path, line: int, key: str, text: str) -> float | int | None:
    if text == "":
        return None
    try:
        return int(text) if text.lstrip("-").isdigit() else float(text)
    except ValueError:
        raise InputFormatError(path, f"column {key}: expected a number, found {text!r}", line=line) from None


# ---------------------------------------------------------------------------------------------------------
# The figures


@dataclass(frozen=True)
class RunTracks:
    """What the figures draw of one run: its errors and trajectories in the world frame."""

    folder: ReplayFolder
    positions: Mapping[str, FloatArray]
    """series → (N, 2) world positions (m)."""
    errors: Mapping[str, ErrorSeries]
    """series → errors against the run's own ground truth (only with ground truth)."""


def _tracks(folder: ReplayFolder) -> RunTracks:
    online: PoseSeries | None = folder.online
    if folder.estimates is not None:
        v = folder.estimates.valid
        online = PoseSeries(folder.estimates.utime[v], folder.estimates.pose[v], name="online")
    found = {"online": online, "smoothed": folder.smoothed}
    positions = {k: s.pose[:, :2] for k, s in found.items() if s is not None and len(s)}
    errors: dict[str, ErrorSeries] = {}
    if folder.groundtruth is not None and len(folder.groundtruth):
        for key, s in found.items():
            if s is not None and len(s):
                e = errors_against(folder.groundtruth, s.utime, s.pose)
                if e.utime.size:
                    errors[key] = e
    return RunTracks(folder, positions, errors)


def _broken_at_teleports(series: PoseSeries, events: Events | None) -> FloatArray:
    """(N + k, 2) positions with a NaN row before each of k teleports, so no line crosses the map."""
    if events is None or len(events) == 0:
        return series.pose[:, :2]
    at = np.unique(np.searchsorted(series.utime, events.utime))
    at = at[(at > 0) & (at < len(series))]
    return np.insert(series.pose[:, :2], at, np.nan, axis=0)


def _t0(tracks: Sequence[RunTracks]) -> int:
    starts = [
        int(s.utime[0])
        for t in tracks
        for s in (t.folder.groundtruth, t.folder.estimates, t.folder.online, t.folder.smoothed)
        if s is not None and len(s)
    ]
    return min(starts) if starts else 0


def _draw_figures(
    out: Path, labels: Sequence[str], tracks: Sequence[RunTracks], world_frame: str, dpi: int
) -> dict[str, str]:
    colours = plots.run_colors(labels)
    reference = next((t.folder for t in tracks if t.folder.groundtruth is not None), None)
    gt = None
    if reference is not None and reference.groundtruth is not None:
        gt = _broken_at_teleports(reference.groundtruth, reference.events)
    fig, axes = plots.new_figure(15.0, 7.0, ncols=2)
    for ax, series in zip(axes, SERIES_STYLES, strict=True):
        runs = {
            lb: t.positions[series] for lb, t in zip(labels, tracks, strict=True) if series in t.positions
        }
        plots.plot_trajectory_overlay(
            ax,
            runs,
            groundtruth=gt,
            world_frame=world_frame,
            colors=colours,
            title=f"{series.capitalize()} estimates",
        )
    written = {"trajectories": plots.save_png(fig, out / FIGURE_NAMES["trajectories"], dpi=dpi)}
    if any(t.errors for t in tracks):
        t0 = _t0(tracks)
        fig, axes = plots.new_figure(11.0, 8.0, nrows=2, sharex=True)
        for ax, series in zip(axes, SERIES_STYLES, strict=True):
            runs_t = {
                lb: (plots.seconds_since(t.errors[series].utime, t0), t.errors[series].position_error)
                for lb, t in zip(labels, tracks, strict=True)
                if series in t.errors
            }
            plots.plot_errors_over_time(
                ax,
                runs_t,
                colors=colours,
                title=f"Position error of the {series} estimate",
                xlabel="time [s]" if series == "smoothed" else None,
            )
        written["error_over_time"] = plots.save_png(fig, out / FIGURE_NAMES["error_over_time"], dpi=dpi)
        fig, (ax,) = plots.new_figure(9.0, 6.0)
        errors = {}
        styles, curve_colours = {}, {}
        for lb, t in zip(labels, tracks, strict=True):
            for series, style in SERIES_STYLES.items():
                if series in t.errors:
                    key = f"{lb}, {series}"
                    errors[key] = t.errors[series].position_error
                    styles[key], curve_colours[key] = style, colours[lb]
        plots.plot_error_cdf(ax, errors, colors=curve_colours, linestyles=styles)
        written["error_cdf"] = plots.save_png(fig, out / FIGURE_NAMES["error_cdf"], dpi=dpi)
    return {k: p.name for k, p in written.items()}


# ---------------------------------------------------------------------------------------------------------
# The comparison


def _labels(run_dirs: Sequence[Path], labels: Sequence[str] | None) -> list[str]:
    if labels is not None:
        if len(labels) != len(run_dirs):
            raise ConfigError(f"--labels: {len(labels)} labels for {len(run_dirs)} run folders")
        names = [str(lb) for lb in labels]
    else:
        names = [d.resolve().name for d in run_dirs]
    seen: dict[str, Path] = {}
    for name, d in zip(names, run_dirs, strict=True):
        if not name.strip():
            raise ConfigError(f"{d}: an empty label; give --labels")
        if name in seen:
            raise ConfigError(f"two runs are labelled {name!r} ({seen[name]} and {d}); give --labels")
        seen[name] = d
    return names


def write_comparison(
    run_dirs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    labels: Sequence[str] | None = None,
    dpi: int = FIGURE_DPI,
) -> Path:
    """Compare replay output folders: write compare.md, compare.csv and the figures into ``out_dir``.

    Args:
        run_dirs: the replays' output folders (their ``--out``), in the order of the table.
        out_dir: where the comparison goes (created when absent).
        labels: one name per run (default: the folders' names).
        dpi: resolution of the PNG figures.

    Returns:
        The path of compare.md.

    Raises:
        ConfigError: no run, labels that do not match the runs or repeat, an ``out_dir`` that cannot be
            the output folder (:func:`~relocalize.io.atomic.check_output_dir`) or cannot be created.
        MissingInputError, InputFormatError: a folder that is not a replay's output (naming it), or a
            malformed file in one; runs in different world frames (their plan views cannot overlay).
    """
    dirs = [Path(d) for d in run_dirs]
    if not dirs:
        raise ConfigError("no run folder to compare; name one or more replay output folders")
    names = _labels(dirs, labels)
    runs = [read_run(d, name) for d, name in zip(dirs, names, strict=True)]
    tracks = [_tracks(read_replay_folder(d)) for d in dirs]
    frames = {t.folder.world_frame for t in tracks}
    if len(frames) > 1:
        first = tracks[0].folder.world_frame
        odd = next(r for r, t in zip(runs, tracks, strict=True) if t.folder.world_frame != first)
        raise InputFormatError(
            odd.path / "metrics.json",
            f"world frame {next(iter(frames - {first}))} differs from {first} of {runs[0].path}; "
            "compare runs of logs in one world frame",
        )
    out = check_output_dir(out_dir, files=(MARKDOWN_NAME, CSV_NAME, *FIGURE_NAMES.values()))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{out}: cannot create the folder ({e.strerror or e})") from None
    figures = _draw_figures(out, names, tracks, tracks[0].folder.world_frame, dpi)
    write_comparison_csv(out / CSV_NAME, runs)
    path = out / MARKDOWN_NAME
    write_text_atomic(path, "\n".join(_markdown(runs, tracks, figures)) + "\n")
    logger.info("wrote %s, %s and %d figures", path, CSV_NAME, len(figures))
    return path


_CAPTIONS: Mapping[str, str] = {
    "trajectories": "Trajectories of the online and smoothed estimates over the ground truth.",
    "error_over_time": "Position error over time against each run's ground truth.",
    "error_cdf": "Cumulative distribution of the position error (solid: online; dashed: smoothed).",
}


def _markdown(runs: Sequence[Run], tracks: Sequence[RunTracks], figures: Mapping[str, str]) -> list[str]:
    lines = [f"# Comparison of {len(runs)} replay run{'s' if len(runs) != 1 else ''}", ""]
    lines += ["| run | folder | session | strategy | ground truth |", "|---|---|---|---|---|"]
    for r, t in zip(runs, tracks, strict=True):
        session = r.metrics.get("session")
        gt = "yes" if t.folder.groundtruth is not None else "no"
        lines.append(
            f"| {_cell(r.label)} | `{r.path}` | {_cell(str(session)) if session else MISSING} | "
            f"{r.strategy or MISSING} | {gt} |"
        )
    lines += [
        "",
        "## Metrics (each run's metrics.json)",
        "",
        "ATE without alignment and RPE between consecutive frames, at the measurement frames; the NEES of "
        f"the online estimate against ground truth; measurement counts by status. {MISSING}: the run's "
        f"metrics.json has no such value (no ground truth, position-only measurements, …). {CSV_NAME} holds "
        "the same values unrounded, in SI units.",
        "",
        *markdown_table(runs),
        "",
        "## Figures",
        "",
    ]
    for key, name in figures.items():
        lines += [f"### {_CAPTIONS[key]}", "", f"![{key}]({name})", ""]
    notes = _notes(runs, tracks)
    if notes:
        lines += ["## Notes", "", *(f"- {n}" for n in notes), ""]
    return lines


def _notes(runs: Sequence[Run], tracks: Sequence[RunTracks]) -> list[str]:
    notes = []
    with_gt = [
        (r, t.folder.groundtruth)
        for r, t in zip(runs, tracks, strict=True)
        if t.folder.groundtruth is not None
    ]
    if not with_gt:
        notes.append("No run has ground truth: no error figures are drawn.")
    else:
        ref_run, ref = with_gt[0]
        for r, g in with_gt[1:]:
            if (
                g is not None
                and ref is not None
                and not (np.array_equal(g.utime, ref.utime) and np.array_equal(g.pose, ref.pose))
            ):
                notes.append(
                    f"The ground truth of {r.label} differs from that of {ref_run.label}: the trajectory "
                    f"figure shows {ref_run.label}'s; each run's errors are against its own."
                )
    for r, t in zip(runs, tracks, strict=True):
        if t.folder.groundtruth is None:
            notes.append(f"{r.label} has no ground truth (groundtruth.tum): no errors drawn for it.")
    return notes
