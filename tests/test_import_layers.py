"""The import direction of docs/architecture.md, and heavy dependencies kept in their one module."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "relocalize"

# Layer of each top-level part of the package; a module may import only its own layer or lower ones.
LAYERS: dict[str, int] = {
    "errors": 0,
    "geometry": 1,
    "types": 1,
    "config": 1,
    "progress": 1,
    "stats": 1,
    "io": 2,
    "synth": 2,
    "odometry": 2,
    "evaluation": 2,
    "describe": 2,
    "provenance": 2,
    "regressor": 3,
    "backend": 3,
    "replay": 4,
    "experiments": 4,
    "plots": 5,
    "report": 5,
    "compare": 5,
    "cli": 6,
}
# Pairs in the same layer that must not know each other.
FORBIDDEN = {("regressor", "backend"), ("backend", "regressor")}
# Heavy dependencies and the only parts allowed to import them.
HEAVY = {
    "torch": {"regressor"},
    "torchvision": {"regressor"},
    "gpytorch": {"regressor"},
    "gtsam": {"backend"},
    "matplotlib": {"plots"},
    "ray": {"experiments"},
}


def _part(module_path: Path) -> str:
    rel = module_path.relative_to(PACKAGE)
    return rel.parts[0].removesuffix(".py")


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
    return out


def _modules() -> list[Path]:
    return [p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE]


def test_every_part_has_a_layer() -> None:
    parts = {_part(p) for p in _modules()}
    assert parts <= set(LAYERS), f"parts without a layer: {parts - set(LAYERS)}"


def test_imports_point_down() -> None:
    violations = []
    for path in _modules():
        here = _part(path)
        for name in _imports(path):
            if not name.startswith("relocalize."):
                continue
            there = name.split(".")[1]
            if there not in LAYERS:
                continue
            if LAYERS[there] > LAYERS[here] or (here, there) in FORBIDDEN:
                violations.append(f"{path.relative_to(PACKAGE)} imports {name}")
    assert not violations, "\n".join(violations)


def test_heavy_dependencies_stay_in_their_room() -> None:
    violations = []
    for path in _modules():
        here = _part(path)
        for name in _imports(path):
            root = name.split(".")[0]
            if root in HEAVY and here not in HEAVY[root]:
                violations.append(f"{path.relative_to(PACKAGE)} imports {name}")
    assert not violations, "\n".join(violations)


def test_importing_the_package_has_no_side_effects(tmp_path: Path) -> None:
    import logging
    import os
    import subprocess
    import sys

    code = (
        "import logging, relocalize, relocalize.geometry, relocalize.types, relocalize.config;"
        "assert not logging.getLogger().handlers, 'root logger configured on import'"
    )
    before = set(os.listdir(tmp_path))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp_path)
    assert set(os.listdir(tmp_path)) == before
    assert logging.getLogger("relocalize").level == logging.NOTSET


PIPELINES = PACKAGE.parent / "pipelines"


def _pipeline_scripts() -> list[Path]:
    return sorted(PIPELINES.glob("*.py"))


def test_pipelines_import_the_library_but_not_the_cli_or_each_other() -> None:
    """A pipeline is a chain of library calls: any layer of relocalize but the CLI, no other script
    (STYLE.md rule 1), whether imported at the top or inside a function."""
    scripts = {p.stem for p in _pipeline_scripts()}
    violations = []
    for path in _pipeline_scripts():
        for name in _imports(path):
            root = name.split(".")[0]
            if name == "relocalize.cli" or name.startswith("relocalize.cli."):
                violations.append(f"{path.name} imports {name}")
            elif root in scripts or root == "pipelines":
                violations.append(f"{path.name} imports the pipeline {name}")
    assert not violations, "\n".join(violations)
