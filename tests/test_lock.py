"""The lock files agree with pyproject.toml: every dependency is pinned, with hashes, inside its range."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)")


def read_lock(path: Path) -> dict[str, tuple[Version, int]]:
    """Map each pinned package of a pip-compile lock to (version, number of hashes)."""
    pins: dict[str, tuple[Version, int]] = {}
    current: str | None = None
    for line in path.read_text().splitlines():
        match = PIN.match(line)
        if match:
            current = canonicalize_name(match.group(1))
            pins[current] = (Version(match.group(2)), 0)
        elif current and line.strip().startswith("--hash=sha256:"):
            version, count = pins[current]
            pins[current] = (version, count + 1)
        elif not line.startswith(" "):
            current = None
    return pins


def requirements(extras: tuple[str, ...]) -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = list(project["dependencies"])
    for extra in extras:
        names += project["optional-dependencies"][extra]
    return [Requirement(name) for name in names]


def pinned_torch(path: Path) -> dict[str, Version]:
    return {
        canonicalize_name(r.name): Version(str(r.specifier).removeprefix("=="))
        for r in (Requirement(line) for line in path.read_text().split())
    }


@pytest.mark.parametrize(
    ("lock", "extras", "torch_file"),
    [
        ("dev.lock", ("dev",), "torch.txt"),
        ("vision.lock", ("dev", "vision"), "torch-vision.txt"),
    ],
)
def test_lock_pins_every_dependency_inside_its_range(
    lock: str, extras: tuple[str, ...], torch_file: str
) -> None:
    pins = read_lock(ROOT / "requirements" / lock)
    torch_pins = pinned_torch(ROOT / "requirements" / torch_file)
    assert not set(torch_pins) & set(pins), "torch is pinned by version in its own file, not in the lock"
    for requirement in requirements(extras):
        name = canonicalize_name(requirement.name)
        version = torch_pins[name] if name in torch_pins else pins[name][0]
        assert requirement.specifier.contains(version, prereleases=True), (
            f"{lock}: {name}=={version} is outside pyproject.toml's {requirement}"
        )
    unhashed = sorted(name for name, (_, hashes) in pins.items() if hashes == 0)
    assert not unhashed, f"{lock}: pinned without a hash: {unhashed}"
    assert {"setuptools", "wheel"} <= set(pins), "the editable install's build requirements are locked"


def test_read_lock_sees_pins_and_hashes(tmp_path: Path) -> None:
    lock = tmp_path / "x.lock"
    lock.write_text(
        "numpy==2.0.1 \\\n    --hash=sha256:aa \\\n    --hash=sha256:bb\n    # via x\nscipy==1.1\n"
    )
    assert read_lock(lock) == {"numpy": (Version("2.0.1"), 2), "scipy": (Version("1.1"), 0)}
