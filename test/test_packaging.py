"""The package is a real ament_python package: colcon builds it and `ros2 run` finds the nodes.

`ros2 run structctl_ros <node>` resolves `<install>/structctl_ros/lib/structctl_ros/<node>`;
this test builds with colcon into a temporary workspace and runs each one with --help.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from _paths import REPO

sys.path.insert(0, str(REPO))


def _node_names() -> tuple[str, ...]:
    text = (REPO / "setup.py").read_text()
    namespace: dict = {}
    exec(compile(text.split("setup(", 1)[0], "setup.py", "exec"), namespace)  # NODES constant only
    return namespace["NODES"]


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "structctl_ros"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    for needed in ("rclpy", "std_msgs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs",
                   "std_srvs", "lifecycle_msgs"):
        assert needed in deps, needed


def test_setup_cfg_installs_scripts_where_ros2_run_looks():
    text = (REPO / "setup.cfg").read_text()
    assert "script_dir=$base/lib/structctl_ros" in text
    assert "install_scripts=$base/lib/structctl_ros" in text


@pytest.mark.slow
def test_colcon_build_installs_every_node(tmp_path):
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        pytest.fail(f"colcon not installed next to {sys.executable}")
    src = tmp_path / "ws" / "src" / "structctl_ros"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "bags", "out", "__pycache__", "*.egg-info",
        ".pytest_cache", ".hypothesis"))
    ws = tmp_path / "ws"
    env = dict(os.environ)
    build = subprocess.run(
        [str(colcon), "build", "--packages-select", "structctl_ros", "--event-handlers",
         "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    install = ws / "install" / "structctl_ros"
    lib = install / "lib" / "structctl_ros"
    site = next((install / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}"
    env["AMENT_PREFIX_PATH"] = f"{install}{os.pathsep}{env.get('AMENT_PREFIX_PATH', '')}"
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "structctl_ros").exists()
    assert (install / "share" / "structctl_ros" / "package.xml").exists()
    assert list((install / "share" / "structctl_ros" / "config").glob("*.yaml"))
    for node in _node_names() + ("structctl",):
        exe = lib / node
        assert exe.exists(), f"{exe} missing: ros2 run structctl_ros {node} would fail"
        result = subprocess.run([sys.executable, str(exe), "--help"], env=env, cwd=tmp_path,
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, f"{node} --help: {result.stderr[-2000:]}"
        assert "usage" in result.stdout.lower(), node


def test_make_setup_puts_the_commands_on_the_venv_path():
    """``make demo`` runs ``.venv/bin/structctl``: the editable install must put the console
    scripts next to the interpreter (not into ``lib/structctl_ros``, where setup.cfg sends
    colcon's)."""
    if not (REPO / ".venv").exists() or Path(sys.prefix).resolve() != (REPO / ".venv").resolve():
        pytest.skip("not running from the project's .venv (make setup)")
    for name in _node_names() + ("structctl",):
        assert (Path(sys.executable).parent / name).exists(), name


@pytest.mark.slow
def test_pip_install_gives_a_working_structctl(tmp_path):
    """``pip install .`` (a wheel build, as into any venv) installs ``bin/structctl`` that runs."""
    target = tmp_path / "site"
    build = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                            "--target", str(target), str(REPO)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    exe = target / "bin" / "structctl"
    assert exe.exists(), sorted(p.name for p in (target / "bin").iterdir()) if (target / "bin").exists() else target
    env = dict(os.environ, PYTHONPATH=str(target))
    result = subprocess.run([str(exe), "model", str(REPO / "config" / "two_mass.yaml"), "--json"], env=env,
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout), result.stdout[:500]
