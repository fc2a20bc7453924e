"""The regressor's structure: no module over 700 lines, no private name across modules, no import circle
(function-local imports count; tests/structure.py's checkers), and its layers — networks, checkpoints,
prediction, workflows — imported one way, every import of the project at a module's top."""

from __future__ import annotations

from pathlib import Path

from tests.structure import (
    function_local_imports,
    import_cycles,
    import_graph,
    long_modules,
    modules,
    private_name_uses,
)

REGRESSOR = Path(__file__).resolve().parents[2] / "relocalize" / "regressor"
MAX_LINES = 700

# Layer of each module (docs/regressor.md, "Modules"); a module imports only its own layer or lower ones.
LAYERS: dict[str, int] = {
    # networks, their parts and the numerics they need
    "relocalize.regressor": 0,
    "relocalize.regressor.config": 0,
    "relocalize.regressor.device": 0,
    "relocalize.regressor.calibrate": 0,
    "relocalize.regressor.preprocess": 0,
    "relocalize.regressor.datasets": 0,
    "relocalize.regressor.backbones": 0,
    "relocalize.regressor.heads": 0,
    "relocalize.regressor.losses": 0,
    "relocalize.regressor.ensemble": 0,
    # reading and writing checkpoints
    "relocalize.regressor.checkpoint": 1,
    # prediction
    "relocalize.regressor.predict": 2,
    # workflows
    "relocalize.regressor.evaluate": 3,
    "relocalize.regressor.calibrate_model": 3,
    "relocalize.regressor.train": 3,
    "relocalize.regressor.ensemble_build": 3,
}
# Imported inside functions on purpose: optional dependencies a model may not need.
LAZY_OK = {"torchvision", "gpytorch"}


def test_function_local_imports_are_found(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("", encoding="utf-8")
    (pkg / "a.py").write_text(
        "import os\n"
        "def f():\n    import json\n    from . import b\n    import gpytorch\n"
        "class C:\n    def g(self):\n        from pkg.b import x\n",
        encoding="utf-8",
    )
    (pkg / "b.py").write_text("x = 1\n", encoding="utf-8")
    assert function_local_imports(pkg, {"gpytorch"}) == ["pkg.a:3: json", "pkg.a:4: .", "pkg.a:8: pkg.b"]


def test_no_regressor_module_is_over_the_line_limit() -> None:
    assert long_modules(REGRESSOR, MAX_LINES) == []


def test_no_private_name_crosses_a_regressor_module_boundary() -> None:
    assert private_name_uses(REGRESSOR) == []


def test_the_regressor_has_no_import_circle() -> None:
    assert import_cycles(REGRESSOR) == []


def test_regressor_imports_are_at_module_top() -> None:
    assert function_local_imports(REGRESSOR, LAZY_OK) == []


def test_every_regressor_module_has_a_layer() -> None:
    assert set(modules(REGRESSOR)) == set(LAYERS)


def test_regressor_imports_point_down_its_layers() -> None:
    upward = [
        f"{module} (layer {LAYERS[module]}) imports {target} (layer {LAYERS[target]})"
        for module, targets in import_graph(REGRESSOR).items()
        for target in sorted(targets)
        if LAYERS[target] > LAYERS[module]
    ]
    assert upward == []


def test_the_networks_know_nothing_of_checkpoints_or_prediction() -> None:
    # The circle this layering broke: checkpoint → ensemble → (checkpoint, predict) → checkpoint.
    graph = import_graph(REGRESSOR)
    assert graph["relocalize.regressor.ensemble"] == {
        "relocalize.regressor.config",
        "relocalize.regressor.heads",
    }
    assert "relocalize.regressor.calibrate_model" not in graph["relocalize.regressor.predict"]
