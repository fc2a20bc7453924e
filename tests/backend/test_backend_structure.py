"""The back end's structure: no module over 700 lines, no private name across modules, no import circle
(function-local imports count). The checkers (tests/structure.py) are tested on a small package first."""

from __future__ import annotations

from pathlib import Path

from tests.structure import import_cycles, long_modules, private_name_uses

BACKEND = Path(__file__).resolve().parents[2] / "relocalize" / "backend"
MAX_LINES = 700


def _package(root: Path, files: dict[str, str]) -> Path:
    pkg = root / "pkg"
    for name, text in {"__init__.py": "", "sub/__init__.py": "", **files}.items():
        path = pkg / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return pkg


def test_the_checkers_find_what_they_look_for(tmp_path: Path) -> None:
    pkg = _package(
        tmp_path,
        {
            "a.py": "import pkg.b\n_hidden = 1\nclass Thing:\n    _slot = 2\n",
            # b imports a only inside a function: still a circle.
            "b.py": "def f():\n    from pkg import a\n    return a\n",
            "c.py": "from pkg.a import _hidden\n",
            "d.py": "import pkg.a as m\nx = m._hidden\n",
            "e.py": "from pkg.a import Thing\ny = Thing._slot\n",
            "sub/f.py": "from .. import a\nz = a.Thing._slot\n" + "w = 0\n" * 10,
        },
    )
    assert import_cycles(pkg) == [["pkg.a", "pkg.b"]]
    assert private_name_uses(pkg) == [
        "pkg.c:1: imports _hidden from pkg.a",
        "pkg.d:2: accesses pkg.a._hidden",
        "pkg.e:2: accesses pkg.a:Thing._slot",
        "pkg.sub.f:2: accesses pkg.a.Thing._slot",
    ]
    assert long_modules(pkg, 10) == ["pkg.sub.f: 12 lines (limit 10)"]
    assert import_cycles(pkg / "sub") == []  # only the folder's own modules are in its graph


def test_the_checkers_leave_legitimate_code_alone(tmp_path: Path) -> None:
    pkg = _package(
        tmp_path,
        {
            "a.py": "__all__ = ['A']\n_C = 1\nclass A:\n    def __init__(self):\n        self._x = _C\n",
            "b.py": "import pkg.a\nfrom pkg import a\nfrom pkg.a import A\nv = a.__all__, A.__init__\n",
            "c.py": "import os\nx = os._exit\nfrom collections import _sys\n",  # outside the package
        },
    )
    assert import_cycles(pkg) == []
    assert private_name_uses(pkg) == []
    assert long_modules(pkg, 10) == []


def test_no_backend_module_is_over_the_line_limit() -> None:
    assert long_modules(BACKEND, MAX_LINES) == []


def test_no_private_name_crosses_a_backend_module_boundary() -> None:
    assert private_name_uses(BACKEND) == []


def test_the_backend_has_no_import_circle() -> None:
    assert import_cycles(BACKEND) == []
