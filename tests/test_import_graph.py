"""rlfj's import graph, read from the source with :mod:`ast` (nothing of rlfj is imported).

The rules (issue 31, "a layout by stage"):

1. **No import cycles among rlfj's modules.** An edge A -> B is any import of B in A: at module
   level, under ``if TYPE_CHECKING:`` (an annotation's dependency is a dependency all the same),
   and inside functions and methods (an import moved into a function to dodge a cycle is still a
   cycle). The one exception is an import inside a module's PEP 562 ``__getattr__``: that is
   deliberately lazy (``rlfj/__init__.py`` gives ``rlfj.run_scenario`` that way, so that
   ``import rlfj`` imports no dartpy) and is no edge. ``from P import n`` is an edge to the
   module ``P.n`` when that is a module, else to ``P``; relative imports are resolved. The
   implicit import of a module's parent packages is no edge (Python runs a package's
   ``__init__`` before its submodules whoever imports them). A cycle found is reported as its
   path, with the file and line of each import.
2. **Only modules under rlfj/model/ import dartpy**, anywhere in the file (in functions too; a
   literal ``importlib.import_module("dartpy")`` counts).
3. **No module imports another module's private names** (``_name``; dunders such as
   ``__version__`` are not private): neither ``from rlfj.x import _name`` nor ``m._name`` where
   ``m`` was bound by an import to an rlfj module. A private package (``rlfj._accel``) is a
   module, not a name: importing its modules is allowed.
4. **At most 8 modules at the package root** (``rlfj/*.py``, ``__init__.py`` included).

Each checker is also run on a small package written to a temporary folder, with a cycle, a
dartpy import and a private import planted, so that a checker that found nothing would fail.
"""

from __future__ import annotations

import ast
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import pytest

RLFJ = Path(__file__).resolve().parents[1] / "rlfj"

#: import cycles tolerated for now: none (the test fails on an entry that is no longer a cycle)
ALLOWED_CYCLES: frozenset[frozenset[str]] = frozenset()

#: modules at the package root, at most (``__init__.py`` included)
MAX_ROOT_MODULES = 8

#: the only stage that may import dartpy
DART_STAGE = "model"


@dataclass(frozen=True)
class Edge:
    target: str
    line: int


@dataclass(frozen=True)
class Package:
    """The modules of a package under ``root``: dotted name -> file."""

    root: Path
    files: dict[str, Path]

    @classmethod
    def read(cls, root: Path) -> Package:
        files = {}
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(root.parent).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
        return cls(root, files)

    @property
    def name(self) -> str:
        return self.root.name

    def is_package(self, module: str) -> bool:
        return self.files[module].name == "__init__.py"

    def tree(self, module: str) -> ast.Module:
        path = self.files[module]
        return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))

    def where(self, module: str, line: int) -> str:
        return f"{self.files[module].relative_to(self.root.parent)}:{line}"


def _imports(tree: ast.Module) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement of a module, with whether it lies in a module-level
    ``__getattr__`` (PEP 562: deliberately lazy)."""
    out: list[tuple[ast.Import | ast.ImportFrom, bool]] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                out.append((child, lazy))
            else:
                visit(child, lazy)

    for top in tree.body:
        lazy = (
            isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef)) and top.name == "__getattr__"
        )
        if isinstance(top, (ast.Import, ast.ImportFrom)):
            out.append((top, False))
        else:
            visit(top, lazy)
    return out


def _absolute(pkg: Package, module: str, node: ast.ImportFrom) -> str:
    """The module ``from ... import`` names, relative imports resolved."""
    if not node.level:
        return node.module or ""
    base = module if pkg.is_package(module) else module.rpartition(".")[0]
    for _ in range(node.level - 1):
        base = base.rpartition(".")[0]
    return f"{base}.{node.module}" if node.module else base


def _targets(pkg: Package, module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    """The package's modules an import statement imports."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name in pkg.files]
    source = _absolute(pkg, module, node)
    if source not in pkg.files:
        return []
    subs = [f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in pkg.files]
    names = [a for a in node.names if f"{source}.{a.name}" not in pkg.files]
    return subs + ([source] if names else [])


def import_graph(pkg: Package) -> dict[str, dict[str, Edge]]:
    """module -> {imported module: its first import}, by rule 1 of the module's docstring."""
    graph: dict[str, dict[str, Edge]] = {m: {} for m in pkg.files}
    for module in pkg.files:
        for node, lazy in _imports(pkg.tree(module)):
            if lazy:
                continue
            for target in _targets(pkg, module, node):
                if target != module:
                    graph[module].setdefault(target, Edge(target, node.lineno))
    return graph


def strongly_connected(graph: dict[str, dict[str, Edge]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, successors = work[-1]
            for w in successors:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.add(w)
                        if w == v:
                            break
                    if len(component) > 1:
                        found.append(frozenset(component))
    return found


def cycle_path(pkg: Package, graph: dict[str, dict[str, Edge]], component: frozenset[str]) -> str:
    """One shortest cycle through a component, as ``a -> b (file:line) -> ... -> a``."""
    start = min(component)
    parent: dict[str, str] = {}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in graph[v]:
            if w not in component:
                continue
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                path.reverse()
                hops = zip(path, [*path[1:], start], strict=True)
                return "; ".join(f"{a} -> {b} ({pkg.where(a, graph[a][b].line)})" for a, b in hops)
            if w not in parent:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f"no cycle through {start} in {sorted(component)}")


def dartpy_imports(pkg: Package) -> list[str]:
    """``file:line`` of every import of dartpy outside the package's model stage."""
    out = []
    allowed = f"{pkg.name}.{DART_STAGE}"
    for module in pkg.files:
        if module == allowed or module.startswith(allowed + "."):
            continue
        for node in ast.walk(pkg.tree(module)):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            elif (
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", getattr(node.func, "id", ""))
                in ("import_module", "__import__")
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
            ):
                names = [node.args[0].value]
            if any(n == "dartpy" or n.startswith("dartpy.") for n in names):
                out.append(pkg.where(module, node.lineno))
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_imports(pkg: Package) -> list[str]:
    """``file:line: module.name`` of every private name of one module that another imports."""
    out = []
    for module in pkg.files:
        tree = pkg.tree(module)
        bound: dict[str, str] = {}  # a name an import bound -> the module it names
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in pkg.files:
                        bound[a.asname or a.name.partition(".")[0]] = (
                            a.name if a.asname else a.name.partition(".")[0]
                        )
            elif isinstance(node, ast.ImportFrom):
                source = _absolute(pkg, module, node)
                if source not in pkg.files:
                    continue
                for a in node.names:
                    full = f"{source}.{a.name}"
                    if full in pkg.files:
                        bound[a.asname or a.name] = full
                    elif _private(a.name) and source != module:
                        out.append(f"{pkg.where(module, node.lineno)}: {source}.{a.name}")
        for node in ast.walk(tree):
            if not isinstance(node, ast.Attribute):
                continue
            chain = [node.attr]
            value = node.value
            while isinstance(value, ast.Attribute):
                chain.append(value.attr)
                value = value.value
            if not isinstance(value, ast.Name) or value.id not in bound:
                continue
            dotted = bound[value.id]
            chain.reverse()
            for part in chain:  # down the modules, to the first name that is not one
                if f"{dotted}.{part}" in pkg.files:
                    dotted = f"{dotted}.{part}"
                    continue
                if _private(part) and dotted != module:
                    out.append(f"{pkg.where(module, node.lineno)}: {dotted}.{part}")
                break
    return sorted(set(out))


def root_modules(pkg: Package) -> list[str]:
    return sorted(p.name for p in pkg.root.glob("*.py"))


# -- rlfj ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rlfj() -> Package:
    pkg = Package.read(RLFJ)
    assert len(pkg.files) > 50, "rlfj's modules were not found"  # the layout moved?
    return pkg


def test_rlfj_has_no_import_cycles_but_the_two_that_go_away(rlfj: Package):
    graph = import_graph(rlfj)
    # the graph is rlfj's: the runner's line (load -> build -> run -> conclude -> write)
    assert {"rlfj.model.build", "rlfj.verdicts.summary", "rlfj.scenario.load"} <= set(
        graph["rlfj.runner"]
    )
    found = strongly_connected(graph)
    new = [cycle_path(rlfj, graph, c) for c in found if c not in ALLOWED_CYCLES]
    assert not new, "import cycles:\n" + "\n".join(new)
    gone = [sorted(c) for c in ALLOWED_CYCLES if c not in found]
    assert not gone, f"no longer cycles: remove them from ALLOWED_CYCLES: {gone}"


def test_only_the_model_stage_imports_dartpy(rlfj: Package):
    assert dartpy_imports(rlfj) == []


def test_no_module_imports_another_modules_private_names(rlfj: Package):
    assert private_imports(rlfj) == []


def test_the_package_root_holds_few_modules(rlfj: Package):
    modules = root_modules(rlfj)
    assert "__init__.py" in modules
    assert len(modules) <= MAX_ROOT_MODULES, modules


# -- the checkers find what is planted -------------------------------------------------------

PLANTED = {
    "__init__.py": "def __getattr__(name):\n    from pk import run\n    return run.go\n",
    "run.py": "from pk import __version__\nfrom pk.model import build\n",
    "model/__init__.py": "",
    "model/build.py": (
        "import dartpy\nfrom pk.stage import helper\n\n\ndef f():\n"
        "    from pk.model import build as me\n    return me\n"
    ),
    "stage/__init__.py": "",
    "stage/helper.py": (
        "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from pk.stage import other\n"
    ),
    "stage/other.py": (
        "import importlib\nimport pk.stage.helper as h\n\n\ndef f():\n"
        "    from ..model.build import _secret\n    from pk.stage.helper import _x, __doc__\n"
        "    importlib.import_module('dartpy')\n    return h._hidden, h.public\n"
    ),
}


@pytest.fixture
def planted(tmp_path: Path) -> Package:
    for rel, text in PLANTED.items():
        path = tmp_path / "pk" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return Package.read(tmp_path / "pk")


def test_a_cycle_through_type_checking_and_a_function_is_found_and_its_path_named(planted):
    graph = import_graph(planted)
    # __getattr__'s import is lazy: pk -> pk.run is no edge, so pk <-> pk.run is no cycle
    assert "pk.run" not in graph["pk"]
    assert graph["pk.run"]["pk.model.build"].line == 2
    assert strongly_connected(graph) == [
        frozenset({"pk.model.build", "pk.stage.helper", "pk.stage.other"})
    ]
    path = cycle_path(planted, graph, strongly_connected(graph)[0])
    assert path == (
        "pk.model.build -> pk.stage.helper (pk/model/build.py:2); "
        "pk.stage.helper -> pk.stage.other (pk/stage/helper.py:4); "
        "pk.stage.other -> pk.model.build (pk/stage/other.py:6)"
    )


def test_dartpy_outside_the_model_stage_is_found(planted):
    assert dartpy_imports(planted) == ["pk/stage/other.py:8"]


def test_private_names_of_another_module_are_found(planted):
    assert private_imports(planted) == [
        "pk/stage/other.py:6: pk.model.build._secret",
        "pk/stage/other.py:7: pk.stage.helper._x",
        "pk/stage/other.py:9: pk.stage.helper._hidden",
    ]


def test_the_root_count_sees_every_module(planted):
    assert root_modules(planted) == ["__init__.py", "run.py"]
