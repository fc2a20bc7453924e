"""Every script of pipelines/ has the same shape (read with ast, nothing imported): ``main(argv) -> int``
resolves a frozen config dataclass through relocalize.config, ``run(cfg) -> Path`` returns the output
folder, and the run record (config.toml, machine.json) is written by relocalize.provenance."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PIPELINES = Path(__file__).resolve().parents[1] / "pipelines"
SCRIPTS = sorted(PIPELINES.glob("*.py"))


def _function(tree: ast.Module, name: str) -> ast.FunctionDef | None:
    return next((n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name), None)


def _frozen_dataclasses(tree: ast.Module) -> set[str]:
    """Names of the module's classes decorated ``@dataclass(frozen=True)``."""
    out = set()
    for node in tree.body:
        if not isinstance(node, ast.ClassDef):
            continue
        for d in node.decorator_list:
            if (
                isinstance(d, ast.Call)
                and getattr(d.func, "id", getattr(d.func, "attr", None)) == "dataclass"
                and any(
                    k.arg == "frozen" and isinstance(k.value, ast.Constant) and k.value.value is True
                    for k in d.keywords
                )
            ):
                out.add(node.name)
    return out


def _imported_from(tree: ast.Module, module: str) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == module:
            names.update(a.name for a in node.names)
    return names


def _shape_problems(source: str) -> list[str]:
    tree = ast.parse(source)
    problems = []
    main = _function(tree, "main")
    if main is None:
        problems.append("no main(argv)")
    else:
        args = [a.arg for a in main.args.args]
        if args != ["argv"]:
            problems.append(f"main takes {args}, expected (argv)")
        if not (isinstance(main.returns, ast.Name) and main.returns.id == "int"):
            problems.append("main is not annotated -> int")
    run = _function(tree, "run")
    if run is None:
        problems.append("no run(cfg)")
    else:
        params = run.args.args
        if len(params) != 1 or run.args.kwonlyargs or run.args.vararg or run.args.kwarg:
            problems.append(f"run takes {[a.arg for a in params]}, expected one config")
        else:
            note = params[0].annotation
            name = note.id if isinstance(note, ast.Name) else None
            if name not in _frozen_dataclasses(tree):
                problems.append(f"run's parameter is {ast.unparse(note) if note else 'unannotated'}, "
                                "expected a frozen config dataclass of the script")  # fmt: skip
        if not (isinstance(run.returns, ast.Name) and run.returns.id == "Path"):
            problems.append("run is not annotated -> Path (the output folder)")
    if not _imported_from(tree, "relocalize.config") & {"resolve", "from_dict"}:
        problems.append("the config is not resolved by relocalize.config (resolve / from_dict)")
    if "write_run_record" not in _imported_from(tree, "relocalize.provenance"):
        problems.append("no run record (relocalize.provenance.write_run_record)")
    return problems


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_every_pipeline_has_the_same_shape(script: Path) -> None:
    problems = _shape_problems(script.read_text(encoding="utf-8"))
    assert not problems, f"{script.name}: " + "; ".join(problems)


def test_the_shape_check_can_fail() -> None:
    good = (
        "from dataclasses import dataclass\n"
        "from pathlib import Path\n"
        "from relocalize.config import resolve\n"
        "from relocalize.provenance import write_run_record\n"
        "@dataclass(frozen=True)\n"
        "class C:\n"
        "    out: str = 'x'\n"
        "def run(cfg: C) -> Path:\n"
        "    return Path(cfg.out)\n"
        "def main(argv: list[str] | None = None) -> int:\n"
        "    return 0\n"
    )
    assert _shape_problems(good) == []
    assert "run takes ['cfg', 'out'], expected one config" in _shape_problems(
        good.replace("def run(cfg: C)", "def run(cfg: C, out: Path)")
    )
    mutable = _shape_problems(good.replace("@dataclass(frozen=True)", "@dataclass"))
    assert any("frozen config dataclass" in p for p in mutable)
    assert "run is not annotated -> Path (the output folder)" in _shape_problems(
        good.replace("-> Path:", "-> str:")
    )
    assert any(
        "relocalize.config" in p for p in _shape_problems(good.replace("import resolve", "import to_dict"))
    )
    assert "no main(argv)" in _shape_problems(good.replace("def main", "def start"))
