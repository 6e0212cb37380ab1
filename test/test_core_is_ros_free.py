"""House rule: structctl_ros.core never imports rclpy (directly or transitively)."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from _paths import REPO

CORE = REPO / "structctl_ros" / "core"
FORBIDDEN = ("rclpy", "rosidl_runtime_py", "launch", "launch_ros")


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_core_module_imports_ros():
    offenders = {
        str(path.relative_to(CORE)): sorted(_imported_roots(path) & set(FORBIDDEN))
        for path in CORE.rglob("*.py")
    }
    offenders = {name: mods for name, mods in offenders.items() if mods}
    assert not offenders, f"core modules importing ROS: {offenders}"


def test_importing_every_core_module_does_not_load_rclpy():
    modules = sorted(
        "structctl_ros." + ".".join(path.relative_to(CORE.parent).with_suffix("").parts)
        for path in CORE.rglob("*.py")
    )
    modules = [m.removesuffix(".__init__") for m in modules]
    code = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy',))\n"
        "print(','.join(loaded))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=CORE.parents[1], check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "", f"rclpy loaded by core: {result.stdout}"
