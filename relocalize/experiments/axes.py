"""Axis values and the derived axes of a sweep: what a run's varied values set in its ReplayConfig.

A derived axis (:data:`DERIVED_AXES`) is a quantity that is not itself a ReplayConfig key: a prior offset
as a distance and a bearing in degrees, a prior sigma, a measurement seed. :func:`resolve_overrides`
turns one run's varied values into ReplayConfig keys (metres and radians); the sweep spec
(:mod:`relocalize.experiments.sweep`) checks and expands the axes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from relocalize.config import deep_merge, nest
from relocalize.errors import ConfigError, quoted

#: One value of an axis: a scalar, or a list of scalars (a tuple).
Scalar = bool | int | float | str
Value = Scalar | tuple[Scalar, ...]

#: Derived axes and what each sets. Their values are turned into ReplayConfig keys per run by
#: :func:`resolve_overrides`; the keys they set cannot be axes of the same sweep.
DERIVED_AXES: Mapping[str, str] = {
    "prior_offset_m": "distance of the prior from its pose, metres (sets prior.offset x, y)",
    "prior_bearing_deg": "direction of that offset in world axes, degrees from x towards y (default 0)",
    "prior_heading_offset_deg": "heading error of the prior, degrees (sets prior.offset θ)",
    "prior_sigma_m": "prior position sigma, metres, for x and y (sets prior.sigmas x, y)",
    "prior_sigma_heading_deg": "prior heading sigma, degrees (sets prior.sigmas θ)",
    "measurement_seed": "an integer filled into the measurements path's {seed} (one simulated set each)",
}
#: The derived axis that picks a measurements file, and the placeholder of the path it fills.
SEED_AXIS = "measurement_seed"
SEED_PLACEHOLDER = "{seed}"
#: The ReplayConfig keys written by the derived axes, and the axes that write them.
PRIOR_OFFSET_KEY = "prior.offset"
PRIOR_SIGMAS_KEY = "prior.sigmas"
#: Where the heading sigma comes from when only ``prior_sigma_m`` is varied and the base has no sigmas.
PRIOR_DEFAULT_SIGMAS_KEY = "prior.default_sigmas"
OFFSET_AXES = ("prior_offset_m", "prior_bearing_deg", "prior_heading_offset_deg")
SIGMA_AXES = ("prior_sigma_m", "prior_sigma_heading_deg")
#: Prior heading sigma used with ``prior_sigma_m`` when neither an axis nor the base gives one.
DEFAULT_PRIOR_SIGMA_HEADING_RAD = math.pi


def resolve_overrides(varied: Sequence[tuple[str, Value]], base_config: Any) -> dict[str, Any]:
    """Turn one run's varied values into ReplayConfig keys (nested tables), derived axes included.

    Args:
        varied: (axis name, value) pairs.
        base_config: the base ReplayConfig instance; supplies the parts of ``prior.offset`` and
            ``prior.sigmas`` that no axis sets.

    Returns:
        nested overrides to merge over the base table.
    """
    values = dict(varied)
    out: dict[str, Any] = {}
    for name, value in varied:
        if name not in DERIVED_AXES:
            v = list(value) if isinstance(value, tuple) else value
            out = deep_merge(out, nest(name.split("."), v))
    if any(n in values for n in OFFSET_AXES):
        offset = _prior_offset(values, _lookup(base_config, PRIOR_OFFSET_KEY))
        out = deep_merge(out, nest(PRIOR_OFFSET_KEY.split("."), list(offset)))
    if any(n in values for n in SIGMA_AXES):
        sigmas = _prior_sigmas(
            values, _lookup(base_config, PRIOR_SIGMAS_KEY), _lookup(base_config, PRIOR_DEFAULT_SIGMAS_KEY)
        )
        out = deep_merge(out, nest(PRIOR_SIGMAS_KEY.split("."), list(sigmas)))
    return out


def _lookup(config: Any, dotted: str) -> Any:
    """``config.a.b`` for ``"a.b"``, or None where a part is missing."""
    for part in dotted.split("."):
        config = getattr(config, part, None)
        if config is None:
            return None
    return config


def _number(values: Mapping[str, Value], key: str) -> float | None:
    if key not in values:
        return None
    v = values[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"derived axis {key} needs a number, got {quoted(v)}")
    return float(v)


def _prior_offset(values: Mapping[str, Value], base: Any) -> tuple[float, float, float]:
    """(DX, DY, DTHETA) in world axes from distance, bearing and heading offset."""
    bx, by, bt = (float(v) for v in base) if base is not None else (0.0, 0.0, 0.0)
    dist = _number(values, "prior_offset_m")
    bearing = _number(values, "prior_bearing_deg")
    heading = _number(values, "prior_heading_offset_deg")
    if dist is not None or bearing is not None:
        d = dist if dist is not None else math.hypot(bx, by)
        b = math.radians(bearing) if bearing is not None else math.atan2(by, bx)
        bx, by = d * math.cos(b), d * math.sin(b)
    if heading is not None:
        bt = math.radians(heading)
    return (bx, by, bt)


def _prior_sigmas(values: Mapping[str, Value], base: Any, default: Any) -> tuple[float, float, float]:
    """(SX, SY, STHETA) from a position sigma and a heading sigma.

    What no axis sets comes from the base's sigmas, else (heading only) the base's default sigmas,
    else :data:`DEFAULT_PRIOR_SIGMA_HEADING_RAD`.
    """
    if base is not None:
        sx, sy, st = (float(v) for v in base)
    else:
        sx = sy = math.nan
        st = float(default[2]) if default is not None else DEFAULT_PRIOR_SIGMA_HEADING_RAD
    s = _number(values, "prior_sigma_m")
    h = _number(values, "prior_sigma_heading_deg")
    if s is not None:
        sx = sy = s
    if h is not None:
        st = math.radians(h)
    if not (math.isfinite(sx) and math.isfinite(sy)):
        raise ConfigError("prior_sigma_heading_deg needs prior_sigma_m or base prior.sigmas")
    return (sx, sy, st)
