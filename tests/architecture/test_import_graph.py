"""No import cycles among the modules of the four packages, bringup/, bench/ and tests/support/
(static, ast).

Every import statement counts, also those inside functions (a lazy import is still an edge);
only ``if TYPE_CHECKING:`` blocks are left out. Importing ``a.b.c`` is an edge to ``a.b.c``
and to the packages ``a.b`` and ``a`` (their ``__init__`` runs first).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: Where the modules are: import name of the top package -> its directory.
ROOTS = {
    "agv_msgs_py": REPO / "agv_msgs_py" / "agv_msgs_py",
    "agv_hw_sim": REPO / "agv_hw_sim" / "agv_hw_sim",
    "agv_slam": REPO / "agv_slam" / "agv_slam",
    "agv_control": REPO / "agv_control" / "agv_control",
    "bringup": REPO / "bringup",
    "bench": REPO / "bench",
    "tests.support": REPO / "tests" / "support",
}
#: Edges allowed while callers migrate; each must still exist (delete the entry with it).
#: conventions re-exports QoS lazily for callers that still import it from there.
TRANSITIONAL_EDGES: set[tuple[str, str]] = set()


def module_files(roots: Mapping[str, Path]) -> dict[str, Path]:
    """Module name -> file, for every ``.py`` file under the roots (packages as ``__init__``)."""
    out: dict[str, Path] = {}
    for top, root in roots.items():
        for path in sorted(root.rglob("*.py")):
            parts = [top, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            yield from (n for child in node.orelse for n in _imports_of(child))
            continue
        yield from _imports_of(node)


def _imports_of(node: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        yield node
    else:
        yield from _imports(node)


def imported_names(module: str, path: Path, is_package: bool) -> Iterator[str]:
    """Fully qualified names ``module`` imports (``from a import b`` gives ``a`` and ``a.b``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if is_package else module.rpartition(".")[0]
    for node in _imports(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
            continue
        base = node.module or ""
        if node.level:
            anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
            base = ".".join([*anchor, base] if base else anchor)
        yield base
        yield from (f"{base}.{alias.name}" for alias in node.names if alias.name != "*")


def import_graph(files: Mapping[str, Path]) -> dict[str, set[str]]:
    """Module -> the known modules it imports (with their parent packages), self excluded."""
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        deps: set[str] = set()
        for name in imported_names(module, path, path.name == "__init__.py"):
            parts = name.split(".")
            deps.update(p for p in (".".join(parts[:i]) for i in range(1, len(parts) + 1))
                        if p in files)
        deps.discard(module)
        graph[module] = deps
    return graph


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected component with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_in(comp, graph) for comp in components]


def _cycle_in(component: list[str], graph: Mapping[str, Iterable[str]]) -> list[str]:
    """A shortest cycle through the first module of ``component`` (breadth first)."""
    start, members = component[0], set(component)
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w not in members:
                    continue
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle in component {component}")


def test_no_import_cycles() -> None:
    files = module_files(ROOTS)
    assert {"agv_msgs_py.qos", "agv_control.paths", "bringup.demo", "bench.run_all"} <= set(files)
    graph = import_graph(files)
    for src, dst in TRANSITIONAL_EDGES:
        assert dst in graph[src], f"{src} no longer imports {dst}: drop it from TRANSITIONAL_EDGES"
        graph[src].discard(dst)
    found = cycles(graph)
    assert found == [], "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)


def test_edges_seen_by_the_checker() -> None:
    graph = import_graph(module_files(ROOTS))
    # top-level, `from pkg import module`, and an import inside a function
    assert "agv_control.waypoints" in graph["agv_control.trajectories"]
    assert {"bringup.supervisor", "bringup.report"} <= graph["bringup.demo"]
    assert "bringup.supervisor" in graph["bench.bench_live"]
    assert "agv_msgs_py.conversions" in graph["bench.soak"]  # inside a method
    assert "agv_msgs_py.qos" not in graph["agv_msgs_py.conventions"]
    assert "agv_control.trajectories" not in graph["agv_control.waypoints"]


def test_checker_reports_a_cycle_with_its_modules(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg import b\n")
    (pkg / "b.py").write_text("def f():\n    from . import c\n")
    (pkg / "c.py").write_text("import pkg.a\nfrom typing import TYPE_CHECKING\n"
                              "if TYPE_CHECKING:\n    from pkg import d\n")
    (pkg / "d.py").write_text("from pkg.c import x\n")
    graph = import_graph(module_files({"pkg": pkg}))
    assert graph["pkg.c"] == {"pkg", "pkg.a"}  # the TYPE_CHECKING import is no edge
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.a"]]
    assert cycles({"x": {"y"}, "y": set()}) == []
