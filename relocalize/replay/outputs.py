"""Writing a replay's results into its output folder (each file atomic: complete or absent).

Files (docs/architecture.md; schemas in docs/formats.md):

- ``config.toml`` — always: the config (the strategy's resolved keys in its ``[resolved]`` table);
- ``tum``: ``trajectory_online.tum`` (from the first estimate on), ``trajectory_smoothed.tum``,
  ``trajectory_odometry.tum`` (odometry alone, anchored at the first ground-truth pose), and
  ``groundtruth.tum`` (ground truth at the frames, when it exists);
- ``estimates``: ``estimates.csv`` (every frame; NaN pose fields empty before the first estimate) and
  ``measurements.csv`` (the frames' measurements as the back end used them, world axes);
- ``metrics``: ``metrics.json``;
- ``mcap``: ``replay.mcap`` (session, measurements, online and smoothed estimates).

``report`` is written by the CLI layer (relocalize.report sits above the replay).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from relocalize.config import dumps_toml
from relocalize.errors import ConfigError
from relocalize.io.atomic import write_text_atomic
from relocalize.io.csvfiles import write_estimates, write_measurements
from relocalize.io.tum import write_tum
from relocalize.replay.config import OUTPUTS, config_document
from relocalize.replay.loop import ReplayResult
from relocalize.types import Events

logger = logging.getLogger(__name__)

CONFIG_FILE = "config.toml"
ONLINE_TUM = "trajectory_online.tum"
SMOOTHED_TUM = "trajectory_smoothed.tum"
GROUNDTRUTH_TUM = "groundtruth.tum"
ODOMETRY_TUM = "trajectory_odometry.tum"
ESTIMATES_CSV = "estimates.csv"
MEASUREMENTS_CSV = "measurements.csv"
METRICS_JSON = "metrics.json"
REPLAY_MCAP = "replay.mcap"
#: Event kind of a kidnap the back end declared (``/relocalize/events`` in replay.mcap).
KIDNAP_DECLARED = "kidnap-declared"


#: Files written for each output kind (``report`` also writes PNG figures beside ``report.md``).
OUTPUT_FILES: dict[str, tuple[str, ...]] = {
    "tum": (ONLINE_TUM, SMOOTHED_TUM, ODOMETRY_TUM, GROUNDTRUTH_TUM),
    # measurements.modes.csv: the modes file write_measurements puts beside measurements.csv when the
    # measurements carry modes (relocalize.io.measurement_modes.measurement_modes_path).
    "estimates": (ESTIMATES_CSV, MEASUREMENTS_CSV, "measurements.modes.csv"),
    "metrics": (METRICS_JSON,),
    "mcap": (REPLAY_MCAP,),
    "report": ("report.md",),
}


def output_file_names(outputs: Iterable[str]) -> tuple[str, ...]:
    """The names of the files a replay with these output kinds writes in its folder (``config.toml``
    first), to check the folder before the replay starts (:func:`relocalize.io.atomic.check_output_dir`)."""
    names = [CONFIG_FILE]
    for kind in outputs:
        names.extend(OUTPUT_FILES.get(kind, ()))
    return tuple(names)


def write_config(out_dir: str | Path, result: ReplayResult) -> Path:
    """``config.toml``: the replay's config, with what its strategy resolved to in ``[resolved]``."""
    path = Path(out_dir) / CONFIG_FILE
    write_text_atomic(path, dumps_toml(config_document(result.config)))
    return path


def write_outputs(
    result: ReplayResult, out_dir: str | Path, outputs: Iterable[str] | None = None
) -> list[Path]:
    """Write the chosen outputs (default: the config's ``outputs``) and ``config.toml`` into ``out_dir``.

    ``report`` in ``outputs`` is accepted and left to the caller (the CLI calls relocalize.report).

    Returns:
        The paths written.

    Raises:
        ConfigError: an unknown output name.
    """
    chosen = tuple(result.config.outputs if outputs is None else outputs)
    unknown = sorted(set(chosen) - set(OUTPUTS))
    if unknown:
        raise ConfigError(f"unknown output {unknown[0]!r}; expected a subset of {list(OUTPUTS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [write_config(out, result)]
    if "tum" in chosen:
        written += _write_tum(out, result)
    if "estimates" in chosen:
        write_estimates(out / ESTIMATES_CSV, result.online)
        write_measurements(out / MEASUREMENTS_CSV, result.measurements)
        written += [out / ESTIMATES_CSV, out / MEASUREMENTS_CSV]
    if "metrics" in chosen:
        write_text_atomic(out / METRICS_JSON, json.dumps(result.metrics, indent=2, sort_keys=False) + "\n")
        written.append(out / METRICS_JSON)
    if "mcap" in chosen:
        from relocalize.io.mcap_write import write_mcap

        session = dataclasses.replace(
            result.session, measurements=result.measurements, events=with_declared_kidnaps(result)
        )
        write_mcap(
            out / REPLAY_MCAP,
            session,
            estimates=result.online,
            smoothed=result.smoothed,
            image_format="jpeg",
            progress=result.config.progress,
        )
        written.append(out / REPLAY_MCAP)
    logger.info("wrote %s", ", ".join(p.name for p in written))
    return written


def with_declared_kidnaps(result: ReplayResult) -> Events | None:
    """The session's events plus one ``kidnap-declared`` event per frame with status ``kidnap``.

    A declared kidnap's ``pose_from`` is the online estimate of the frame before it (the track that was
    abandoned), ``pose_to`` the re-localized estimate; both are estimates, not true poses.
    """
    online = result.online
    rows = [i for i, st in enumerate(online.status) if st == "kidnap" and i > 0]
    base = result.session.events
    if not rows:
        return base
    events = base if base is not None else Events.empty()
    utime = np.concatenate([events.utime, online.utime[rows]])
    kinds = (*events.kind, *([KIDNAP_DECLARED] * len(rows)))
    pose_from = np.concatenate([events.pose_from, online.pose[[i - 1 for i in rows]]])
    pose_to = np.concatenate([events.pose_to, online.pose[rows]])
    order = np.argsort(utime, kind="stable")
    return Events(utime[order], tuple(kinds[i] for i in order), pose_from[order], pose_to[order])


def _write_tum(out: Path, result: ReplayResult) -> list[Path]:
    paths = []
    online = result.online.as_series()
    if len(online):
        write_tum(out / ONLINE_TUM, online)
        paths.append(out / ONLINE_TUM)
    if len(result.smoothed):
        write_tum(out / SMOOTHED_TUM, result.smoothed)
        paths.append(out / SMOOTHED_TUM)
    if len(result.odometry_only):
        write_tum(out / ODOMETRY_TUM, result.odometry_only)
        paths.append(out / ODOMETRY_TUM)
    if result.groundtruth is not None and len(result.groundtruth):
        write_tum(out / GROUNDTRUTH_TUM, result.groundtruth)
        paths.append(out / GROUNDTRUTH_TUM)
    return paths
