"""The layout rules of docs/DESIGN.md ("Layout"), checked on the source with ``ast``:

- no module of solvers/, problems/, bench/ is over ``MAX_LINES`` lines, except those in
  ``LONG_MODULES`` (each with its reason; an entry that is no longer needed fails too);
- imports go one way: solvers (bottom) <- problems <- bench (top); a module never imports
  a layer above its own;
- no import cycle among the project's modules.

Imports are read wherever they are written (module level, in functions, under
``TYPE_CHECKING``): a deferred import is still a dependency. ``from a.b import c`` is an
import of the module ``a.b.c`` if there is one, else of ``a.b``; a package's ``__init__``
is not counted as imported by its submodules (Python runs it, but a package that imports
its own submodules to re-export them is no cycle).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("solvers", "problems", "bench")  # bottom to top
MAX_LINES = 500

#: path -> why it may be longer than MAX_LINES; remove an entry once its module is split
LONG_MODULES: dict[str, str] = {}

#: import cycles being broken elsewhere, each as the set of its modules, with the reason
KNOWN_CYCLES: dict[frozenset[str], str] = {}


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the three layers."""
    out = {}
    for layer in LAYERS:
        for path in sorted((REPO / layer).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[int, str, str]]:
    """(line, imported project module, the import as written) for every import in a module."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _known(alias.name)
                if target:
                    out.append((node.lineno, target, f"import {alias.name}"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            text = f"from {'.' * node.level}{node.module or ''} import {', '.join(a.name for a in node.names)}"
            for alias in node.names:
                target = _known(f"{source}.{alias.name}") if f"{source}.{alias.name}" in MODULES else _known(source)
                if target:
                    out.append((node.lineno, target, text))
    return out


def _known(dotted: str) -> str | None:
    """The project module ``dotted`` names (its longest prefix that is one), or None."""
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in MODULES:
            return ".".join(parts[:n])
    return None


def _graph() -> dict[str, set[str]]:
    return {m: {t for _, t, _ in _imports(m, p) if t != m} for m, p in MODULES.items()}


def _rel(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


def test_no_module_is_too_long():
    long = {_rel(p): len(p.read_text().splitlines()) for p in MODULES.values()}
    bad = [f"{path}: {n} lines" for path, n in sorted(long.items()) if n > MAX_LINES and path not in LONG_MODULES]
    assert not bad, (f"modules over {MAX_LINES} lines (split them, or add them to LONG_MODULES with a reason):\n"
                     + "\n".join(bad))


def test_the_long_module_list_is_current():
    long = {_rel(p): len(p.read_text().splitlines()) for p in MODULES.values()}
    stale = [f"{path} ({'gone' if path not in long else f'{long[path]} lines'})"
             for path in LONG_MODULES if long.get(path, 0) <= MAX_LINES]
    assert not stale, "LONG_MODULES entries no longer needed (remove them):\n" + "\n".join(stale)


def test_imports_go_one_way():
    bad = []
    for name, path in MODULES.items():
        own = LAYERS.index(name.split(".")[0])
        for line, target, text in _imports(name, path):
            if LAYERS.index(target.split(".")[0]) > own:
                bad.append(f"{_rel(path)}:{line}: {text}  ({name.split('.')[0]} must not import {target.split('.')[0]})")
    assert not bad, "imports up the layers (solvers <- problems <- bench):\n" + "\n".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[tuple[frozenset[str], list[str]]]:
    """(its modules, one cycle through them: a list of modules, the first repeated at the end)
    per strongly connected component of more than one module, or of one that imports itself
    (Tarjan)."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                comps.append(comp)

    import sys

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for v in sorted(graph):
            if v not in index:
                connect(v)
    finally:
        sys.setrecursionlimit(limit)
    return [(frozenset(comp), _one_cycle(graph, comp)) for comp in comps]


def _one_cycle(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle through the component's first module (breadth-first, inside it)."""
    start = min(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return path[::-1] + [start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)


def test_no_import_cycle():
    cycles = [c for comp, c in _cycles(_graph()) if comp not in KNOWN_CYCLES]
    assert not cycles, "import cycles among the project's modules:\n" + "\n".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("cycle", [pytest.param(c, id=" <-> ".join(sorted(c)), marks=pytest.mark.xfail(
    strict=True, reason=why)) for c, why in KNOWN_CYCLES.items()])
def test_known_cycle_is_broken(cycle):
    """Each known cycle, expected to fail until it is broken (then remove it from KNOWN_CYCLES)."""
    assert not [c for comp, c in _cycles(_graph()) if cycle <= comp], f"still a cycle: {sorted(cycle)}"
