"""The experiments package's structure: no module over 700 lines, no private name across modules, no
import circle (function-local imports count): Ray is imported only by ray_executor, which the
executor factory in runner imports, never executors."""

from __future__ import annotations

from pathlib import Path

try:
    from structure import import_cycles, import_graph, long_modules, private_name_uses
except ImportError:  # tests imported as a package
    from tests.structure import import_cycles, import_graph, long_modules, private_name_uses

EXPERIMENTS = Path(__file__).resolve().parents[2] / "relocalize" / "experiments"
MAX_LINES = 700


def test_no_experiments_module_is_over_the_line_limit() -> None:
    assert long_modules(EXPERIMENTS, MAX_LINES) == []


def test_no_private_name_crosses_an_experiments_module_boundary() -> None:
    assert private_name_uses(EXPERIMENTS) == []


def test_the_experiments_have_no_import_circle() -> None:
    assert import_cycles(EXPERIMENTS) == []


def test_the_executors_import_neither_ray_nor_the_studies() -> None:
    graph = import_graph(EXPERIMENTS)
    below = {"relocalize.experiments.executors", "relocalize.experiments.threads"}
    assert graph["relocalize.experiments.executors"] <= {"relocalize.experiments.threads"}
    assert graph["relocalize.experiments.ray_executor"] <= below
    text = (EXPERIMENTS / "executors.py").read_text(encoding="utf-8")
    assert "import ray" not in text and "ray_executor import" not in text
