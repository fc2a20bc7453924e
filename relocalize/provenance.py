"""What a result was made on: the machine's description (``machine.json``) and the run record a pipeline
writes beside its results (``config.toml`` + ``machine.json``; docs/formats.md §11).

The description is read from the running machine, never typed in: platform, CPU model (``/proc/cpuinfo``,
else :func:`platform.processor`), core count, the load average when the run started, the Python version
and the versions of the project's key packages. Package versions come from their installed metadata
(:func:`importlib.metadata.version`), so describing the machine imports no heavy package; ``loaded``
says which of them the process had imported when it was described.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import sys
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from relocalize.config import dumps_toml
from relocalize.errors import InputFormatError, MissingInputError
from relocalize.io.atomic import write_text_atomic

#: The run record's files, written beside a pipeline's results.
CONFIG_NAME = "config.toml"
MACHINE_NAME = "machine.json"
#: The distributions whose versions a description records (those installed).
KEY_PACKAGES: tuple[str, ...] = ("numpy", "scipy", "gtsam", "torch", "matplotlib", "ray")
#: The keys every description has (``read_machine`` checks them).
MACHINE_KEYS: tuple[str, ...] = (
    "recorded_utc",
    "platform",
    "cpu_model",
    "cpu_count",
    "load_average",
    "python",
    "packages",
    "loaded",
)


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name: the first ``model name`` line of ``cpuinfo`` (Linux), else
    :func:`platform.processor`, else ``"unknown"``."""
    try:
        text = cpuinfo.read_text(encoding="utf-8", errors="replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("model name", "Model", "cpu model") and value.strip():
            return value.strip()
    return platform.processor() or "unknown"


def package_versions(names: tuple[str, ...] = KEY_PACKAGES) -> dict[str, str]:
    """Installed version of each distribution in ``names`` (absent ones left out), without importing it."""
    out: dict[str, str] = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def describe_machine() -> dict[str, Any]:
    """This machine and process now (the keys of :data:`MACHINE_KEYS`): ``load_average`` is the 1, 5
    and 15 minute load average (None where the system has none), ``loaded`` the key packages the
    process has imported."""
    try:
        load: list[float] | None = [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        load = None
    return {
        "recorded_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "platform": platform.platform(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": load,
        "python": platform.python_version(),
        "packages": package_versions(),
        "loaded": sorted(n for n in KEY_PACKAGES if n in sys.modules),
    }


def machine_line(machine: Mapping[str, Any]) -> str:
    """One line for a results section: CPU, cores, load at the start, Python and package versions."""
    load = machine.get("load_average")
    parts = [
        f"{machine['cpu_model']}, {machine['cpu_count']} cores",
        f"load {load[0]:.1f} at the start" if load else "load unknown",
        f"{machine['platform']}",
        f"Python {machine['python']}",
    ]
    packages = machine.get("packages", {})
    parts += [f"{name} {packages[name]}" for name in ("numpy", "gtsam", "torch") if name in packages]
    return ", ".join(parts)


def write_machine(path: str | Path, machine: Mapping[str, Any]) -> Path:
    """Write a description (:func:`describe_machine`) as JSON, atomically; returns ``path``."""
    p = Path(path)
    write_text_atomic(p, json.dumps(dict(machine), indent=2) + "\n")
    return p


def read_machine(path: str | Path) -> dict[str, Any]:
    """Read ``machine.json`` back (the pair of :func:`write_machine`).

    Raises:
        MissingInputError: no such file.
        InputFormatError: not JSON, not an object, or a key of :data:`MACHINE_KEYS` missing.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissingInputError(f"{p}: machine description not found") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputFormatError(p, f"not JSON: {e.msg}", line=e.lineno) from None
    if not isinstance(data, dict):
        raise InputFormatError(p, f"expected a JSON object, found {type(data).__name__}")
    missing = [k for k in MACHINE_KEYS if k not in data]
    if missing:
        raise InputFormatError(p, f"expected the key {missing[0]!r} of a machine description")
    return data


def write_run_record(
    out: str | Path,
    config: Mapping[str, Any] | None,
    machine: Mapping[str, Any] | None = None,
    *,
    config_name: str = CONFIG_NAME,
) -> dict[str, Any]:
    """Write ``config_name`` (``config``, the resolved config as plain tables: ``relocalize.config.to_dict``
    or a component's document; None where the library step already wrote it) and ``machine.json``
    (``machine``, default :func:`describe_machine` now) into ``out``; returns the machine description.

    ``config_name`` is ``config.toml`` unless a library step writes its own ``config.toml`` in the same
    folder (a replay's): the script's config is then ``<script>.toml`` beside it."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    if config is not None:
        write_text_atomic(folder / config_name, dumps_toml(config))
    described = dict(machine) if machine is not None else describe_machine()
    write_machine(folder / MACHINE_NAME, described)
    return described
