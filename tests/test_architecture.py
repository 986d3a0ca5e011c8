"""The module graph of trackcmp, deeptracking and baselines: no import circles, and thin commands.

The graph is read from the source with :mod:`ast` (nothing is imported): every ``import`` and
``from ... import`` statement, at module level or inside a function, relative ones resolved.  An
import of a package's submodule (``from pkg import sub``) is an arrow to that submodule; of any
other name, an arrow to the module that holds it.  Imports of other packages are left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("trackcmp", "deeptracking", "baselines")


def _modules() -> dict[str, Path]:
    """Every module of the packages, by dotted name (a package by its own name, for its __init__.py)."""
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _target(name: str, modules: dict[str, Path]) -> str | None:
    """The module that an import of ``name`` (a module, or a name inside one) reaches, if one of ours."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of ours that ``module`` imports, anywhere in its file."""
    is_package = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            names = [f"{origin}.{a.name}" for a in node.names]  # a submodule, or a name inside `origin`
        else:
            continue
        for name in names:
            target = _target(name, modules)
            if target is not None and target != module:
                out.add(target)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components (iterative), each sorted; only those of two or more modules."""
    index, low, on_stack, stack, comps, counter = {}, {}, set(), [], [], [0]

    def visit(root: str) -> None:
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        m = stack.pop()
                        on_stack.discard(m)
                        comp.append(m)
                        if m == node:
                            break
                    if len(comp) > 1:
                        comps.append(sorted(comp))
            elif child not in index:
                index[child] = low[child] = counter[0]
                counter[0] += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])

    for m in sorted(graph):
        if m not in index:
            visit(m)
    return comps


def _one_cycle(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """A shortest loop through the first module of a circle, ``a -> b -> ... -> a`` (breadth first)."""
    inside, start = set(comp), comp[0]
    came_from, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph[node] & inside):
                if child == start:
                    path = [node]
                    while came_from[path[-1]] is not None:
                        path.append(came_from[path[-1]])
                    return [*reversed(path), start]
                if child not in came_from:
                    came_from[child] = node
                    nxt.append(child)
        frontier = nxt
    return comp


def import_circles() -> list[str]:
    """Each circle of the graph as one line: its modules, and one loop through them."""
    graph = import_graph()
    return [f"{len(comp)} modules ({', '.join(comp)}): {' -> '.join(_one_cycle(graph, comp))}"
            for comp in _strongly_connected(graph)]


def test_the_graph_is_read():
    graph = import_graph()
    assert "trackcmp.cli" in graph and "deeptracking.train" in graph and "baselines.kalman" in graph
    assert "trackcmp.errors" in graph["trackcmp.cli"]  # a relative import, resolved


def test_no_import_circles():
    circles = import_circles()
    assert not circles, "import circles:\n" + "\n".join(circles)


SHARED_OPTIONS = "trackcmp.commands.options"  # the typer options several commands offer: not a command


def test_commands_import_neither_each_other_nor_the_cli():
    graph = import_graph()
    commands = {m for m in graph if m.startswith("trackcmp.commands.") and m != SHARED_OPTIONS}
    bad = [f"{m} imports {t}" for m in sorted(commands) for t in sorted(graph[m])
           if t == "trackcmp.cli" or (t in commands and t != m)]
    assert not bad, "\n".join(bad)


def test_the_cycle_finder_names_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _strongly_connected(graph) == [["a", "b", "c"]]
    assert _one_cycle(graph, ["a", "b", "c"]) == ["a", "b", "c", "a"]
