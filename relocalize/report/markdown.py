"""The report's markdown: its sections in order, the run's summary, noise models and settings, figures
with captions, notes and the configuration verbatim."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from relocalize.report.folder import ReplayFolder
from relocalize.report.metrics import is_replay_schema, metrics_by_series
from relocalize.report.scoring import ErrorSeries
from relocalize.report.tables import (
    format_value,
    section_errors,
    section_kidnaps,
    section_metrics,
    section_modes,
    section_replay_metrics,
    section_status,
    section_trust,
)


def render_markdown(
    folder: ReplayFolder,
    errors: Mapping[str, ErrorSeries],
    figures: Mapping[str, str],
    recoveries: Sequence[float | None] | None,
    title: str,
) -> str:
    """The text of report.md: a heading, the run, the metrics (a replay's own metrics.json tabulated by
    series, any other shown as it is), the errors computed from the files, measurement status, kidnaps,
    noise models, the figures (``figures``: key → file name), notes, the configuration verbatim."""
    lines = [f"# {title}", ""]
    lines += _section_summary(folder)
    if is_replay_schema(folder.metrics):
        lines += section_replay_metrics(folder)
        if not folder.metrics.get("trajectories"):
            lines += section_errors(folder, errors)
    else:
        lines += section_metrics(folder)
        lines += section_errors(folder, errors)
    lines += section_status(folder)
    lines += section_modes(folder)
    lines += section_trust(folder)
    lines += section_kidnaps(folder, recoveries)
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


def _section_noise(folder: ReplayFolder) -> list[str]:
    lines = ["## Noise models and settings", ""]
    found: dict[str, Any] = {}
    if is_replay_schema(folder.metrics):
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
        scale = format_value(meas.get("covariance_scale", 1.0))
        floor_m = format_value(meas.get("floor_position_sigma_m", 0.0))
        floor_rad = format_value(meas.get("floor_heading_sigma_rad", 0.0))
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
        found["initial prior"] = f"{prior['mode']}, offset {format_value(prior.get('offset', [0, 0, 0]))}"
    if not found:
        return [*lines, "Neither metrics.json nor config.toml names the noise models.", ""]
    return [*lines, *(f"- {k}: {format_value(v)}" for k, v in found.items()), ""]


def _config(text: str | None) -> dict[str, Any]:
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
