"""The import graph of ``sim``, ``perception`` and ``fetch_tasks``: layers and cycles.

Every module is parsed with :mod:`ast` (nothing is imported, so the test takes well
under a second) and every import statement in it counts, module-level and function-local
alike: a function-local import hides a dependency from a reader, not from the graph.
Imports under ``if TYPE_CHECKING:`` count as well: they never run, but a module that
names another's types depends on it as much, and a cycle through one is the same tangle
(``closed_loop`` typed its recorder while ``recording`` called ``closed_loop``).

Edges are between modules (``perception.keypoints.train``), not packages. ``from pkg
import name`` is an edge to ``pkg.name`` when that is a module and to ``pkg`` otherwise.
The implicit import of a module's parent packages is not an edge: it holds for every
module alike and would make each ``__init__`` that re-exports its submodules a cycle.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("sim", "perception", "fetch_tasks")  # bottom to top: imports point down only


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path): path
            for package in LAYERS for path in sorted((ROOT / package).rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> list[tuple[ast.Import | ast.ImportFrom, str]]:
    """Every import statement, with where it is: "" (module level), "in a function" or
    "TYPE_CHECKING"."""
    found: list[tuple[ast.Import | ast.ImportFrom, str]] = []

    def visit(node: ast.AST, where: str) -> None:
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append((node, where))
        for field, value in ast.iter_fields(node):
            children = value if isinstance(value, list) else [value]
            inner = where
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                inner = where or "in a function"
            elif isinstance(node, ast.If) and field == "body" and _is_type_checking(node.test):
                inner = "TYPE_CHECKING"
            for child in children:
                if isinstance(child, ast.AST):
                    visit(child, inner)

    visit(tree, "")
    return found


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool,
             modules: dict[str, Path]) -> list[str]:
    """The project modules one import statement reaches."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        if node.level:
            base = module.split(".") if is_package else module.split(".")[:-1]
            base = base[:len(base) - (node.level - 1)]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        names = [f"{source}.{alias.name}" if f"{source}.{alias.name}" in modules else source
                 for alias in node.names]
    targets = []
    for name in names:
        while name and name not in modules:  # `import sim.render.x` -> the deepest module
            name = name.rpartition(".")[0]
        if name and name != module and name not in targets:
            targets.append(name)
    return targets


def import_graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], list[str]], int]:
    """Edges module -> imported modules, where each edge is written, and the local count."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    where: dict[tuple[str, str], list[str]] = {}
    local_count = 0
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node, kind in _imports(tree):
            targets = _targets(node, name, path.name == "__init__.py", modules)
            local_count += bool(kind == "in a function" and targets)
            for target in targets:
                graph[name].add(target)
                where.setdefault((name, target), []).append(
                    f"{path.relative_to(ROOT)}:{node.lineno}{f' ({kind})' if kind else ''}")
    return graph, where, local_count


def _layer(module: str) -> int:
    return LAYERS.index(module.split(".")[0])


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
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
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return components


def _shortest_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """One shortest cycle through the component's first module (breadth-first)."""
    members = set(component)
    start = component[0]
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w not in parent:
                    parent[w] = v
                    following.append(w)
        frontier = following
    raise AssertionError(f"no cycle through {start}")  # a component always has one


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_graph_sees_the_packages(graph):
    edges, _, _ = graph
    assert {"sim.scene", "perception.two_stage", "fetch_tasks.runner"} <= edges.keys()
    assert "sim.scene" in edges["fetch_tasks.episode"] | edges["sim"]


def test_no_import_goes_up_the_layers(graph):
    edges, where, _ = graph
    upward = [f"{a} -> {b}  ({', '.join(where[a, b])})"
              for a in sorted(edges) for b in sorted(edges[a]) if _layer(b) > _layer(a)]
    assert not upward, "imports that go up the layers (sim < perception < fetch_tasks):\n" + \
        "\n".join(upward)


def test_no_import_cycle(graph):
    edges, where, _ = graph
    report = []
    for component in _strongly_connected(edges):
        cycle = _shortest_cycle(edges, component)
        report.append(f"{len(component)} modules in a cycle: {', '.join(component)}\n  e.g. " +
                      "\n    -> ".join(f"{a} -> {b}  ({', '.join(where[a, b])})"
                                       for a, b in zip(cycle, cycle[1:], strict=False)))
    assert not report, "import cycles (function-local imports count):\n" + "\n".join(report)


def test_mujoco_gl_is_chosen_in_one_place_before_mujoco_loads():
    """``sim/__init__.py`` alone sets ``MUJOCO_GL``; a module of another package that
    imports ``mujoco`` at module level (isort puts it before ``sim``) must be in a package
    whose ``__init__`` imports ``sim`` first, so spawned workers get the default too."""
    setters = [f"{path.relative_to(ROOT)}" for path in _modules().values()
               if re.search(r"setdefault\(\s*[\"']MUJOCO_GL", path.read_text())]
    assert setters == ["sim/__init__.py"], f"MUJOCO_GL is set in {setters}"
    unguarded = []
    for name, path in _modules().items():
        top = name.split(".")[0]
        if top == "sim":
            continue
        tree = ast.parse(path.read_text())
        if any(isinstance(n, ast.Import) and any(a.name == "mujoco" for a in n.names)
               for n in tree.body):
            init = ast.parse((ROOT / top / "__init__.py").read_text())
            first = next((n for n in init.body if isinstance(n, ast.Import | ast.ImportFrom)
                          and _targets(n, top, True, _modules())), None)
            if first is None or _targets(first, top, True, _modules())[0] != "sim":
                unguarded.append(name)
    assert not unguarded, f"import mujoco before sim has set MUJOCO_GL: {unguarded}"


ORACLE_RUN = """
import sys
from fetch_tasks.cli import main
assert main(["run", "--estimator", "oracle", "--scenario", "nominal", "--episodes", "1",
             "--seed", "200000", "--workers", "1", "--out", sys.argv[1]]) == 0
import fetch_tasks.env, fetch_tasks.runner, fetch_tasks.sweep, fetch_tasks.tolerance
print(sorted({m.split(".")[0] for m in sys.modules} & {"torch", "torchvision"}))
"""


def test_an_oracle_run_imports_no_pytorch(tmp_path):
    """The oracle's path (the CLI, the runner, an episode, the env, sweeps and tolerance
    maps) loads no PyTorch: the networks' modules come with the weights
    (``TwoStageEstimator.from_config``), so oracle workers start in a third of the time and
    hold ~230 MiB less (measured 2026-12-23: 2.3 s against 7.4 s to import, 565 against
    797 MiB peak, on a loaded machine)."""
    done = subprocess.run([sys.executable, "-c", ORACLE_RUN, str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().splitlines()[-1] == "[]", "PyTorch was imported"


if __name__ == "__main__":  # print the graph's numbers: python tests/test_layers.py
    edges, where, local_count = import_graph()
    print(f"{len(edges)} modules, {sum(map(len, edges.values()))} edges, "
          f"{local_count} function-local import statements between the project's modules")
    for (a, b), places in sorted(where.items()):
        for place in places:
            if "in a function" in place:
                print(f"  {a} -> {b}  {place}")


def _layout(package: str) -> dict[str, int]:
    """The modules the package docstring's layout block lists (after ``::``), with their
    rank: a line of the block names one or several modules (``a.py, b.py``) or a
    sub-package (``cli/``: all of its modules), before two spaces and its description."""
    doc = ast.get_docstring(ast.parse((ROOT / package / "__init__.py").read_text())) or ""
    assert "::\n" in doc, f"{package}/__init__.py has no layout block"
    rank: dict[str, int] = {}
    for line in doc.split("::\n", 1)[1].splitlines():
        if not line.startswith("    ") or line.startswith("     "):
            continue  # not an entry (a description's continuation is indented further)
        line_rank = len(set(rank.values()))
        for name in re.split(r",\s*", line.strip().split("  ")[0]):
            assert re.fullmatch(r"\w+(\.py|/)", name), f"{package} layout: {line!r}"
            rank[f"{package}.{name.removesuffix('.py').removesuffix('/')}"] = line_rank
    return rank


@pytest.mark.parametrize("package", ["perception", "fetch_tasks"])
def test_the_package_docstring_lists_every_module_in_import_order(graph, package):
    """The layout block of ``package/__init__.py`` names every module, and a module imports
    only modules on its own line or above it: the docstring is the map of the package."""
    edges, where, _ = graph
    rank = _layout(package)

    def listed(module: str) -> str | None:
        for name in rank:
            if module == name or module.startswith(name + "."):
                return name
        return None

    own = [m for m in edges if m.startswith(package + ".")]
    unlisted = sorted(m for m in own if listed(m) is None)
    assert not unlisted, f"{package}/__init__.py's layout does not list: {', '.join(unlisted)}"
    below = [f"{a} -> {b}  ({', '.join(where[a, b])})" for a in sorted(own)
             for b in sorted(edges[a]) if b.startswith(package + ".") and listed(b) != listed(a)
             and rank[listed(b)] > rank[listed(a)]]
    assert not below, f"{package}/__init__.py lists these imports' targets below the " \
        "module that imports them:\n" + "\n".join(below)
