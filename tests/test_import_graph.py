"""The import graph of vsensor_env has no cycle, function-level imports included.

Every ``import`` and ``from ... import`` anywhere in a module (top level, inside functions and
methods) is an edge; imports under ``if TYPE_CHECKING:`` never run and are left out. An edge
into a package also runs its ``__init__``, so ``a -> b.c`` adds the edges ``a -> b`` and
``a -> b.c``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import vsensor_env

ROOT = Path(vsensor_env.__file__).parent
PACKAGE = "vsensor_env"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """Every vsensor_env module ``module`` imports, at any depth, outside TYPE_CHECKING."""
    out: set[str] = set()
    base = module if is_package else module.rpartition(".")[0]

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.rsplit(".", node.level - 1)[0] if node.level > 1 else base
                target = f"{anchor}.{node.module}" if node.module else anchor
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names)  # submodules imported by name
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def import_graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        targets = _imports(ast.parse(path.read_text()), name, path.name == "__init__.py")
        # A module's own packages are initialised before it runs: importing them is no edge.
        parts = name.split(".")
        ancestors = {".".join(parts[:i]) for i in range(1, len(parts) + 1)}
        edges: set[str] = set()
        for t in targets:
            # Importing a.b.c runs a/__init__, a/b/__init__ and then a.b.c.
            parts = t.split(".")
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                if prefix in files and prefix not in ancestors:
                    edges.add(prefix)
        graph[name] = edges
    return graph


def _path(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """One closed path through a strongly connected component, for the message."""
    members, start = set(comp), comp[0]
    seen, path, node = {start}, [start], start
    while True:
        nxt = sorted(graph[node] & members)
        back = [w for w in nxt if w == start]
        if back and len(path) > 1:
            return [*path, start]
        fresh = [w for w in nxt if w not in seen]
        node = fresh[0] if fresh else nxt[0]
        if node in seen:
            return [*path[path.index(node) :], node]
        seen.add(node)
        path.append(node)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert "vsensor_env.envs.fourbar_v0" in graph and len(graph) > 50  # the walk found the code
    cycles = [" -> ".join(_path(graph, c)) for c in _cycles(graph)]
    assert not cycles, "import cycles (function-level imports included):\n" + "\n".join(cycles)


def test_the_graph_sees_function_level_and_relative_imports_and_skips_type_checking():
    code = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    import vsensor_env.sensors.kalman\n"
        "def f():\n    from vsensor_env.machine import files\n"
        "    from ..physics import motion\n"
    )
    got = _imports(ast.parse(code), "vsensor_env.envs.x", False)
    assert {"vsensor_env.machine.files", "vsensor_env.physics.motion"} <= got
    assert "vsensor_env.sensors.kalman" not in got
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
