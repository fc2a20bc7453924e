"""The report's tables: markdown formatting, and the sections built of tables (metrics, errors against
ground truth, consistency, measurement status, kidnaps)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from relocalize import plots
from relocalize.report.folder import ReplayFolder
from relocalize.report.metrics import SERIES, metrics_by_series, recovery_threshold
from relocalize.report.scoring import ErrorSeries, error_statistics, groundtruth_max_gap_us
from relocalize.types import MEASUREMENT_STATUSES


def format_value(value: Any) -> str:
    """A value as a table cell: booleans lower case, floats to 6 significant digits, lists bracketed."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value).replace("|", "\\|")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A markdown table's lines."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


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


def _get(data: Any, path: Sequence[str]) -> Any:
    for key in path:
        if not isinstance(data, Mapping) or key not in data:
            return None
        data = data[key]
    return data


def format_number(value: Any, factor: float = 1.0) -> str:
    """A number (× ``factor``) as a table cell lined up in its column; "–" for anything else."""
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
        [label, *(format_number(_get(block[s], path), factor) for s in present)]
        for label, path, factor in _ERROR_ROWS
        if any(_get(block[s], path) is not None for s in present)
    ]
    return markdown_table(["metric", *(plots.LABELS.get(s, s) for s in present)], rows)


def section_replay_metrics(folder: ReplayFolder) -> list[str]:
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
        f"{gap} inside ground-truth gaps longer than {format_value(coverage.get('max_gap_s'))} s, "
        f"{outside} outside the ground truth's time span.",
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
                format_number(c.get("dof")),
                format_number(c.get("n")),
                format_number(c.get("mean")),
                f"{format_number(bounds[0])} – {format_number(bounds[1])}",
                format_percent(c.get("fraction_inside_95")),
                format_percent(c.get("fraction_above_95")),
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
        *markdown_table(head, rows),
        "",
    ]


def format_percent(value: Any) -> str:
    """A fraction as a percentage cell; "–" for anything else."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "–"
    return f"{100.0 * float(value):.1f} %"


def section_metrics(folder: ReplayFolder) -> list[str]:
    lines = ["## Metrics (from metrics.json)", ""]
    if not folder.metrics:
        return [*lines, "metrics.json is absent or empty.", ""]
    table, rest = metrics_by_series(folder.metrics)
    present = [s for s in SERIES if any(s in row for row in table.values())]
    if table:
        lines += markdown_table(
            ["metric", *present],
            [[m, *(format_number(row[s]) if s in row else "–" for s in present)] for m, row in table.items()],
        )
        lines.append("")
    numeric_rest = {k: v for k, v in rest.items() if not isinstance(v, str)}
    if numeric_rest:
        lines += ["Other values:", ""]
        lines += markdown_table(["key", "value"], [[k, format_value(v)] for k, v in numeric_rest.items()])
        lines.append("")
    return lines


def section_errors(folder: ReplayFolder, errors: Mapping[str, ErrorSeries]) -> list[str]:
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
        s = error_statistics(errors[key].position_error)
        rows.append(
            [
                plots.LABELS.get(key, key),
                str(int(s["frames"])),
                *(f"{s[k]:.3f}" for k in ("rmse", "mean", "median", "p95", "max")),
            ]
        )
    lines += markdown_table(["series", "frames", "RMSE", "mean", "median", "95 %", "max"], rows)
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
        lines += markdown_table(["series", "dimension", "mean NEES", "inside 95 % χ² bounds"], nees_rows)
    return [*lines, ""]


def section_status(folder: ReplayFolder) -> list[str]:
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
        lines += [*markdown_table(["status (estimates.csv)", "frames", "share"], rows), ""]
    counts = folder.metrics.get("counts")
    if isinstance(counts, Mapping) and counts:
        lines += ["Counts reported by the replay (metrics.json):", ""]
        lines += [
            *markdown_table(["count", "value"], [[str(k), format_value(v)] for k, v in counts.items()]),
            "",
        ]
    return lines


def section_modes(folder: ReplayFolder) -> list[str]:
    """How multimodal the measurements were (their modes file, or the MCAP's); nothing when they carry
    no modes."""
    meas = folder.measurements
    if meas is None or meas.modes is None or len(meas) == 0:
        return []
    modes = meas.modes
    n = len(meas)
    count = modes.count(n)
    top = np.ones(n)  # a measurement without modes is its own single mode of weight 1
    first = modes.mode == 0
    top[modes.row[first]] = modes.weight[first]
    total = np.ones(n)
    total[count > 0] = np.bincount(modes.row, weights=modes.weight, minlength=n)[count > 0]
    several = int(np.sum(count > 1))
    return [
        "## Measurement modes",
        "",
        f"- {several} of {n} measurements ({100.0 * several / n:.1f} %) carried more than one mode "
        f"(at most {int(count.max())})",
        f"- mean weight of the top mode: {float(np.mean(top)):.3f} (1 for a measurement that is its own "
        f"single mode); mean weight of the null component: {float(np.mean(1.0 - total)):.3f}",
        "",
    ]


def section_kidnaps(folder: ReplayFolder, recoveries: Sequence[float | None] | None) -> list[str]:
    """Teleports and what the back end made of them; nothing when the session has none."""
    ev = folder.events
    declared = folder.estimates.status.count("kidnap") if folder.estimates is not None else 0
    if (ev is None or len(ev) == 0) and declared == 0:
        return []
    lines = ["## Kidnaps", ""]
    if ev is not None and len(ev):
        t0 = folder.t0_utime
        threshold = recovery_threshold(folder.metrics)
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
            *markdown_table(["teleport at [s]", "kind", "carried [m]", "recovered after [s]"], rows),
            "",
        ]
    lines += [f"The back end declared {declared} kidnap(s) (frames with status `kidnap`).", ""]
    return lines


def section_trust(folder: ReplayFolder) -> list[str]:
    """What the measurement trust did (metrics.json's ``trust``); nothing when it was off."""
    trust = folder.metrics.get("trust") if folder.metrics else None
    if not trust:
        return []
    frames = int(trust.get("frames") or 0)
    guarded = int(trust.get("frames_guarded") or 0)
    lines = [
        "## Measurement trust",
        "",
        f"- mode `{trust.get('mode')}`{', with the do-no-harm guard' if trust.get('guard') else ''}: the "
        f"measurements' covariances rescaled by what their disagreement with odometry supports, fitted "
        f"on the last {format_value(trust.get('window_s'))} s before each frame (refitted every "
        f"{format_value(trust.get('update_every_s'))} s, baselines up to "
        f"{format_value(trust.get('max_baseline_s'))} s)",
        f"- {int(trust.get('frames_estimated') or 0)} of {frames} frames had an estimate; the rest kept "
        f"their stated covariance (times the warm-up factor)",
        "- median factor on the stated position covariance "
        f"{format_value(trust.get('median_position_factor'))}, on the heading variance "
        f"{format_value(trust.get('median_heading_factor'))} (variance units)",
    ]
    if trust.get("guard"):
        share = f"{100.0 * guarded / frames:.1f} %" if frames else "0 %"
        what = (
            "the data said the measurements' slowly varying errors were not better than odometry there, so "
            "the fused estimate follows odometry and the measurements only correct its drift"
            if guarded
            else "the data never said the measurements were worse than odometry"
        )
        lines.append(f"- do-no-harm guard: {guarded} frames ({share}) guarded — {what}")
    last = trust.get("last_window") or {}
    pos = last.get("position") or {}
    if pos:
        lines.append(
            f"- last window: white σ {format_value(float(pos['white_variance']) ** 0.5)} m, correlated σ "
            f"{format_value(float(pos['correlated_variance']) ** 0.5)} m with correlation time "
            f"{format_value(last.get('correlation_time_s'))} s, odometry covariance scale "
            f"{format_value(pos.get('odometry_scale'))}; a bias constant over the window cannot be seen "
            "without ground truth"
        )
    return [*lines, ""]
