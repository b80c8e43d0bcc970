"""The import graph keeps the architecture: no cycles, and the arrows point down.

Every ``.py`` file of the repository's packages is parsed (not imported) and each import becomes an
edge, imports inside functions included, ``importlib.import_module("literal")`` too:

- ``import a.b`` and ``from a.b import x`` (x not a submodule) are edges to module ``a.b``; ``from a
  import b`` where ``a/b.py`` exists is an edge to ``a.b``; relative forms are resolved the same way.
  The implicit run of a package's ``__init__`` when one of its submodules is imported is not an edge;
  an explicit ``import pkg`` or ``from pkg import name`` is an edge to ``pkg/__init__``.
- Cycles: a strongly connected component of more than one module. Imports under ``if TYPE_CHECKING:``
  never run, so they cannot make an import fail; but a cycle through them still ties the modules'
  types together (neither can be read, checked or moved without the other), so a second check finds
  cycles with them included. They count for the layer rules below too.
- Layers: the runtime (what the console runs) never imports training, the baselines, the tests, the
  benchmarks or the examples; perception/ and manipulation/ (and core/) never import the simulator, the
  console, viser or pybullet; core/ imports no other package of ours and no torch; access/ sits below the
  console and imports none of the console, the pipeline, the simulator, perception, manipulation, the
  recordings or ros.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGES = (
    "core",
    "perception",
    "manipulation",
    "pipeline",
    "sim",
    "recordings",
    "access",
    "console",
    "ros",
    "calibration",
    "training",
    "baselines",
    "benchmarks",
    "examples",
)
RUNTIME = ("core", "perception", "manipulation", "pipeline", "sim", "recordings", "access", "console", "ros", "calibration")
OFF_RUNTIME = ("training", "baselines", "tests", "benchmarks", "examples")
NO_SIM_OR_GUI = ("sim", "console", "viser", "pybullet", "pybullet_data", "pybullet_utils")
NOT_FROM_ACCESS = ("console", "pipeline", "sim", "perception", "manipulation", "recordings", "ros")
"""access/ is the console's gatekeeper, below it: it reaches the session through a Protocol."""

# core/ is the bottom layer: none of our other packages, and no torch.
NOT_FROM_CORE = (*(p for p in PACKAGES if p != "core"), "tests", "torch")


@dataclass(frozen=True)
class Module:
    name: str  # dotted, e.g. "perception.detector"; a package's __init__ is the package's name
    path: Path
    is_package: bool


@dataclass(frozen=True)
class Edge:
    source: str  # importing module
    target: str  # imported module (ours: a key of the module map) or a third-party dotted name
    line: int
    first_party: bool
    type_checking: bool

    def where(self, root: Path, modules: Mapping[str, Module]) -> str:
        path = modules[self.source].path.relative_to(root)
        guard = " (under TYPE_CHECKING)" if self.type_checking else ""
        return f"{self.source} -> {self.target}  [{path}:{self.line}]{guard}"


def collect_modules(root: Path, packages: Iterable[str]) -> dict[str, Module]:
    """Every .py file under root/<package>/ (``__pycache__`` skipped), by dotted module name."""
    modules: dict[str, Module] = {}
    for package in packages:
        base = root / package
        if not base.is_dir():
            continue
        for path in sorted(base.rglob("*.py")):
            relative = path.relative_to(root)
            if "__pycache__" in relative.parts:
                continue
            parts = list(relative.with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            modules[".".join(parts)] = Module(".".join(parts), path, is_package)
    return modules


def _is_type_checking_test(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.Module) -> Iterable[tuple[ast.AST, bool]]:
    """Every import-like node with whether it sits in the body of an ``if TYPE_CHECKING:``."""

    def visit(node: ast.AST, guarded: bool) -> Iterable[tuple[ast.AST, bool]]:
        if isinstance(node, ast.Import | ast.ImportFrom | ast.Call):
            yield node, guarded
        if isinstance(node, ast.If) and _is_type_checking_test(node.test):
            for child in node.body:
                yield from visit(child, True)
            for child in node.orelse:
                yield from visit(child, guarded)
            return
        for child in ast.iter_child_nodes(node):
            yield from visit(child, guarded)

    yield from visit(tree, False)


def _dynamic_import_name(call: ast.Call) -> str | None:
    """The literal module name of ``importlib.import_module("x")`` / ``import_module("x")`` / ``__import__("x")``."""
    func = call.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if name not in ("import_module", "__import__") or not call.args:
        return None
    first = call.args[0]
    if isinstance(first, ast.Constant) and isinstance(first.value, str) and not first.value.startswith("."):
        return first.value
    return None


def _resolve(name: str, modules: Mapping[str, Module]) -> str | None:
    """The longest prefix of dotted ``name`` that is one of our modules (None: not ours)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def import_edges(modules: Mapping[str, Module], first_party: Iterable[str]) -> list[Edge]:
    """Edges of the import graph (see the module docstring for what counts)."""
    ours = set(first_party)
    edges: list[Edge] = []

    def add(source: str, name: str, line: int, guarded: bool) -> None:
        top = name.split(".")[0]
        if top in ours:
            target = _resolve(name, modules) or name  # e.g. "tests.support": ours, but not in the map
            if target != source:
                edges.append(Edge(source, target, line, True, guarded))
        else:
            edges.append(Edge(source, name, line, False, guarded))

    for module in modules.values():
        tree = ast.parse(module.path.read_text(encoding="utf-8"), filename=str(module.path))
        package = module.name if module.is_package else module.name.rpartition(".")[0]
        for node, guarded in _imports(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(module.name, alias.name, node.lineno, guarded)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    anchor = package.split(".") if package else []
                    anchor = anchor[: len(anchor) - (node.level - 1)] if node.level > 1 else anchor
                    base = ".".join([*anchor, *([node.module] if node.module else [])])
                else:
                    base = node.module or ""
                for alias in node.names:
                    submodule = f"{base}.{alias.name}"
                    add(module.name, submodule if submodule in modules else base, node.lineno, guarded)
            elif isinstance(node, ast.Call):
                name = _dynamic_import_name(node)
                if name is not None:
                    add(module.name, name, node.lineno, guarded)
    return list(dict.fromkeys(edges))  # `from m import a, b` is one edge


def strongly_connected(nodes: Iterable[str], graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for start in sorted(nodes):
        if start in index:
            continue
        work: list[tuple[str, list[str]]] = [(start, sorted(graph.get(start, ())))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            if successors:
                succ = successors.pop(0)
                if succ not in index:
                    index[succ] = low[succ] = counter
                    counter += 1
                    stack.append(succ)
                    on_stack.add(succ)
                    work.append((succ, sorted(graph.get(succ, ()))))
                elif succ in on_stack:
                    low[node] = min(low[node], index[succ])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component: list[str] = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return components


def _cycle_through(component: Sequence[str], graph: Mapping[str, Iterable[str]]) -> list[str]:
    """One concrete cycle inside a strongly connected component, starting and ending at its first member."""
    members = set(component)
    start = component[0]
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following: list[str] = []
        for node in frontier:
            for succ in sorted(graph.get(node, ())):
                if succ not in members:
                    continue
                if succ == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [*reversed(path), start]
                if succ not in parents:
                    parents[succ] = node
                    following.append(succ)
        frontier = following
    return [start]


def find_cycles(
    modules: Mapping[str, Module], edges: Iterable[Edge], root: Path, *, type_checking: bool = False
) -> list[str]:
    """A readable line per import cycle: the modules in it, one cycle path, and the edges that close it.
    type_checking: count the imports under ``if TYPE_CHECKING:`` too (type-level cycles)."""
    runtime_edges = [
        e for e in edges if e.first_party and (type_checking or not e.type_checking) and e.target in modules
    ]
    graph: dict[str, set[str]] = {}
    for edge in runtime_edges:
        graph.setdefault(edge.source, set()).add(edge.target)
    reports = []
    for component in strongly_connected(modules, graph):
        if len(component) < 2:
            continue
        path = _cycle_through(component, graph)
        steps = [next(e for e in runtime_edges if e.source == a and e.target == b) for a, b in pairwise(path)]
        members = set(component)
        inside = [e for e in runtime_edges if e.source in members and e.target in members and e not in steps]
        text = f"cycle among {component}:\n      " + "\n      ".join(step.where(root, modules) for step in steps)
        if inside:
            text += "\n    other imports inside it:\n      " + "\n      ".join(e.where(root, modules) for e in inside)
        reports.append(text)
    return reports


def layer_violations(
    modules: Mapping[str, Module], edges: Iterable[Edge], forbidden: Mapping[str, Sequence[str]], root: Path
) -> list[str]:
    """One line per edge whose importer's package must not import the target's top-level name."""
    found = []
    for edge in edges:
        banned = forbidden.get(edge.source.split(".")[0], ())
        if edge.target.split(".")[0] in banned:
            found.append(edge.where(root, modules))
    return sorted(found)


def _repo_graph() -> tuple[dict[str, Module], list[Edge]]:
    modules = collect_modules(REPO, PACKAGES)
    return modules, import_edges(modules, (*PACKAGES, "tests"))


# ---------------------------------------------------------------------------------------- the repo


def test_the_checker_sees_the_repository() -> None:
    modules, edges = _repo_graph()
    for package in RUNTIME:
        assert package in modules, f"{package}/__init__.py not found under {REPO}"
    assert any(e.source == "console.session" and e.target.startswith("pipeline") for e in edges), (
        "the checker should see console.session importing the pipeline"
    )


def test_no_import_cycles() -> None:
    modules, edges = _repo_graph()
    cycles = find_cycles(modules, edges, REPO)
    assert not cycles, "import cycles (a module that imports, through others, itself):\n  " + "\n  ".join(cycles)


def test_no_type_level_import_cycles() -> None:
    modules, edges = _repo_graph()
    cycles = find_cycles(modules, edges, REPO, type_checking=True)
    assert not cycles, "import cycles once TYPE_CHECKING imports count (types tied together):\n  " + "\n  ".join(cycles)


def test_access_sits_below_the_console() -> None:
    modules, edges = _repo_graph()
    assert any(e.source.startswith("console") and e.target.startswith("access") for e in edges), (
        "the checker should see the console importing access"
    )
    found = layer_violations(modules, edges, {"access": NOT_FROM_ACCESS}, REPO)
    assert not found, f"access/ must not import {NOT_FROM_ACCESS} (not even under TYPE_CHECKING):\n  " + "\n  ".join(
        found
    )


def test_runtime_imports_no_training_baselines_tests_benchmarks_or_examples() -> None:
    modules, edges = _repo_graph()
    rules = {package: OFF_RUNTIME for package in RUNTIME}
    found = layer_violations(modules, edges, rules, REPO)
    assert not found, f"runtime packages {RUNTIME} import {OFF_RUNTIME}:\n  " + "\n  ".join(found)


def test_benchmarks_training_baselines_and_examples_import_no_tests() -> None:
    """tests/ is not an installed package: a benchmark (or training, a baseline, an example) that imports
    it breaks when run from outside the repository root."""
    modules, edges = _repo_graph()
    rules = {package: ("tests",) for package in ("benchmarks", "training", "baselines", "examples")}
    found = layer_violations(modules, edges, rules, REPO)
    assert not found, "off-runtime packages import tests/:\n  " + "\n  ".join(found)


def test_perception_manipulation_and_core_import_no_sim_console_viser_or_pybullet() -> None:
    modules, edges = _repo_graph()
    rules = {package: NO_SIM_OR_GUI for package in ("core", "perception", "manipulation")}
    found = layer_violations(modules, edges, rules, REPO)
    assert not found, "perception/, manipulation/ and core/ must not reach the simulator or the GUI:\n  " + "\n  ".join(
        found
    )


def test_core_imports_nothing_of_ours_but_core_and_no_torch() -> None:
    modules, edges = _repo_graph()
    found = layer_violations(modules, edges, {"core": NOT_FROM_CORE}, REPO)
    assert not found, (
        "core/ sits at the bottom (types, geometry, vocabulary, the WorkCell interface):\n  " + "\n  ".join(found)
    )


# ------------------------------------------------------------------------- the checker can fail


def _write(root: Path, files: Mapping[str, str]) -> None:
    for relative, text in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def _tiny(tmp_path: Path, files: Mapping[str, str]) -> tuple[dict[str, Module], list[Edge]]:
    _write(tmp_path, files)
    modules = collect_modules(tmp_path, ("tiny", "other"))
    return modules, import_edges(modules, ("tiny", "other"))


def test_checker_finds_a_cycle_through_a_function_level_relative_import(tmp_path: Path) -> None:
    modules, edges = _tiny(
        tmp_path,
        {
            "tiny/__init__.py": "",
            "tiny/a.py": "from tiny.b import f\n",
            "tiny/b.py": "def f():\n    from . import a\n    return a\n",
            "tiny/c.py": "import tiny.a\n",
        },
    )
    cycles = find_cycles(modules, edges, tmp_path)
    assert len(cycles) == 1, cycles
    assert "['tiny.a', 'tiny.b']" in cycles[0]
    assert "tiny.a -> tiny.b  [tiny/a.py:1]" in cycles[0] and "tiny.b -> tiny.a  [tiny/b.py:2]" in cycles[0]


def test_checker_finds_a_cycle_through_a_package_reexport(tmp_path: Path) -> None:
    modules, edges = _tiny(
        tmp_path,
        {
            "tiny/__init__.py": "from tiny.sub.x import X\n",
            "tiny/sub/__init__.py": "",
            "tiny/sub/x.py": "from ..y import Y\nX = Y\n",
            "tiny/y.py": "from tiny import X as _X\nY = 1\n",  # explicit import of tiny/__init__
        },
    )
    cycles = find_cycles(modules, edges, tmp_path)
    assert len(cycles) == 1 and "['tiny', 'tiny.sub.x', 'tiny.y']" in cycles[0], cycles


def test_checker_ignores_implicit_init_and_type_checking_imports(tmp_path: Path) -> None:
    modules, edges = _tiny(
        tmp_path,
        {
            "tiny/__init__.py": "from tiny.a import A\n",
            "tiny/a.py": "from tiny.b import B\nA = B\n",  # runs tiny/__init__ implicitly: no edge
            "tiny/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from tiny.a import A\nB = 1\n",
        },
    )
    assert find_cycles(modules, edges, tmp_path) == []
    assert {(e.source, e.target) for e in edges if e.first_party} == {
        ("tiny", "tiny.a"),
        ("tiny.a", "tiny.b"),
        ("tiny.b", "tiny.a"),
    }


def test_checker_finds_a_cycle_through_type_checking_imports(tmp_path: Path) -> None:
    modules, edges = _tiny(
        tmp_path,
        {
            "tiny/__init__.py": "",
            "tiny/gate.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from tiny.app import App\n",
            "tiny/app.py": "from tiny.gate import Gate\n",
            "tiny/leaf.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from tiny.app import App\n",
        },
    )
    assert find_cycles(modules, edges, tmp_path) == []  # nothing that runs goes round
    cycles = find_cycles(modules, edges, tmp_path, type_checking=True)
    assert len(cycles) == 1 and "['tiny.app', 'tiny.gate']" in cycles[0], cycles
    assert "tiny.gate -> tiny.app  [tiny/gate.py:3] (under TYPE_CHECKING)" in cycles[0]


def test_checker_finds_forbidden_imports(tmp_path: Path) -> None:
    modules, edges = _tiny(
        tmp_path,
        {
            "tiny/__init__.py": "",
            "tiny/ok.py": "import numpy as np\n",
            "tiny/bad.py": "import importlib\ndef f():\n    import pybullet as p\n    return importlib.import_module('other.helpers')\n",
            "other/__init__.py": "",
            "other/helpers.py": "",
        },
    )
    found = layer_violations(modules, edges, {"tiny": ("pybullet", "other")}, tmp_path)
    assert found == [
        "tiny.bad -> other.helpers  [tiny/bad.py:4]",
        "tiny.bad -> pybullet  [tiny/bad.py:3]",
    ]
