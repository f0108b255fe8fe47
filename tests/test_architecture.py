"""The package's shape, checked: imports point down, no import cycle, no long units.

The layers of vmj (``docs/architecture.md``), lowest first, and what each may import
besides itself:

=============  =====================================================================
foundation     ``vmj/__init__.py``, ``errors.py``, ``params.py``, ``_types.py``: nothing
sim            foundation
estimation     foundation (``sim`` and ``estimation`` are peers: neither imports the other)
data           foundation, sim
servo          foundation, sim, data, estimation
report         foundation, sim, data, estimation
study          foundation, sim, data, estimation, servo, report
cli            everything (``vmj/__main__.py``, which starts the CLI, belongs here)
=============  =====================================================================

Every module of the package is parsed with :mod:`ast`; every ``import vmj.x`` and
``from vmj.x import y`` (relative imports too, and ``importlib.import_module("vmj.x")``
with a literal name), at module level, in class bodies and inside functions and
methods, must point into the module's own layer or one the table allows.

Exempt, and only these: the imports inside ``vmj/__init__.py``'s module-level
``__getattr__`` (the package top exposes lower names such as
``vmj.LocalJacobianEstimator`` lazily, on first access) and inside
``vmj/__init__.py``'s ``if TYPE_CHECKING:`` blocks (they never run). Anywhere else an
``if TYPE_CHECKING:`` import is still a dependency and must follow the table.

The import-time graph (imports outside functions, ``if TYPE_CHECKING:`` blocks aside)
must have no cycle. Finally no function or method in ``vmj/`` may be longer than
100 lines (its signature as one line, then its body: a command's many options are
declarations, not logic) and no module longer than 450 lines.

The checkers are plain functions; the ``test_checker_*`` tests feed them synthetic bad
input and expect them to complain, so the guard itself can fail.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "vmj"

MAX_FUNCTION_LINES = 100
MAX_MODULE_LINES = 450

FOUNDATION = frozenset(
    {"vmj", "vmj.errors", "vmj.params", "vmj._types", "vmj._extras", "vmj.plugins"}
)

#: layer -> the layers it may import (itself included)
ALLOWED: dict[str, frozenset[str]] = {
    "foundation": frozenset({"foundation"}),
    "sim": frozenset({"foundation", "sim"}),
    "estimation": frozenset({"foundation", "estimation"}),
    "data": frozenset({"foundation", "sim", "data"}),
    "servo": frozenset({"foundation", "sim", "data", "estimation", "servo"}),
    "report": frozenset({"foundation", "sim", "data", "estimation", "report"}),
    "study": frozenset({"foundation", "sim", "data", "estimation", "servo", "report", "study"}),
    "cli": frozenset(
        {"foundation", "sim", "data", "estimation", "servo", "report", "study", "cli"}
    ),
}


@dataclass(frozen=True)
class Import:
    """One import of a vmj module by a vmj module."""

    source: str  # the importing module, dotted (``vmj.sim.babble``)
    target: str  # the imported module, dotted (``vmj.sim.scene``)
    line: int
    runtime: bool  # runs when ``source`` is imported (not in a function or TYPE_CHECKING)
    exempt: bool  # a lazy export of the package top (``vmj/__init__.py``)


# -- reading the package ---------------------------------------------------------------


def module_name(path: Path, root: Path = PACKAGE) -> str:
    """``vmj/sim/scene.py`` -> ``vmj.sim.scene``; ``vmj/sim/__init__.py`` -> ``vmj.sim``."""
    parts = [root.name, *path.relative_to(root).with_suffix("").parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_sources(root: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package by its dotted name."""
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"


def _in_vmj(name: str) -> bool:
    return name == "vmj" or name.startswith("vmj.")


class _Collector(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool, known: frozenset[str]) -> None:
        self.module = module
        self.package = module if is_package else module.rpartition(".")[0]
        self.known = known
        self.functions = 0  # depth of enclosing functions
        self.type_checking = 0  # depth of enclosing ``if TYPE_CHECKING:``
        self.lazy = 0  # inside the package top's ``__getattr__``
        self.found: list[Import] = []

    def _add(self, target: str, line: int) -> None:
        if not _in_vmj(target):
            return
        exempt = self.module == "vmj" and (self.lazy > 0 or self.type_checking > 0)
        runtime = self.functions == 0 and self.type_checking == 0
        self.found.append(Import(self.module, target, line, runtime, exempt))

    def _resolve(self, module: str | None, level: int) -> str:
        if level == 0:
            return module or ""
        base = self.package.split(".")
        base = base[: len(base) - (level - 1)]
        return ".".join([*base, module] if module else base)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = self._resolve(node.module, node.level)
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            self._add(sub if sub in self.known else base, node.lineno)

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
        if name == "import_module" and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                self._add(arg.value, node.lineno)
        self.generic_visit(node)

    def _visit_function(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        lazy = self.module == "vmj" and self.functions == 0 and node.name == "__getattr__"
        self.functions += 1
        self.lazy += lazy
        self.generic_visit(node)
        self.lazy -= lazy
        self.functions -= 1

    visit_FunctionDef = _visit_function
    visit_AsyncFunctionDef = _visit_function

    def visit_If(self, node: ast.If) -> None:
        if not _is_type_checking(node.test):
            self.generic_visit(node)
            return
        self.visit(node.test)
        self.type_checking += 1
        for stmt in node.body:
            self.visit(stmt)
        self.type_checking -= 1
        for stmt in node.orelse:
            self.visit(stmt)


@functools.cache
def _parse(source: str) -> ast.Module:
    """The syntax tree of ``source``, parsed once a process (the walks only read it)."""
    return ast.parse(source)


def collect_imports(
    module: str, source: str, is_package: bool, known: Iterable[str]
) -> list[Import]:
    """The vmj imports in ``source`` (the text of ``module``), in order."""
    collector = _Collector(module, is_package, frozenset(known))
    collector.visit(_parse(source))
    return collector.found


def package_imports(root: Path = PACKAGE) -> list[Import]:
    """Every vmj import of every module of the package."""
    sources = package_sources(root)
    found: list[Import] = []
    for name, path in sources.items():
        text = path.read_text(encoding="utf-8")
        found += collect_imports(name, text, path.name == "__init__.py", sources)
    return found


# -- the checkers ----------------------------------------------------------------------


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name, ``None`` for a module in no layer."""
    if module in FOUNDATION:
        return "foundation"
    if module == "vmj.__main__":
        return "cli"
    parts = module.split(".")
    if len(parts) >= 2 and parts[0] == "vmj" and parts[1] in ALLOWED:
        return parts[1]
    return None


def unplaced_modules(modules: Iterable[str]) -> list[str]:
    """Modules that belong to no layer of the table."""
    return sorted(m for m in modules if layer_of(m) is None)


def layer_violations(imports: Iterable[Import]) -> list[str]:
    """One line per import that points up or sideways (or out of every layer)."""
    out = []
    for imp in imports:
        if imp.exempt:
            continue
        src, dst = layer_of(imp.source), layer_of(imp.target)
        if src is None or dst is None:
            out.append(f"{imp.source}:{imp.line} imports {imp.target}: a module in no layer")
        elif dst not in ALLOWED[src]:
            may = ", ".join(sorted(ALLOWED[src]))
            out.append(
                f"{imp.source}:{imp.line} ({src}) imports {imp.target} ({dst});"
                f" {src} may import only {may}"
            )
    return out


def import_graph(imports: Iterable[Import], import_time: bool = True) -> dict[str, set[str]]:
    """Module -> the vmj modules it imports when imported (``import_time``) or ever.

    ``import_time=False`` adds the imports inside functions and ``if TYPE_CHECKING:``
    blocks (the dependency graph); the lazy exports of the package top stay out.
    """
    graph: dict[str, set[str]] = {}
    for imp in imports:
        if (imp.runtime or not (import_time or imp.exempt)) and imp.target != imp.source:
            graph.setdefault(imp.source, set()).add(imp.target)
    return graph


def find_cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def long_functions(source: str, where: str, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """Functions and methods of ``source`` longer than ``limit`` lines: the signature
    (however many lines its parameters take) counts as one line, then the body."""
    out: list[str] = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    n = (child.end_lineno or child.lineno) - child.body[0].lineno + 2
                    if n > limit:
                        out.append(f"{where}:{child.lineno} {name}() is {n} lines")
                walk(child, f"{name}.")
            else:
                walk(child, prefix)

    walk(_parse(source), "")
    return out


def long_modules(sources: Mapping[str, str], limit: int = MAX_MODULE_LINES) -> list[str]:
    """Modules (path -> text) longer than ``limit`` lines."""
    return [
        f"{where} is {n} lines"
        for where, text in sorted(sources.items())
        if (n := len(text.splitlines())) > limit
    ]


# -- the package -----------------------------------------------------------------------


def _relative(path: Path) -> str:
    return path.relative_to(PACKAGE.parent).as_posix()


@pytest.fixture(scope="module")
def imports() -> list[Import]:
    """The package's imports, walked once for the tests that check them."""
    return package_imports()


def test_the_walk_sees_the_whole_package(imports: list[Import]) -> None:
    sources = package_sources()
    assert len(sources) >= 30
    assert {layer_of(m) for m in sources} >= set(ALLOWED)
    assert len({(i.source, i.target) for i in imports}) >= 50
    assert any(not i.runtime for i in imports)  # some import inside a function is seen


def test_every_module_is_in_a_layer() -> None:
    assert unplaced_modules(package_sources()) == [], "add the module to ALLOWED and the docs"


def test_imports_point_down(imports: list[Import]) -> None:
    violations = layer_violations(imports)
    assert violations == [], "imports against the layers:\n" + "\n".join(violations)


def test_no_import_cycle(imports: list[Import]) -> None:
    cycles = find_cycles(import_graph(imports))
    assert cycles == [], "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_dependency_cycle_through_deferred_imports(imports: list[Import]) -> None:
    """A function-level import back into a module that imports you is a cycle too."""
    cycles = find_cycles(import_graph(imports, import_time=False))
    assert cycles == [], "dependency cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_long_function() -> None:
    offenders = []
    for path in package_sources().values():
        offenders += long_functions(path.read_text(encoding="utf-8"), _relative(path))
    assert offenders == [], f"longer than {MAX_FUNCTION_LINES} lines:\n" + "\n".join(offenders)


def test_no_long_module() -> None:
    texts = {_relative(p): p.read_text(encoding="utf-8") for p in package_sources().values()}
    offenders = long_modules(texts)
    assert offenders == [], f"longer than {MAX_MODULE_LINES} lines:\n" + "\n".join(offenders)


# -- the checkers can fail -------------------------------------------------------------

SYNTHETIC = """\
from __future__ import annotations
from typing import TYPE_CHECKING
import numpy as np
import vmj.sim.scene
from vmj.data import io
from vmj.estimation import LocalJacobianEstimator
from . import features
from ..errors import VmjError
if TYPE_CHECKING:
    from vmj.servo.loop import ServoOptions
def f() -> None:
    from vmj.report.sweep import plot_sweep
    importlib.import_module("vmj.cli")
class C:
    from vmj.sim import kinematics
"""

KNOWN = frozenset(
    {
        "vmj",
        "vmj.errors",
        "vmj.sim",
        "vmj.sim.scene",
        "vmj.sim.features",
        "vmj.sim.kinematics",
        "vmj.data",
        "vmj.data.io",
        "vmj.estimation",
    }
)


def _imp(source: str, target: str, runtime: bool = True, exempt: bool = False) -> Import:
    return Import(source, target, 1, runtime, exempt)


def test_checker_reads_every_kind_of_import() -> None:
    found = collect_imports("vmj.sim.babble", SYNTHETIC, False, KNOWN)
    assert [(i.target, i.runtime, i.exempt) for i in found] == [
        ("vmj.sim.scene", True, False),
        ("vmj.data.io", True, False),  # a submodule named in ``from``
        ("vmj.estimation", True, False),  # a name of the package's __init__
        ("vmj.sim.features", True, False),  # relative
        ("vmj.errors", True, False),
        ("vmj.servo.loop", False, False),  # TYPE_CHECKING below the top: not exempt
        ("vmj.report.sweep", False, False),  # inside a function
        ("vmj.cli", False, False),
        ("vmj.sim.kinematics", True, False),  # class body: runs at import
    ]
    as_package = collect_imports("vmj.sim", "from . import features\n", True, KNOWN)
    assert [i.target for i in as_package] == ["vmj.sim.features"]


def test_checker_flags_sideways_and_upward_imports() -> None:
    found = collect_imports("vmj.sim.babble", SYNTHETIC, False, KNOWN)
    bad = layer_violations(found)
    assert len(bad) == 5  # data, estimation, servo, report and cli from sim
    assert "vmj.sim.babble:10 (sim) imports vmj.servo.loop (servo)" in bad[2]
    assert layer_violations([_imp("vmj.sim.x", "vmj.servo.y")]) == [
        "vmj.sim.x:1 (sim) imports vmj.servo.y (servo); sim may import only foundation, sim"
    ]
    assert len(layer_violations([_imp("vmj.estimation.a", "vmj.sim.b")])) == 1  # peers
    assert len(layer_violations([_imp("vmj.errors", "vmj.sim.b")])) == 1
    assert len(layer_violations([_imp("vmj.report.a", "vmj.cli.b")])) == 1
    assert len(layer_violations([_imp("vmj.sim.a", "vmj.utils")])) == 1  # no layer
    allowed = [
        _imp("vmj.data.a", "vmj.sim.b"),
        _imp("vmj.servo.a", "vmj.estimation.b"),
        _imp("vmj.report.a", "vmj.data.io"),
        _imp("vmj.cli.a", "vmj.servo.b"),
        _imp("vmj.__main__", "vmj.cli"),
        _imp("vmj.sim.a", "vmj.params"),
        _imp("vmj", "vmj.servo.b", exempt=True),
    ]
    assert layer_violations(allowed) == []
    assert unplaced_modules(["vmj.sim.a", "vmj.helpers", "vmj.servo"]) == ["vmj.helpers"]


def test_checker_exempts_only_the_lazy_exports_of_the_package_top() -> None:
    top = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from vmj.estimation.estimator import LocalJacobianEstimator\n"
        "def __getattr__(name: str) -> object:\n"
        "    from vmj.data import io\n"
        "    return io\n"
        "def other() -> None:\n"
        "    from vmj.servo import loop\n"
        "from vmj.sim.scene import Scene\n"
    )
    found = collect_imports("vmj", top, True, KNOWN)
    assert [(i.target, i.exempt) for i in found] == [
        ("vmj.estimation.estimator", True),
        ("vmj.data.io", True),
        ("vmj.servo", False),
        ("vmj.sim.scene", False),
    ]
    assert [v.split(" ")[0] for v in layer_violations(found)] == ["vmj:8", "vmj:9"]
    same_elsewhere = collect_imports("vmj.params", top, False, KNOWN)
    assert len(layer_violations(same_elsewhere)) == 4


def test_checker_finds_cycles() -> None:
    imports = [
        _imp("vmj.estimation.irls", "vmj.estimation._kernel"),
        _imp("vmj.estimation._kernel", "vmj.estimation.irls"),
        _imp("vmj.estimation.batch", "vmj.estimation.irls"),
        _imp("vmj.sim.a", "vmj.sim.b"),
        _imp("vmj.sim.b", "vmj.sim.c"),
        _imp("vmj.sim.c", "vmj.sim.a"),
        _imp("vmj.data.a", "vmj.data.b", runtime=False),  # inside a function: no cycle
        _imp("vmj.data.b", "vmj.data.a"),
    ]
    assert find_cycles(import_graph(imports)) == [
        ["vmj.estimation._kernel", "vmj.estimation.irls"],
        ["vmj.sim.a", "vmj.sim.b", "vmj.sim.c"],
    ]
    assert find_cycles(import_graph(imports[2:4] + imports[6:])) == []
    assert find_cycles(import_graph(imports[6:], import_time=False)) == [
        ["vmj.data.a", "vmj.data.b"]
    ]
    lazy = [_imp("vmj", "vmj.data.io", False, True), _imp("vmj.data.io", "vmj")]
    assert find_cycles(import_graph(lazy, import_time=False)) == []


def test_checker_finds_long_units() -> None:
    def function(name: str, lines: int, indent: str = "") -> str:
        body = "".join(f"{indent}    x{i} = {i}\n" for i in range(lines - 1))
        return f"{indent}def {name}() -> None:\n{body}"

    source = (
        function("short", MAX_FUNCTION_LINES)
        + function("long", MAX_FUNCTION_LINES + 1)
        + "class K:\n"
        + function("method", MAX_FUNCTION_LINES + 5, "    ")
    )
    assert long_functions(source, "m.py") == [
        f"m.py:{MAX_FUNCTION_LINES + 1} long() is {MAX_FUNCTION_LINES + 1} lines",
        f"m.py:{2 * MAX_FUNCTION_LINES + 3} K.method() is {MAX_FUNCTION_LINES + 5} lines",
    ]
    params = "".join(f"    p{i}: int = {i},\n" for i in range(2 * MAX_FUNCTION_LINES))
    signature = f"def options(\n{params}) -> None:\n    pass\n"
    assert long_functions(signature + function("long", MAX_FUNCTION_LINES + 1), "m.py") == [
        f"m.py:{2 * MAX_FUNCTION_LINES + 4} long() is {MAX_FUNCTION_LINES + 1} lines"
    ]
    texts = {"a.py": "x = 1\n" * MAX_MODULE_LINES, "b.py": "x = 1\n" * (MAX_MODULE_LINES + 1)}
    assert long_modules(texts) == [f"b.py is {MAX_MODULE_LINES + 1} lines"]
