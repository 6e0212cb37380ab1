"""The real ROS 2 command-line tools (``ros2 ...``, ``ros2 launch``) for tests, as subprocesses.

``make test`` installs them from ``../shared/ros2-cli`` when it exists; otherwise a ``ros2``
already on PATH (a ROS installation) is used; otherwise :func:`require_ros2` skips the test
with one clear reason. They are not a runtime dependency of the package.

:func:`colcon_workspace` builds the package once per test session with colcon into a
temporary workspace, so that ``ros2 run structctl_ros <node>`` and
``ros2 launch structctl_ros structctl.launch.py`` find it as a ROS user's workspace would.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from _paths import REPO

VENV_BIN = Path(sys.executable).parent

SKIP_REASON = ("the ROS 2 command-line tools are not installed: no ../shared/ros2-cli for "
               "`make test` to install and no `ros2` on PATH")


def ros2_executable() -> str | None:
    """Path of ``ros2``: next to this Python first, then on PATH."""
    local = VENV_BIN / "ros2"
    if local.exists():
        return str(local)
    return shutil.which("ros2")


def require_ros2() -> str:
    """Path of ``ros2``, or skip the calling test with :data:`SKIP_REASON`."""
    exe = ros2_executable()
    if exe is None:
        pytest.skip(SKIP_REASON)
    return exe


@dataclass(frozen=True)
class Workspace:
    """A colcon install of the package: the environment that ``source install/setup.bash`` gives."""

    root: Path
    install: Path
    env: dict

    def environment(self, **extra: str) -> dict:
        env = dict(self.env)
        env.update(extra)
        return env


def build_workspace(base: Path) -> Workspace:
    """``colcon build --packages-select structctl_ros`` of a copy of the repository under ``base``."""
    colcon = VENV_BIN / "colcon"
    if not colcon.exists():
        pytest.fail(f"colcon not installed next to {sys.executable}")
    src = base / "src" / "structctl_ros"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "bags", "out", "__pycache__", "*.egg-info",
        ".pytest_cache", ".hypothesis"))
    build = subprocess.run(
        [str(colcon), "build", "--packages-select", "structctl_ros", "--event-handlers", "console_direct-"],
        cwd=base, env=dict(os.environ), capture_output=True, text=True, timeout=600)
    if build.returncode != 0:
        pytest.fail("colcon build failed:\n" + build.stdout[-3000:] + build.stderr[-3000:])
    install = base / "install" / "structctl_ros"
    site = next((install / "lib").glob("python3*/site-packages"))
    env = dict(os.environ)
    # a sourced workspace: the installed package shadows the source tree
    env["PYTHONPATH"] = os.pathsep.join([str(site), *[p for p in env.get("PYTHONPATH", "").split(os.pathsep)
                                                       if p and Path(p).resolve() != REPO]])
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install), env.get("AMENT_PREFIX_PATH", sys.prefix)])
    env["PATH"] = os.pathsep.join([str(VENV_BIN), env.get("PATH", "")])
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return Workspace(root=base, install=install, env=env)


def run_ros2(ws_env: dict, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """``ros2 ARGS...`` to completion (a query: ``param get``, ``node list``, ``topic info``)."""
    exe = require_ros2()
    return subprocess.run([exe, *args], env=ws_env, capture_output=True, text=True, timeout=timeout_s)


def start_ros2(ws_env: dict, log: Path, *args: str) -> subprocess.Popen:
    """``ros2 ARGS...`` in the background (``launch``, ``run``), in its own process group,
    output to ``log``."""
    exe = require_ros2()
    out = open(log, "wb")  # noqa: SIM115 - closed by stop()
    proc = subprocess.Popen([exe, *args], env=ws_env, stdout=out, stderr=subprocess.STDOUT,
                            start_new_session=True)
    proc._structctl_log = out  # type: ignore[attr-defined]
    return proc


def stop(proc: subprocess.Popen, *, grace_s: float = 20.0) -> int | None:
    """SIGINT to the process group, then SIGKILL; returns the exit code (None if killed)."""
    code = proc.poll()
    if code is None:
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGKILL, 10.0)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                code = proc.wait(timeout=wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
    try:
        os.killpg(proc.pid, signal.SIGKILL)   # children that outlived their parent
    except (ProcessLookupError, PermissionError):
        pass
    log = getattr(proc, "_structctl_log", None)
    if log is not None:
        log.close()
    return code if code is not None else proc.poll()


def poll_ros2(ws_env: dict, args: list[str], done, *, timeout_s: float = 90.0) -> str:
    """Repeat the query ``ros2 ARGS...`` until ``done(stdout)`` holds (graph discovery takes
    a moment); returns the last output. Waits on the answer, never on a fixed time; the
    timeout only bounds a failing test."""
    import time

    deadline = time.monotonic() + timeout_s
    out = ""
    while True:
        result = run_ros2(ws_env, *args, timeout_s=60.0)
        out = result.stdout + result.stderr
        if done(out) or time.monotonic() > deadline:
            return out
