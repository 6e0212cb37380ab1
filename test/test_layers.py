"""The package's architecture, checked from the source (``ast``), not from what happens to run.

Layers, lowest first: ``core < bag < nodes < suite < commands``. A module may import its own
layer and lower ones only; ``core`` never imports rclpy; there is no import cycle (module-level
or inside functions); no module is much over 500 lines.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from _paths import REPO

PACKAGE_DIR = REPO / "structctl_ros"
PACKAGE = "structctl_ros"
LAYERS = ("core", "bag", "nodes", "suite", "commands")
#: modules at the package root, by layer
ROOT_MODULES = {"__init__": "core", "cli": "commands"}
MAX_LINES = 520


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE_DIR.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE_DIR.rglob("*.py"))}


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return modules[name].name == "__init__.py"


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Modules of the package that ``name`` imports (anywhere in its source), and ``rclpy``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if _is_package(name, modules) else name.rpartition(".")[0]
    found: set[str] = set()

    def add(target: str) -> None:
        while target and target not in modules:
            target = target.rpartition(".")[0]   # `from pkg.mod import Class` -> pkg.mod
        if target and target != name:
            found.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "rclpy":
                    found.add("rclpy")
                elif alias.name.startswith(PACKAGE):
                    add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] == "rclpy":
                found.add("rclpy")
                continue
            if not mod.startswith(PACKAGE):
                continue
            for alias in node.names:   # `from pkg import module` imports the module
                sub = f"{mod}.{alias.name}"
                add(sub if sub in modules else mod)
    return found


def _layer(name: str) -> str:
    parts = name.split(".")
    if len(parts) == 1:
        return "core"
    if parts[1] in LAYERS:
        return parts[1]
    return ROOT_MODULES.get(parts[1], "unassigned")


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_every_module_has_a_layer(graph):
    assert not [m for m in graph if _layer(m) == "unassigned"]


def test_core_never_imports_rclpy(graph):
    offenders = sorted(m for m, deps in graph.items() if _layer(m) == "core" and "rclpy" in deps)
    assert not offenders


def test_no_import_from_a_higher_layer(graph):
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    offenders = sorted(f"{m} ({_layer(m)}) imports {d} ({_layer(d)})"
                       for m, deps in graph.items() for d in deps
                       if d != "rclpy" and rank[_layer(d)] > rank[_layer(m)])
    assert not offenders, "\n".join(offenders)


def test_no_import_cycle(graph):
    """Tarjan's strongly connected components over every import; a package's ``__init__``
    re-exporting its submodules is not a cycle with them (edges from a package to its own
    submodules are left out)."""
    edges = {m: {d for d in deps if d != "rclpy" and not d.startswith(m + ".")} for m, deps in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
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

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_no_module_over_the_size_limit():
    long = {str(p.relative_to(PACKAGE_DIR)): n for p in PACKAGE_DIR.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, long
