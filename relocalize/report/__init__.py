"""The replay report: ``report.md`` and its PNG figures, written from a replay's output folder.

:func:`write_report` reads only files (the outputs of docs/architecture.md: ``estimates.csv``,
``trajectory_online.tum``, ``trajectory_smoothed.tum``, ``groundtruth.tum`` when ground truth exists,
``metrics.json``, ``config.toml``, and, when present, a measurements CSV, an events CSV and
``trajectory_odometry.tum``), so a report can be made again later from any result folder. Without ground
truth it draws no error figures and says so. ``metrics.json`` is shown as it is: its numbers are
tabulated by series (online, smoothed, measurements, odometry) where their keys say which, the rest as
they come.

The steps, one module each, in the order :func:`write_report` takes them:

- :mod:`~relocalize.report.folder`: reading the folder (:func:`read_replay_folder`, :class:`ReplayFolder`);
- :mod:`~relocalize.report.metrics`: metrics.json as written (its series, schema, recovery threshold);
- :mod:`~relocalize.report.scoring`: each series' errors against the ground truth (:class:`ErrorSeries`);
- :mod:`~relocalize.report.figures`: the PNG figures;
- :mod:`~relocalize.report.tables` and :mod:`~relocalize.report.markdown`: the text of report.md.
"""

from __future__ import annotations

import logging
from pathlib import Path

from relocalize.io.atomic import write_text_atomic
from relocalize.report.figures import (
    ELLIPSE_N_SIGMA,
    FIGURE_DPI,
    KIDNAP_WINDOW_S,
    KIDNAP_ZOOM_PANELS,
    write_figures,
)
from relocalize.report.folder import ReplayFolder, read_replay_folder, teleports
from relocalize.report.markdown import render_markdown
from relocalize.report.metrics import (
    RECOVERY_THRESHOLD_M,
    REPLAY_SCHEMA_PREFIX,
    SERIES,
    metrics_by_series,
)
from relocalize.report.scoring import (
    GROUNDTRUTH_MAX_GAP_US,
    ErrorSeries,
    errors_against,
    errors_by_series,
    groundtruth_max_gap_us,
)

__all__ = [
    "ELLIPSE_N_SIGMA",
    "FIGURE_DPI",
    "GROUNDTRUTH_MAX_GAP_US",
    "KIDNAP_WINDOW_S",
    "KIDNAP_ZOOM_PANELS",
    "RECOVERY_THRESHOLD_M",
    "REPLAY_SCHEMA_PREFIX",
    "SERIES",
    "ErrorSeries",
    "ReplayFolder",
    "errors_against",
    "errors_by_series",
    "groundtruth_max_gap_us",
    "metrics_by_series",
    "read_replay_folder",
    "teleports",
    "write_report",
]

logger = logging.getLogger(__name__)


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
    errors = errors_by_series(folder)
    figures, recoveries = write_figures(folder, errors, dpi)
    name = title or f"Replay report: {folder.path.resolve().name}"
    text = render_markdown(folder, errors, figures, recoveries, name)
    path = folder.path / "report.md"
    write_text_atomic(path, text)
    logger.info("wrote %s with %d figures", path, len(figures))
    return path
