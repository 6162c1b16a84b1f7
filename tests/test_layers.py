"""The house stays easy to read: no import circles in src/mrcosim (issue 15, item 6).

Every ``import`` counts, also those inside functions: a lazy import hides a
circle from Python's loader, not from a reader. Two graphs must be acyclic:
the modules (``mrcosim.master.run`` ...), and the layers, where a layer is a
subpackage (``mrcosim.master``) or a top-level module (``mrcosim.build``), so
that each layer imports only what is below it.

The package root is the one exception, by design: it holds ``__version__``,
which every layer reads, and is the facade ``mrcosim.run`` on top of them all,
imported lazily in its ``__getattr__``. Its outgoing edges are checked to be
exactly that one (``test_the_root_only_fronts_the_run``) and then left out.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "mrcosim"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted((SRC / PACKAGE).rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports: ``from X import y`` counts as X.y where that is a module."""
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                head = base[:len(base) - (node.level - 1)]
                origin = ".".join(head + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            targets = [f"{origin}.{alias.name}" if f"{origin}.{alias.name}" in known else origin
                       for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:   # import a.b.c -> the deepest project module
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    graph = {name: _imports(name, path, known) for name, path in modules.items()}
    graph[PACKAGE] = set()   # the facade (module docstring)
    return graph


def test_the_root_only_fronts_the_run():
    """mrcosim/__init__.py imports nothing at import time and only master.run, lazily, for mrcosim.run."""
    path = SRC / PACKAGE / "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top_level = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert top_level == []
    assert _imports(PACKAGE, path, set(_modules())) == {"mrcosim.master.run"}


def _layer(module: str) -> str:
    return ".".join(module.split(".")[:2])


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` (as a path that returns to its start), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def _layers(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for module, targets in graph.items():
        # a package's __init__ may name its own modules; the package itself is no layer of its own
        if module == PACKAGE:
            continue
        out.setdefault(_layer(module), set()).update(
            _layer(t) for t in targets if t != PACKAGE and _layer(t) != _layer(module))
    return out


def test_the_graph_sees_lazy_and_relative_imports():
    """The checker itself: a function-level ``from .run import prepare`` is an edge."""
    graph = _graph()
    assert "mrcosim.master.cosim" in graph["mrcosim.master.run"]
    assert "mrcosim.master.run" in graph["mrcosim.master.cli"]   # imported inside cmd_run
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("level", ["module", "layer"])
def test_no_import_circle(level):
    graph = _graph()
    if level == "layer":
        graph = _layers(graph)
    circle = _cycle(graph)
    assert circle is None, f"{level} import circle: {' -> '.join(circle)}"
