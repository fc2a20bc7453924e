"""metrics.json as the replay wrote it: its leaves, its numbers by series, the schema it declares."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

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
#: Position error (m) below which the robot counts as re-localized after a teleport, unless metrics.json
#: names its own ``recovery_threshold_m``.
RECOVERY_THRESHOLD_M = 5.0
#: The prefix of the ``schema`` a replay's own metrics.json declares.
REPLAY_SCHEMA_PREFIX = "relocalize.replay.metrics/"


def leaves(data: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    """Every leaf of nested mappings as (path of keys, value), in order."""
    if isinstance(data, Mapping):
        out: list[tuple[tuple[str, ...], Any]] = []
        for k, v in data.items():
            out.extend(leaves(v, (*prefix, str(k))))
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
    for path, value in leaves(metrics):
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        hits = [i for i, p in enumerate(path) if p in _SERIES_ALIASES]
        if numeric and len(hits) == 1:
            series = _SERIES_ALIASES[path[hits[0]]]
            metric = ".".join(p for i, p in enumerate(path) if i != hits[0]) or "value"
            table.setdefault(metric, {})[series] = float(value)
        else:
            rest[".".join(path)] = value
    return table, rest


def is_replay_schema(metrics: Mapping[str, Any]) -> bool:
    """Whether ``metrics`` is a replay's own metrics.json (its ``schema`` says so)."""
    return str(metrics.get("schema", "")).startswith(REPLAY_SCHEMA_PREFIX)


def recovery_threshold(metrics: Mapping[str, Any]) -> float:
    """The metrics' recovery threshold (a key ``recovery_threshold_m``), else :data:`RECOVERY_THRESHOLD_M`."""
    for path, value in leaves(metrics):
        if path and path[-1] == "recovery_threshold_m" and isinstance(value, (int, float)):
            return float(value)
    return RECOVERY_THRESHOLD_M
