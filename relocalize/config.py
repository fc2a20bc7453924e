"""Configuration plumbing: frozen dataclasses merged with TOML files and ``--set key=value`` overrides.

Each component owns one frozen dataclass (its schema, with defaults and units in the field names or
docstrings). This module only merges: unknown keys are errors, values are checked against the field's
type, and the resolved config can be written back as TOML (saved next to every result).

Checks every schema gets here, whatever its own checks add: a float key takes only finite numbers (no
key of the project takes NaN or inf), and a float key whose name holds ``sigma`` is a standard deviation,
``0 <= sigma <= MAX_SIGMA``, so that its square stays a finite variance. A config file may carry a
top-level ``[resolved]`` table (:data:`RESOLVED_TABLE`): a record of what the run resolved the keys to
(a replay's ``config.toml``), which :func:`resolve` ignores when it reads the file back.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from relocalize.errors import ConfigError, quoted

logger = logging.getLogger(__name__)

T = TypeVar("T")

#: The largest standard deviation a config key or flag takes (m or rad): its square and sums of squares
#: stay far from float overflow, and 1e9 m is beyond any map.
MAX_SIGMA = 1e9
#: The top-level table of a saved config that records resolved values; never read back as keys.
RESOLVED_TABLE = "resolved"
_SIGMA_KEY = re.compile(r"(?:^|[._])sigmas?(?:[._\[]|$)")


def check_float(value: float, key: str) -> float:
    """``value`` if it is finite, and for a ``sigma`` key within ``[0, MAX_SIGMA]``.

    Raises:
        ConfigError: naming ``key`` and the value.
    """
    if not math.isfinite(value):
        raise ConfigError(f"{key}: expected a finite number, got {quoted(value)}")
    if _SIGMA_KEY.search(key.rsplit(".", 1)[-1]) is not None:
        check_sigma(value, key, positive=False)
    return value


def check_sigma(value: float, key: str, *, positive: bool = True) -> float:
    """``value`` as a standard deviation: finite, > 0 (or >= 0 when not ``positive``), <= MAX_SIGMA.

    Raises:
        ConfigError: naming ``key`` (a config key or a flag) and the value.
    """
    low = "> 0" if positive else ">= 0"
    ok = math.isfinite(value) and (value > 0 if positive else value >= 0) and value <= MAX_SIGMA
    if not ok:
        raise ConfigError(
            f"{key}: expected a standard deviation {low} and at most {MAX_SIGMA:g} (its square must be a "
            f"finite variance), got {quoted(value)}"
        )
    return value


def check_values(config: Any, prefix: str = "") -> None:
    """Apply :func:`check_float` to every float of a config dataclass instance, nested tables included
    (the checks :func:`from_dict` makes on what a file or ``--set`` gives, for a config built in code).

    Raises:
        ConfigError: naming the first bad key.
    """
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            check_values(v, key + ".")
        elif isinstance(v, float):
            check_float(v, key)
        elif isinstance(v, tuple):
            for i, x in enumerate(v):
                if isinstance(x, float):
                    check_float(x, f"{key}[{i}]")


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``tp``; convert lists to tuples and ints to floats."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as e:
                errors.append(e)
        if len(errors) == 1:  # ``X | None``: X's own message says what was expected
            raise errors[0]
        raise ConfigError(f"{key}: {quoted(value)} does not match {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{key}: expected one of {list(args)}, got {quoted(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {quoted(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if _is_dataclass_type(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {quoted(value)}")
        return from_dict(tp, value, prefix=f"{key}.")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {quoted(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {quoted(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond float range
            raise ConfigError(f"{key}: expected a finite number, got {quoted(value)}") from None
        return check_float(number, key)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {quoted(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {quoted(value)}")
        return value
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise ConfigError(f"{key}: cannot use {quoted(value)} as {tp}")


def from_dict(cls: type[T], data: Mapping[str, Any], *, prefix: str = "", base: T | None = None) -> T:
    """Build ``cls`` from ``data``, starting from ``base`` (or the defaults). Unknown keys are errors."""
    if not _is_dataclass_type(cls):
        raise TypeError(f"{cls} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown configuration key {prefix}{unknown[0]}; known keys here: "
            + ", ".join(prefix + k for k in sorted(fields))
        )
    start = base if base is not None else cls()
    changes: dict[str, Any] = {}
    for name, value in data.items():
        tp = hints[name]
        current = getattr(start, name)
        if _is_dataclass_type(tp) and isinstance(value, Mapping):
            changes[name] = from_dict(tp, value, prefix=f"{prefix}{name}.", base=current)
        else:
            changes[name] = _coerce(value, tp, prefix + name)
    return dataclasses.replace(start, **changes)  # type: ignore[type-var]


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value``; the value is read as a TOML value, or else taken as a bare string."""
    if "=" not in text:
        raise ConfigError(f"--set expects key=value, got {quoted(text)}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"--set expects key=value, got {quoted(text)}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def nest(path: Sequence[str], value: Any) -> dict[str, Any]:
    """``["a", "b"], 1`` → ``{"a": {"b": 1}}``."""
    out: dict[str, Any] = {path[-1]: value}
    for part in reversed(path[:-1]):
        out = {part: out}
    return out


def deep_merge(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    """Merge b into a copy of a, recursively for nested tables."""
    out = dict(a)
    for k, v in b.items():
        if k in out and isinstance(out[k], Mapping) and isinstance(v, Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file (UTF-8, a leading byte-order mark allowed) with the stdlib's safe parser.

    Raises:
        ConfigError: naming the file: absent, a directory, unreadable, not UTF-8 text, or not TOML.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: expected a TOML file, found a directory") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the TOML file: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise ConfigError(
            f"{p}, line {line}: not a TOML file: not UTF-8 text (byte 0x{data[e.start]:02x})"
        ) from None
    try:
        return tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None


def load_config_file(path: str | Path, cls: type[Any]) -> dict[str, Any]:
    """:func:`load_toml` of a config file for ``cls``, without its :data:`RESOLVED_TABLE` (a record of
    what a run resolved, not keys to set) unless ``cls`` has a key of that name."""
    data = load_toml(path)
    names = {f.name for f in dataclasses.fields(cls)}
    if RESOLVED_TABLE in data and RESOLVED_TABLE not in names:
        logger.debug("%s: the [%s] table is a record of a run and is not read back", path, RESOLVED_TABLE)
        del data[RESOLVED_TABLE]
    return data


def resolve(
    cls: type[T],
    *,
    files: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
    base: Mapping[str, Any] | None = None,
) -> T:
    """Defaults ← ``base`` ← each file in order (its ``[resolved]`` table left out) ← each ``key=value``
    override.

    Raises:
        ConfigError: an unknown key or a bad value, naming the file (or ``--set``) that gave it.
    """
    merged: dict[str, Any] = dict(base or {})
    for f in files:
        data = load_config_file(f, cls)
        _check_alone(cls, data, str(f))
        merged = deep_merge(merged, data)
    for o in overrides:
        path, value = parse_override(o)
        data = nest(path, value)
        _check_alone(cls, data, "--set")
        merged = deep_merge(merged, data)
    return from_dict(cls, merged)


def _check_alone(cls: type[Any], data: Mapping[str, Any], where: str) -> None:
    """The keys and values of one file or override on their own, so an error names where it came from."""
    try:
        from_dict(cls, data)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def to_dict(config: Any) -> dict[str, Any]:
    """A dataclass config as plain nested dicts, lists and scalars (None values left out)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out[f.name] = to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        elif v is not None:
            out[f.name] = v
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not isinstance(v, float) or v == v else "nan"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {quoted(v)} to TOML")


def dumps_toml(data: Mapping[str, Any]) -> str:
    """Serialise nested dicts of scalars and lists as TOML (tables after plain keys)."""
    lines: list[str] = []

    def emit(table: Mapping[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
        tables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
        if prefix and scalars:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        if scalars:
            lines.append("")
        for k, v in tables.items():
            emit(v, f"{prefix}.{k}" if prefix else k)

    emit(data, "")
    return "\n".join(lines).rstrip() + "\n"
