"""Structure checks on a package's source, read with ``ast`` (nothing is imported).

Each check takes the path of a package folder (``relocalize/backend``, or ``relocalize`` itself) and looks
at every module beneath it; names are resolved against the top-level package the folder belongs to (the
outermost folder with an ``__init__.py``). Imports count wherever they are, function-local ones included.

- :func:`long_modules`: modules over a line limit;
- :func:`private_name_uses`: a private name (``_x``, not a dunder) imported from another module of the
  top-level package (``from relocalize.backend.smoother import _x``) or accessed on one of its modules or
  on an object imported from one (``smoother._x``, ``Backend._x``);
- :func:`import_cycles`: cycles in the import graph among the folder's modules. ``from p import name``
  counts as an import of the submodule ``p.name`` when there is one, else of ``p`` (its ``__init__``); the
  implicit import of a submodule's parent packages is not counted (every submodule has it);
- :func:`function_local_imports`: imports inside a function or class body, but for the packages allowed
  there (optional or slow dependencies loaded only when used).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Module:
    """One module: its dotted name, its file, and whether it is a package's ``__init__``."""

    name: str
    path: Path
    is_package: bool


def top_package(package: Path) -> Path:
    """The outermost folder above (or at) ``package`` that is a package."""
    top = package.resolve()
    if not (top / "__init__.py").is_file():
        raise ValueError(f"{package} is not a package (no __init__.py)")
    while (top.parent / "__init__.py").is_file():
        top = top.parent
    return top


def modules(package: Path) -> dict[str, Module]:
    """Every module under ``package`` by dotted name (``relocalize.backend.smoother``)."""
    package = package.resolve()
    root = top_package(package).parent
    out: dict[str, Module] = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        name = ".".join(parts)
        out[name] = Module(name, path, is_package)
    return out


def long_modules(package: Path, limit: int) -> list[str]:
    """``"name: N lines"`` for each module over ``limit`` lines."""
    out = []
    for m in modules(package).values():
        n = len(m.path.read_text(encoding="utf-8").splitlines())
        if n > limit:
            out.append(f"{m.name}: {n} lines (limit {limit})")
    return out


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _absolute(module: Module, node: ast.ImportFrom) -> str:
    """The absolute module an ``ImportFrom`` names (relative imports resolved)."""
    if node.level == 0:
        return node.module or ""
    base = module.name.split(".")
    if not module.is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _known(top: str, all_modules: dict[str, Module]) -> set[str]:
    return {name for name in all_modules if name == top or name.startswith(top + ".")}


@dataclass(frozen=True)
class Import:
    """One import of a module of the top-level package.

    Attributes:
        module: the module imported (a name that is itself a submodule counts as that submodule).
        name: the name imported from it (``from module import name``), or None for the module itself.
        local: the name it binds in the importing module.
        bound: what ``local`` refers to: a module's dotted name, or ``module:name`` for an object.
        line: where.
    """

    module: str
    name: str | None
    local: str
    bound: str
    line: int


def imports(module: Module, known: set[str]) -> list[Import]:
    """Every import in ``module`` (function-local ones included) of a module in ``known``."""
    tree = ast.parse(module.path.read_text(encoding="utf-8"))
    out: list[Import] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known:
                    # ``import a.b.c`` binds ``a``; ``import a.b.c as n`` binds n to a.b.c.
                    local = a.asname or a.name.split(".")[0]
                    bound = a.name if a.asname else local
                    out.append(Import(a.name, None, local, bound, node.lineno))
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(module, node)
            if source not in known:
                continue
            for a in node.names:
                local = a.asname or a.name
                sub = f"{source}.{a.name}"
                if sub in known:
                    out.append(Import(sub, None, local, sub, node.lineno))
                else:
                    out.append(Import(source, a.name, local, f"{source}:{a.name}", node.lineno))
    return out


def _dotted(node: ast.expr) -> list[str] | None:
    """``a.b.c`` as ["a", "b", "c"]; None for anything else."""
    if isinstance(node, ast.Name):
        return [node.id]
    if isinstance(node, ast.Attribute):
        head = _dotted(node.value)
        return None if head is None else [*head, node.attr]
    return None


def private_name_uses(package: Path) -> list[str]:
    """``"module:line: what"`` for each private name imported from, or accessed on, another module of the
    top-level package (or on an object imported from one)."""
    top = top_package(package)
    all_modules = modules(top)
    known = _known(top.name, all_modules)
    out = []
    for module in modules(package).values():
        bound: dict[str, str] = {}  # local name → a module's dotted name, or module:object
        for imp in imports(module, known):
            private = _is_private(imp.name or imp.module.rsplit(".", 1)[-1])
            if private and imp.module != module.name:
                out.append(f"{module.name}:{imp.line}: imports {imp.name or imp.module} from {imp.module}")
            bound[imp.local] = imp.bound
        tree = ast.parse(module.path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and _is_private(node.attr)):
                continue
            chain = _dotted(node.value)
            if chain is None or chain[0] not in bound:
                continue
            target = ".".join([bound[chain[0]], *chain[1:]])
            if target.split(":")[0] != module.name:
                out.append(f"{module.name}:{node.lineno}: accesses {target}.{node.attr}")
    return sorted(out)


def import_graph(package: Path) -> dict[str, set[str]]:
    """Module → the modules under ``package`` it imports (function-local imports included)."""
    top = top_package(package)
    known = _known(top.name, modules(top))
    mine = modules(package)
    graph: dict[str, set[str]] = {name: set() for name in mine}
    for module in mine.values():
        for imp in imports(module, known):
            if imp.module in mine and imp.module != module.name:
                graph[module.name].add(imp.module)
    return graph


def import_cycles(package: Path) -> list[list[str]]:
    """Every strongly connected group of two or more modules under ``package`` (each an import circle),
    sorted; empty when the import graph is acyclic."""
    graph = import_graph(package)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def function_local_imports(package: Path, allowed: set[str]) -> list[str]:
    """``"module:line: name"`` for each import inside a function or class body under ``package`` whose top
    package is not in ``allowed``; ``importlib.import_module`` calls are not looked at."""
    out = []
    for module in modules(package).values():
        tree = ast.parse(module.path.read_text(encoding="utf-8"))
        for scope in ast.walk(tree):
            if not isinstance(scope, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                continue
            for node in ast.walk(scope):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    names = ["." * node.level + (node.module or "")]
                else:
                    continue
                out.extend(
                    f"{module.name}:{node.lineno}: {n}" for n in names if n.split(".")[0] not in allowed
                )
    return sorted(set(out))
