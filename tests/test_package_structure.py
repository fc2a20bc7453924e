"""The whole package's structure (tests/structure.py's checkers, reading the source with ``ast``): no module
of relocalize/ over 700 lines, no private name imported from or accessed on another module, no import
circle, function-local imports counted."""

from __future__ import annotations

from pathlib import Path

from tests.structure import import_cycles, long_modules, private_name_uses

PACKAGE = Path(__file__).resolve().parents[1] / "relocalize"
MAX_LINES = 700


def test_no_module_is_over_the_line_limit() -> None:
    assert long_modules(PACKAGE, MAX_LINES) == []


def test_no_private_name_crosses_a_module_boundary() -> None:
    assert private_name_uses(PACKAGE) == []


def test_the_package_has_no_import_circle() -> None:
    assert import_cycles(PACKAGE) == []


def test_the_checks_see_what_they_forbid(tmp_path: Path) -> None:
    # A package with each fault: a circle closed only by a function-local import, a private name
    # imported and one accessed across modules, and a module one line over the limit.
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    for init in (pkg / "__init__.py", pkg / "sub" / "__init__.py"):
        init.write_text("", encoding="utf-8")
    (pkg / "a.py").write_text("from pkg.sub import b\n\n_x = 1\n", encoding="utf-8")
    (pkg / "sub" / "b.py").write_text("def f():\n    from pkg import a\n    return a._x\n", encoding="utf-8")
    (pkg / "sub" / "c.py").write_text("from pkg.a import _x\n" + "y = 1\n" * MAX_LINES, encoding="utf-8")
    assert import_cycles(pkg) == [["pkg.a", "pkg.sub.b"]]
    assert private_name_uses(pkg) == [
        "pkg.sub.b:3: accesses pkg.a._x",
        "pkg.sub.c:1: imports _x from pkg.a",
    ]
    assert long_modules(pkg, MAX_LINES) == [f"pkg.sub.c: {MAX_LINES + 1} lines (limit {MAX_LINES})"]
