"""Sweep specification: a base replay configuration, sessions and axes, expanded into run tasks.

A sweep spec is a TOML file (read with :func:`relocalize.config.load_toml`)::

    [sweep]
    root = "data/synth"              # NCLT-layout root, relative to the spec file
    sessions = ["2012-01-08"]        # optional (not empty); default: the one session found under root
    measurements = "session"         # "session" (ROOT/measurements_<date>.csv) or a measurements file;
                                     # "meas_{seed}.csv" with a measurement_seed axis
    mode = "grid"                    # "grid" (cartesian product) or "random" (seeded samples)
    samples = 200                    # random mode: number of draws
    seed = 0                         # random mode: generator seed
    convergence_threshold_m = 5.0    # online error below this, and staying, counts as converged

    [base]                           # ReplayConfig keys, as in a replay --config file
    prior.mode = "truth"

    [axes]                           # each: a list, or a range {start, stop, num|step[, log]}
    prior_offset_m = {start = 0.0, stop = 1000.0, num = 6}
    prior_bearing_deg = [0, 90, 180, 270]
    prior_sigma_m = [1.0, 10.0, 100.0]
    strategy = ["none", "robust", "gate"]
    "measurements.covariance_scale" = [0.5, 1.0, 2.0]
    backend.kernel = ["huber", "cauchy"]

    [outputs]                        # optional: files for chosen runs, besides their result row
    runs = ["3f9c2a1b7d40"]
    kinds = ["tum", "estimates"]

An axis is any ReplayConfig key (dotted for nested tables, or written as a nested table under
``[axes]``), or one of the **derived axes** of :data:`DERIVED_AXES`, which are turned into ReplayConfig
keys per run (e.g. a prior offset distance and bearing become ``prior.offset``;
:mod:`relocalize.experiments.axes`). Degrees appear only in
derived axis names that say so; everything handed to the replay is in metres and radians.

An axis lists each value once (a repeated value, or a range whose grid repeats one, would give two runs
the same id), and ``sessions`` names each session once. A spec file is UTF-8 TOML; a leading
byte-order mark is allowed.

A ``range`` has ``start`` and ``stop`` (both included) and either ``num`` (evenly spaced, or
geometrically with ``log = true``) or ``step``; with integer start, stop and step its values are
integers. In random mode a list axis is drawn uniformly from its
values and a range without ``num``/``step`` uniformly from [start, stop] (log-uniformly with
``log = true``); a range with them is drawn from its grid values.

Expansion is lazy (an iterator), so a sweep of a million runs never holds a million tasks. Each run's id
is a hash of its session and its varied values, stable across processes and invocations, so an
interrupted sweep can resume.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import logging
import math
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from relocalize.config import deep_merge, from_dict, load_toml
from relocalize.errors import ConfigError, quoted
from relocalize.experiments.axes import (
    DERIVED_AXES,
    OFFSET_AXES,
    PRIOR_OFFSET_KEY,
    PRIOR_SIGMAS_KEY,
    SEED_AXIS,
    SEED_PLACEHOLDER,
    SIGMA_AXES,
    Value,
    resolve_overrides,
)

logger = logging.getLogger(__name__)

SweepMode = Literal["grid", "random"]

_SWEEP_KEYS = (
    "root",
    "sessions",
    "measurements",
    "mode",
    "samples",
    "seed",
    "convergence_threshold_m",
)
_TOP_KEYS = ("sweep", "base", "axes", "outputs")
_OUTPUT_KEYS = ("runs", "kinds")
_RANGE_KEYS = frozenset({"start", "stop", "num", "step", "log"})


@dataclass(frozen=True)
class Range:
    """A numeric range of axis values; ``start`` and ``stop`` are both included.

    Attributes:
        start, stop: the ends.
        num: number of evenly spaced values (geometric with ``log``), or None.
        step: spacing of the values, or None; at most one of ``num`` and ``step``.
        log: geometric spacing (``num``) or log-uniform sampling (random mode).
        integer: the values are integers (``start``, ``stop`` and ``step`` all are).
    """

    start: float
    stop: float
    num: int | None = None
    step: float | None = None
    log: bool = False
    integer: bool = False

    @property
    def discrete(self) -> bool:
        return self.num is not None or self.step is not None

    def values(self) -> tuple[float, ...] | tuple[int, ...]:
        """The grid values, start to stop inclusive."""
        if self.integer and self.step is not None:
            return tuple(range(int(self.start), int(self.stop) + 1, int(self.step)))
        if self.num is not None:
            if self.log:
                return tuple(float(v) for v in np.geomspace(self.start, self.stop, self.num))
            return tuple(float(v) for v in np.linspace(self.start, self.stop, self.num))
        if self.step is not None:
            n = math.floor((self.stop - self.start) / self.step + 1e-9) + 1
            return tuple(float(self.start + i * self.step) for i in range(n))
        raise ConfigError(f"range {self.start}..{self.stop} needs num or step in grid mode")

    def sample(self, rng: np.random.Generator) -> float | int:
        """One draw: from the grid values when discrete, else uniform (log-uniform) in [start, stop]."""
        if self.discrete:
            vals = self.values()
            return vals[int(rng.integers(len(vals)))]
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.start), math.log(self.stop))))
        return float(rng.uniform(self.start, self.stop))


@dataclass(frozen=True)
class Axis:
    """One varied quantity: a ReplayConfig key (dotted) or a derived axis, with a list or a range."""

    name: str
    values: tuple[Value, ...] | None = None
    range: Range | None = None

    def grid_values(self) -> tuple[Value, ...]:
        if self.values is not None:
            return self.values
        assert self.range is not None
        return self.range.values()

    def sample(self, rng: np.random.Generator) -> Value:
        if self.values is not None:
            return self.values[int(rng.integers(len(self.values)))]
        assert self.range is not None
        return self.range.sample(rng)

    def checked_values(self) -> tuple[Value, ...]:
        """Values worth validating up front: the grid, or a continuous range's two ends."""
        if self.values is not None:
            return self.values
        assert self.range is not None
        if self.range.discrete:
            return self.range.values()
        return (self.range.start, self.range.stop)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep specification (see the module docstring for the file format).

    Attributes:
        root: the NCLT-layout root holding the sessions (absolute).
        sessions: session names (dates); empty means the one session found under ``root``.
        measurements: ``"session"`` or the absolute path of a measurements file.
        base: ReplayConfig keys common to every run, as nested tables.
        axes: the varied quantities, in file order.
        mode: ``"grid"`` or ``"random"``.
        samples: number of random draws (random mode).
        seed: random-mode generator seed.
        convergence_threshold_m: online position error below which a run counts as converged.
        output_runs: run ids that also write files.
        output_kinds: which files (``relocalize.replay.write_outputs`` kinds) those runs write.
        document: the spec as a plain dict with paths resolved: what is saved beside the results and
            compared on resume.
    """

    root: Path
    sessions: tuple[str, ...]
    measurements: str
    base: Mapping[str, Any]
    axes: tuple[Axis, ...]
    mode: SweepMode = "grid"
    samples: int = 0
    seed: int = 0
    convergence_threshold_m: float = 5.0
    output_runs: tuple[str, ...] = ()
    output_kinds: tuple[str, ...] = ()
    document: Mapping[str, Any] = field(default_factory=dict)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def total_runs(self) -> int:
        """Number of runs the spec expands to (before duplicate random draws are dropped)."""
        n_sessions = max(len(self.sessions), 1)
        if self.mode == "random":
            return self.samples * n_sessions
        return math.prod(len(a.grid_values()) for a in self.axes) * n_sessions


@dataclass(frozen=True)
class RunTask:
    """One replay of a sweep: small, picklable, self-contained.

    Attributes:
        run_id: stable id, a hash of the session and the varied values.
        index: position in the expansion order.
        root: the session root (absolute path as a string).
        session: session name, or None for the only session under root.
        measurements: ``"session"`` or the path of a measurements file.
        varied: (axis name, value) pairs in axis order; the values as the spec gives them.
        config: the run's ReplayConfig keys as nested tables: base merged with the resolved axes.
        convergence_threshold_m: see :class:`SweepSpec`.
        outputs: file kinds this run writes besides its row (usually none).
        out_dir: where those files go, or None.
    """

    run_id: str
    index: int
    root: str
    session: str | None
    measurements: str
    varied: tuple[tuple[str, Value], ...]
    config: Mapping[str, Any]
    convergence_threshold_m: float = 5.0
    outputs: tuple[str, ...] = ()
    out_dir: str | None = None


ConfigClass = type[Any]


def default_config_class() -> ConfigClass:
    """The replay's configuration schema (imported lazily: the replay is a sibling of this layer)."""
    try:
        from relocalize.replay.config import ReplayConfig
    except ImportError as e:  # pragma: no cover - depends on the installation state
        raise ConfigError(f"relocalize.replay is not available to validate the sweep spec: {e}") from None
    return ReplayConfig


# --------------------------------------------------------------------------------------------- parsing


def load_spec(path: str | Path, *, config_cls: ConfigClass | None = None) -> SweepSpec:
    """Read and validate a sweep spec file; relative paths in it are taken from the file's folder.

    Raises:
        ConfigError: naming the first unknown key or bad value, before any run starts.
    """
    p = Path(path)
    return parse_spec(load_toml(p), base_dir=p.resolve().parent, config_cls=config_cls, where=str(p))


def parse_spec(
    data: Mapping[str, Any],
    *,
    base_dir: str | Path = ".",
    config_cls: ConfigClass | None = None,
    where: str = "sweep spec",
) -> SweepSpec:
    """Build a :class:`SweepSpec` from parsed TOML and validate every key against ``config_cls``.

    Args:
        data: the TOML document.
        base_dir: folder that relative paths are taken from.
        config_cls: the replay config dataclass; default ``relocalize.replay.ReplayConfig``.
        where: name of the source for error messages.
    """
    cls = config_cls if config_cls is not None else default_config_class()
    _check_keys(data, _TOP_KEYS, f"{where}: ")
    sweep = _table(data, "sweep", where)
    _check_keys(sweep, _SWEEP_KEYS, f"{where}: sweep.")
    base = dict(_table(data, "base", where))
    outputs = _table(data, "outputs", where)
    _check_keys(outputs, _OUTPUT_KEYS, f"{where}: outputs.")

    if "root" not in sweep:
        raise ConfigError(f"{where}: sweep.root is required (the NCLT-layout root of the sessions)")
    root = (Path(base_dir) / _typed(sweep["root"], str, "sweep.root", where)).resolve()
    sessions = _sessions(sweep, where)
    meas = _typed(sweep.get("measurements", "session"), str, "sweep.measurements", where)
    if meas != "session":
        meas = str((Path(base_dir) / meas).resolve())
    mode = sweep.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise ConfigError(f"{where}: sweep.mode must be 'grid' or 'random', got {quoted(mode)}")
    samples = _typed(sweep.get("samples", 0), int, "sweep.samples", where)
    if mode == "random" and samples < 1:
        raise ConfigError(f"{where}: random mode needs sweep.samples >= 1, got {samples}")
    seed = _typed(sweep.get("seed", 0), int, "sweep.seed", where)
    key = "sweep.convergence_threshold_m"
    threshold = float(_typed(sweep.get("convergence_threshold_m", 5.0), (int, float), key, where))
    if not threshold > 0:
        raise ConfigError(f"{where}: sweep.convergence_threshold_m must be > 0, got {threshold}")

    axes = tuple(_parse_axes(_table(data, "axes", where), where, mode))
    spec = SweepSpec(
        root=root,
        sessions=sessions,
        measurements=meas,
        base=base,
        axes=axes,
        mode=mode,
        samples=samples,
        seed=seed,
        convergence_threshold_m=threshold,
        output_runs=tuple(_strings(outputs.get("runs", []), "outputs.runs", where)),
        output_kinds=tuple(_strings(outputs.get("kinds", []), "outputs.kinds", where)),
    )
    validate_spec(spec, cls, where=where)
    return dataclasses.replace(spec, document=spec_document(spec))


def _sessions(sweep: Mapping[str, Any], where: str) -> tuple[str, ...]:
    """``sweep.sessions``: absent means the one session under the root; a list names each session once."""
    if "sessions" not in sweep:
        return ()
    sessions = _strings(sweep["sessions"], "sweep.sessions", where)
    if not sessions:
        raise ConfigError(
            f"{where}: sweep.sessions is an empty list; name at least one session, or leave the key out "
            "to use the one session under sweep.root"
        )
    twice = _first_repeat(sessions)
    if twice is not None:
        raise ConfigError(f"{where}: sweep.sessions names session {quoted(twice)} twice")
    return tuple(sessions)


def _first_repeat(values: Sequence[Any]) -> Any | None:
    """The first value equal to an earlier one (numbers by value, 1 == 1.0; a boolean only equals a
    boolean), or None."""
    seen: list[Any] = []
    for v in values:
        key = _identity(v)
        if key in seen:
            return v
        seen.append(key)
    return None


def _identity(v: Any) -> Any:
    if isinstance(v, bool):
        return ("bool", v)
    if isinstance(v, (list, tuple)):
        return ("list", tuple(_identity(x) for x in v))
    return ("value", v)


def _check_keys(table: Mapping[str, Any], known: Sequence[str], prefix: str) -> None:
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key; expected one of {', '.join(known)}")


def _table(data: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: [{key}] must be a table, got {quoted(value)}")
    return value


def _strings(value: Any, key: str, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: {key} must be a list of strings, got {quoted(value)}")
    return value


def _typed(value: Any, tp: type[Any] | tuple[type[Any], ...], key: str, where: str) -> Any:
    if (isinstance(value, bool) and tp is not bool) or not isinstance(value, tp):
        raise ConfigError(f"{where}: {key} has the wrong type: {quoted(value)}")
    return value


def _parse_axes(table: Mapping[str, Any], where: str, mode: str, prefix: str = "") -> Iterator[Axis]:
    """Flatten ``[axes]``: a leaf is a list or a range table; any other table is a nested config table."""
    for key, value in table.items():
        name = prefix + key
        if isinstance(value, list):
            if not value:
                raise ConfigError(f"{where}: axis {name} has no values")
            twice = _first_repeat(value)
            if twice is not None:
                raise ConfigError(
                    f"{where}: axis {name} lists the value {quoted(twice)} twice (each value is one run)"
                )
            yield Axis(name, values=tuple(_freeze(v) for v in value))
        elif isinstance(value, Mapping) and ("start" in value or "stop" in value):
            yield Axis(name, range=_parse_range(value, f"{where}: axis {name}", mode))
        elif isinstance(value, Mapping):
            yield from _parse_axes(value, where, mode, prefix=name + ".")
        else:
            shown = quoted(value)
            raise ConfigError(
                f"{where}: axis {name} must be a list or a range {{start, stop, num|step}}, got {shown}"
            )


def _freeze(v: Any) -> Value:
    if isinstance(v, list):
        return tuple(v)
    if isinstance(v, (bool, int, float, str)):
        return v
    raise ConfigError(f"axis value {quoted(v)} is not a number, string, boolean or list")


def _finite(v: float) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer beyond float range
        return False


def _parse_range(t: Mapping[str, Any], where: str, mode: str) -> Range:
    unknown = sorted(set(t) - _RANGE_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown range key {unknown[0]}; expected start, stop, num, step, log")
    for k in ("start", "stop"):
        if k not in t or isinstance(t[k], bool) or not isinstance(t[k], (int, float)):
            raise ConfigError(f"{where}: range needs a number {k}, got {quoted(t.get(k))}")
        if not _finite(t[k]):
            raise ConfigError(f"{where}: range {k} must be finite, got {quoted(t[k])}")
    num, step = t.get("num"), t.get("step")
    if num is not None and step is not None:
        raise ConfigError(f"{where}: give num or step, not both")
    if num is not None and (isinstance(num, bool) or not isinstance(num, int) or num < 1):
        raise ConfigError(f"{where}: num must be an integer >= 1, got {quoted(num)}")
    if step is not None and (
        isinstance(step, bool) or not isinstance(step, (int, float)) or not _finite(step) or step <= 0
    ):
        raise ConfigError(f"{where}: step must be a finite number > 0, got {quoted(step)}")
    log = t.get("log", False)
    if not isinstance(log, bool):
        raise ConfigError(f"{where}: log must be true or false, got {quoted(log)}")
    integer = step is not None and all(isinstance(t[k], int) for k in ("start", "stop", "step"))
    r = Range(float(t["start"]), float(t["stop"]), num, None if step is None else float(step), log, integer)
    if r.stop < r.start:
        raise ConfigError(f"{where}: stop {r.stop} is below start {r.start}")
    if log and r.start <= 0:
        raise ConfigError(f"{where}: a log range needs start > 0, got {r.start}")
    if step is not None and log:
        raise ConfigError(f"{where}: log spacing goes with num, not step")
    if mode == "grid" and not r.discrete:
        raise ConfigError(f"{where}: a grid axis range needs num or step")
    if r.discrete:
        twice = _first_repeat(r.values())
        if twice is not None:
            raise ConfigError(
                f"{where}: the range gives the value {quoted(twice)} twice (start = stop with num > 1?); "
                "each value is one run"
            )
    return r


# ------------------------------------------------------------------------------------------ validation


def config_keys(cls: ConfigClass, prefix: str = "") -> dict[str, Any]:
    """Every (dotted) key of a config dataclass with its type annotation, nested tables included."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        out[prefix + f.name] = tp
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            out.update(config_keys(tp, prefix + f.name + "."))
    return out


def validate_spec(spec: SweepSpec, cls: ConfigClass, *, where: str = "sweep spec") -> None:
    """Check the base and every axis against ``cls`` before any run starts.

    Each axis value (a grid's every value, a continuous range's two ends) is tried on top of the base,
    so an unknown key or a bad value is reported with the axis that holds it.
    """
    try:
        base_cfg = from_dict(cls, spec.base)
        _check_config(base_cfg)
    except ConfigError as e:
        raise ConfigError(f"{where}: [base]: {e}") from None
    keys = config_keys(cls)
    names = spec.axis_names
    dup = [n for n in set(names) if names.count(n) > 1]
    if dup:
        raise ConfigError(f"{where}: axis {dup[0]} is given twice")
    for name in names:
        if name not in DERIVED_AXES and name not in keys:
            raise ConfigError(
                f"{where}: unknown axis {name}: neither a {cls.__name__} key nor a derived axis "
                f"({', '.join(DERIVED_AXES)})"
            )
    if any(n in names for n in OFFSET_AXES) and PRIOR_OFFSET_KEY in names:
        raise ConfigError(f"{where}: axis {PRIOR_OFFSET_KEY} conflicts with the derived prior offset axes")
    if any(n in names for n in SIGMA_AXES) and PRIOR_SIGMAS_KEY in names:
        raise ConfigError(f"{where}: axis {PRIOR_SIGMAS_KEY} conflicts with the derived prior sigma axes")
    # Each value is tried with every other axis at its first value (derived axes combine).
    first = {a.name: a.checked_values()[0] for a in spec.axes}
    for axis in spec.axes:
        for value in axis.checked_values():
            point = tuple((n, value if n == axis.name else v) for n, v in first.items())
            try:
                _check_config(from_dict(cls, deep_merge(spec.base, resolve_overrides(point, base_cfg))))
            except ConfigError as e:
                raise ConfigError(f"{where}: axis {axis.name} value {quoted(value)}: {e}") from None
    if SEED_AXIS in names:
        if SEED_PLACEHOLDER not in spec.measurements:
            raise ConfigError(
                f"{where}: the {SEED_AXIS} axis selects a measurements file: sweep.measurements must "
                f"contain {SEED_PLACEHOLDER}, got {spec.measurements!r}"
            )
        seeds = next(a for a in spec.axes if a.name == SEED_AXIS).checked_values()
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in seeds):
            raise ConfigError(f"{where}: axis {SEED_AXIS} needs integers, got {list(seeds)}")
    elif SEED_PLACEHOLDER in spec.measurements:
        raise ConfigError(
            f"{where}: sweep.measurements holds {SEED_PLACEHOLDER} but there is no {SEED_AXIS} axis"
        )
    if spec.output_kinds and "outputs" in keys:
        try:
            _check_config(from_dict(cls, deep_merge(spec.base, {"outputs": list(spec.output_kinds)})))
        except ConfigError as e:
            raise ConfigError(f"{where}: outputs.kinds: {e}") from None
    if spec.output_runs and not spec.output_kinds:
        raise ConfigError(f"{where}: outputs.runs needs outputs.kinds (which files those runs write)")


def _check_config(config: Any) -> None:
    """The schema's own value checks, where it has them (``ReplayConfig.resolved()``)."""
    check = getattr(config, "resolved", None)
    if callable(check):
        check()


# ----------------------------------------------------------------------------------------- expansion


def run_id(session: str | None, varied: Sequence[tuple[str, Value]]) -> str:
    """A stable 12-hex-digit id of a run: a hash of its session and varied values (order-free)."""
    doc = {"session": session, "varied": {k: _canonical(v) for k, v in sorted(varied)}}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]


def _canonical(v: Value) -> Any:
    if isinstance(v, float):
        return repr(v)  # exact round trip, independent of json's float formatting
    if isinstance(v, tuple):
        return [_canonical(x) for x in v]
    return v


def _varied_points(spec: SweepSpec) -> Iterator[tuple[Value, ...]]:
    if spec.mode == "grid":
        yield from itertools.product(*(a.grid_values() for a in spec.axes))
        return
    rng = np.random.default_rng(spec.seed)
    for _ in range(spec.samples):
        yield tuple(a.sample(rng) for a in spec.axes)


def expand(
    spec: SweepSpec,
    *,
    config_cls: ConfigClass | None = None,
    out_dir: str | Path | None = None,
) -> Iterator[RunTask]:
    """The runs of a sweep, lazily, sessions outermost; duplicate random draws are dropped (logged).

    Every session gets the same varied points, so results are paired across sessions.
    """
    cls = config_cls if config_cls is not None else default_config_class()
    base_cfg = from_dict(cls, spec.base)
    sessions: Sequence[str | None] = spec.sessions or (None,)
    wanted = set(spec.output_runs)
    index = 0
    duplicates = 0
    for session in sessions:
        seen: set[str] = set()
        for point in _varied_points(spec):
            varied = tuple(zip(spec.axis_names, point, strict=True))
            rid = run_id(session, varied)
            if rid in seen:
                duplicates += 1
                continue
            if spec.mode == "random":
                seen.add(rid)
            config = deep_merge(spec.base, resolve_overrides(varied, base_cfg))
            write = rid in wanted
            seed = dict(varied).get(SEED_AXIS)
            meas = (
                spec.measurements if seed is None else spec.measurements.replace(SEED_PLACEHOLDER, str(seed))
            )
            yield RunTask(
                run_id=rid,
                index=index,
                root=str(spec.root),
                session=session,
                measurements=meas,
                varied=varied,
                config=config,
                convergence_threshold_m=spec.convergence_threshold_m,
                outputs=spec.output_kinds if write else (),
                out_dir=str(Path(out_dir) / "runs" / rid) if (write and out_dir is not None) else None,
            )
            index += 1
    if duplicates:
        logger.info("dropped %d duplicate random draws", duplicates)


def spec_document(spec: SweepSpec) -> dict[str, Any]:
    """The spec as plain TOML-ready tables with resolved paths (saved beside the results)."""
    sweep: dict[str, Any] = {"root": str(spec.root)}
    if spec.sessions:  # absent, not empty: the document reads back as a spec (an empty list is refused)
        sweep["sessions"] = list(spec.sessions)
    sweep.update(
        measurements=spec.measurements, mode=spec.mode, convergence_threshold_m=spec.convergence_threshold_m
    )
    if spec.mode == "random":
        sweep["samples"] = spec.samples
        sweep["seed"] = spec.seed
    axes: dict[str, Any] = {}
    for a in spec.axes:
        if a.values is not None:
            axes[a.name] = [list(v) if isinstance(v, tuple) else v for v in a.values]
        else:
            assert a.range is not None
            r = {k: v for k, v in dataclasses.asdict(a.range).items() if v is not None and k != "integer"}
            if a.range.integer:
                r.update(start=int(a.range.start), stop=int(a.range.stop), step=int(a.range.step or 1))
            axes[a.name] = r
    doc: dict[str, Any] = {"sweep": sweep, "base": dict(spec.base), "axes": axes}
    if spec.output_runs or spec.output_kinds:
        doc["outputs"] = {"runs": list(spec.output_runs), "kinds": list(spec.output_kinds)}
    return doc
