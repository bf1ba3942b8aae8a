"""The import graph of ``encircle`` has no cycles, between modules or between packages.

Every module under ``src/encircle`` is parsed with :mod:`ast`; each ``import`` / ``from ... import``
anywhere in it (module level, or inside a function or class body: a deferred import is still a
dependency) is an edge, relative imports resolved. Imports under ``if TYPE_CHECKING:`` are for
annotations only and do not count. Two graphs are checked:

* modules: ``encircle.sim.runner`` -> ``encircle.control.law``;
* packages: the first component under ``encircle`` (a subpackage such as ``sim`` or a top-level module
  such as ``frames``): ``sim`` -> ``control``.

Layering of the packages, bottom to top; a package imports only packages of lower layers
(``test_packages_follow_the_layering`` checks the package graph against ``LAYERS``)::

    frames, geodesy, staging,  coordinates, geodetic origin, atomic output folders,
    procs                      child processes that die with their parent, watched
    control                    the control law, gains, graphs, avoidance, filters, baselines
    dynamics, perception       vehicle models; cameras, detectors, localization, target filters
    config                     scenario files, validated with the control and perception helpers
    kernels                    compiled fast paths of control and dynamics
    comms                      wire format, validation, transports, broker, recordings
    viz                        figures and animations (read a SimResult by its fields)
    sim                        mission, simulator, logs, run folders (with viz's figures)
    experiments                metrics, sweeps, method comparisons, benchmarks
    web                        the ground-station page, live or over a recording
    flight                     the agent's vehicle link: simulated vehicle, MAVLink (ArduPilot, PX4), SITL
    swarm                      agents, ground station (serves the web page), launcher, replay
    cli                        the command line

The package root ``encircle`` re-exports the public API lazily (``importlib`` on first use, invisible
to this graph); it sits above every layer and no module of the package imports it.

So a run's figures are drawn by ``sim.output`` calling ``viz``, never the other way round; the page
in ``web`` shows a ground station or a recording it is handed, and ``swarm`` starts it. Code both sides
need sits below them: FORMATION payloads -> formations in ``comms.formations``, the recording format
in ``comms.recording``, a recording -> ``SimResult`` in ``sim.recorded``, the default geodetic origin
in ``geodesy``, the method -> avoidance filter factory (which may pick a ``kernels`` filter) in
``sim.avoidance``.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "src"
PKG = "encircle"

LAYERS: tuple[frozenset[str], ...] = tuple(
    frozenset(layer.split())
    for layer in (
        "frames geodesy staging procs",
        "control",
        "dynamics perception",
        "config",
        "kernels",
        "comms",
        "viz",
        "sim",
        "experiments",
        "web",
        "flight",
        "swarm",
        "cli",
    )
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    if isinstance(test, ast.Attribute):
        return test.attr == "TYPE_CHECKING"
    return False


def _imports(tree: ast.AST):
    """Yield every Import/ImportFrom node, skipping ``if TYPE_CHECKING:`` bodies."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not is_pkg:
        base = base[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def build_module_graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in (ROOT / PKG).rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}

    def known(name: str) -> str | None:
        # The longest prefix of ``name`` that is one of our modules.
        parts = name.split(".")
        while parts:
            cand = ".".join(parts)
            if cand in files:
                return cand
            parts.pop()
        return None

    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in _imports(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = _resolve(mod, is_pkg, node)
                # ``from pkg import sub`` imports the submodule ``pkg.sub``.
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for t in targets:
                if t != PKG and not t.startswith(PKG + "."):
                    continue
                dep = known(t)
                if dep and dep != mod:
                    graph[mod].add(dep)
    return graph


def package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def build_package_graph(modules: dict[str, set[str]]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = defaultdict(set)
    for mod, deps in modules.items():
        a = package_of(mod)
        if a is None:
            continue
        graph[a]
        for dep in deps:
            b = package_of(dep)
            if b is not None and b != a:
                graph[a].add(b)
    return dict(graph)


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each non-trivial strongly connected component, plus every
    two-node cycle (mutual imports), each listed once."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    sccs: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:
        # Iterative Tarjan to stay clear of the recursion limit.
        work = [(v, iter(sorted(graph.get(v, ()))))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on_stack:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        sccs.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)

    cycles: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()
    for comp in sccs:
        members = set(comp)
        # Mutual pairs inside the component.
        for a in comp:
            for b in sorted(graph.get(a, ())):
                if b in members and a < b and a in graph.get(b, ()):
                    key = (a, b)
                    if key not in seen:
                        seen.add(key)
                        cycles.append([a, b, a])
        # A shortest cycle through the component's first member (BFS).
        start = comp[0]
        prev: dict[str, str] = {}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for u in frontier:
                for w in sorted(graph.get(u, ())):
                    if w not in members:
                        continue
                    if w == start:
                        found = u
                        break
                    if w not in prev:
                        prev[w] = u
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        if found is not None:
            path = [found]
            while path[-1] != start:
                path.append(prev[path[-1]])
            cyc = list(reversed(path)) + [start]
            if len(cyc) > 3 and tuple(cyc) not in seen:
                seen.add(tuple(cyc))
                cycles.append(cyc)
        if not any(set(c) <= members for c in cycles):
            cycles.append(comp + [comp[0]])
    return cycles


def _edge_report(graph: dict[str, set[str]], modules: dict[str, set[str]], cycle):
    """For a package cycle, the module imports behind each of its edges."""
    lines = []
    for a, b in zip(cycle, cycle[1:]):
        why = sorted(f"{m} -> {d}" for m, deps in modules.items() if package_of(m) == a for d in deps if package_of(d) == b)
        lines.append(f"    {a} -> {b}: " + "; ".join(why))
    return lines


def _format(cycles, graph, modules=None) -> str:
    out = []
    for cyc in cycles:
        out.append("  " + " -> ".join(cyc))
        if modules is not None:
            out.extend(_edge_report(graph, modules, cyc))
    return "\n".join(out)


def test_graph_sees_the_modules():
    modules = build_module_graph()
    assert f"{PKG}.sim.runner" in modules
    assert f"{PKG}.frames" in modules
    # Sanity check on edge extraction: the runner uses the control law.
    assert any(d.startswith(f"{PKG}.control") for d in modules[f"{PKG}.sim.runner"])


def test_find_cycles_reports_cycles():
    assert find_cycles({"a": {"b"}, "b": {"a"}}) == [["a", "b", "a"]]
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_type_checking_imports_are_ignored():
    tree = ast.parse(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from encircle.sim import log\n"
        "def f():\n"
        "    from encircle.viz import plots\n"
    )
    names = [n.module for n in _imports(tree) if isinstance(n, ast.ImportFrom)]
    assert "encircle.viz" in names
    assert "encircle.sim" not in names


def test_no_module_import_cycles():
    modules = build_module_graph()
    cycles = find_cycles(modules)
    assert not cycles, "module import cycles:\n" + _format(cycles, modules)


def test_no_package_import_cycles():
    modules = build_module_graph()
    packages = build_package_graph(modules)
    cycles = find_cycles(packages)
    assert not cycles, "package import cycles:\n" + _format(cycles, packages, modules)


def test_packages_follow_the_layering():
    modules = build_module_graph()
    packages = build_package_graph(modules)
    layer = {pkg: k for k, names in enumerate(LAYERS) for pkg in names}
    unplaced = sorted(set(packages) - set(layer))
    assert not unplaced, f"packages missing from LAYERS (place them in the layering): {unplaced}"
    upward = [(a, b) for a in sorted(packages) for b in sorted(packages[a]) if layer[b] >= layer[a]]
    assert not upward, "imports of a package from the same or a higher layer:\n" + "\n".join(
        line for a, b in upward for line in _edge_report(packages, modules, [a, b])
    )


def test_no_module_imports_the_package_root():
    """The root's lazy exports hide their modules from the graph, so the package must not use them."""
    files = {_module_name(p): p for p in (ROOT / PKG).rglob("*.py")}
    users = []
    for mod, path in sorted(files.items()):
        is_pkg = path.name == "__init__.py"
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and _resolve(mod, is_pkg, node) == PKG:
                names = [a.name for a in node.names if f"{PKG}.{a.name}" not in files and a.name != "__version__"]
                if names:
                    users.append(f"{mod}: from {PKG} import {', '.join(names)}")
    assert not users, "imports of the package root's lazy exports (import the defining module):\n" + "\n".join(users)
