"""``ros2 launch structctl_ros structctl.launch.py`` under the real ROS 2 tools, as a user runs it.

The package is built with colcon (``colcon_ws``); every test drives ``ros2 launch`` (and
``ros2 run`` / ``ros2 node list``) as subprocesses on its own ROS_DOMAIN_ID, localhost only,
and waits on events -- a log line, a process exit -- with generous upper bounds.

A lockstep run is deterministic: the plant's trace must equal the offline closed loop
``simulate_closed_loop(scenario, design)`` of the design the launch used (to 1e-9), which
proves that the launch composes the same run as ``structctl run`` (params, law, duration).
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from _ros2_tools import run_ros2, start_ros2, stop

from _paths import REPO

LAUNCH = ("launch", "structctl_ros", "structctl.launch.py")
README_LINE = "ros2 launch structctl_ros structctl.launch.py lockstep:=true duration:=2"
DEFAULT_CONFIG = REPO / "config" / "ten_story_el_centro.yaml"
SUITE = ("estimator", "controller", "plant_sim", "supervisor")
RUN_S = 240.0     # upper bound for a short launch run on a loaded 2-core machine
STARTED = re.compile(r"\[(\w+)-\d+\]: process started with pid \[(\d+)\]")


@pytest.fixture
def env(colcon_ws, ros_domain, tmp_path) -> dict:
    """The sourced workspace on this test's domain; temporary run dirs and ROS logs in tmp_path."""
    return colcon_ws.environment(ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                                 ROS_LOG_DIR=str(tmp_path / "ros_log"), TMPDIR=str(tmp_path))


def _launch_to_end(env: dict, log: Path, *args: str,
                   timeout_s: float = RUN_S) -> tuple[int | None, str, list[str]]:
    """``ros2 launch`` the suite with ``args``; once it exits by itself: (exit code, log, the
    processes it started that were still alive when it exited)."""
    proc = start_ros2(env, log, *LAUNCH, *args)
    survivors: list[str] = []
    try:
        code = proc.wait(timeout=timeout_s)
        survivors = _survivors(log.read_text(errors="replace"))
    except subprocess.TimeoutExpired:
        code = None
    finally:
        stop(proc)
    return code, log.read_text(errors="replace"), survivors


def _wait_for_line(proc: subprocess.Popen, log: Path, pattern: str, timeout_s: float = RUN_S) -> str:
    """The log so far, once it holds ``pattern``; fails if launch exits first or the bound passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace")
        if re.search(pattern, text):
            return text
        if proc.poll() is not None:
            pytest.fail(f"launch exited with {proc.returncode} before {pattern!r}:\n{text[-4000:]}")
        time.sleep(0.1)
    pytest.fail(f"no {pattern!r} within {timeout_s:g} s:\n{log.read_text(errors='replace')[-4000:]}")


def _started(text: str) -> dict[str, int]:
    """Process name -> pid of every process launch started (its ``process started`` lines)."""
    return {name: int(pid) for name, pid in STARTED.findall(text)}


def _survivors(text: str) -> list[str]:
    """The processes of :func:`_started` that are still alive."""
    alive = []
    for name, pid in _started(text).items():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        alive.append(name)
    return alive


def _assert_healthy_lockstep_run(run_dir: Path, config: Path, design_file: Path, duration_s: float) -> None:
    """The supervisor disarmed at ``plant done`` without a fault, and the live trace is the
    offline closed loop of ``design_file`` on ``config`` over ``duration_s``."""
    from structctl_ros.suite.processes import load_trace
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control.artifact import load_design

    sup = json.loads((run_dir / "supervisor.json").read_text())
    st = sup["stats"]
    assert sup["failure"] is None
    assert (st["supervisor_state"], st["state_reason"], st["faults_total"]) == ("disarmed", "plant done", 0)
    scenario = load_scenario(config)
    n = int(round(duration_s / scenario.dt_s))
    assert json.loads((run_dir / "plant_sim.json").read_text())["stats"]["samples"] == n
    ref = simulate_closed_loop(scenario, load_design(design_file), n_steps=n)
    trace = load_trace(run_dir)
    assert np.max(np.abs(ref.u)) > 0 and np.max(np.abs(ref.x)) > 0   # the controller acted
    for key in ("y", "u", "x"):
        assert trace[key].shape == getattr(ref, key).shape, key
        diff = np.max(np.abs(trace[key] - getattr(ref, key)))
        assert diff <= 1e-9, f"{key}: max |live - offline| = {diff:g}"


@pytest.mark.ros
@pytest.mark.slow
def test_readme_line_runs_to_plant_done_and_exits_0(env, tmp_path):
    """Default scenario, design made at launch: runs to ``plant done``, launch exits by itself."""
    from structctl_ros.core.control.from_scenario import design_for_scenario
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control.artifact import load_design

    code, text, survivors = _launch_to_end(env, tmp_path / "launch.log", *README_LINE.split()[4:])
    assert code == 0, text[-4000:]
    assert "done after" in text and "run ended: exiting with code 0 (healthy)" in text
    run_dir = Path(re.search(r"run dir (\S+)", text).group(1))
    assert run_dir.parent == tmp_path   # a fresh temporary run dir (TMPDIR)
    _assert_healthy_lockstep_run(run_dir, DEFAULT_CONFIG, run_dir / "design.json", duration_s=2.0)
    # the design made at launch is the one `structctl run` makes from the same scenario
    made, cli = load_design(run_dir / "design.json"), design_for_scenario(load_scenario(DEFAULT_CONFIG))
    assert made.default_law == cli.default_law
    np.testing.assert_allclose(made.gains[made.default_law], cli.gains[cli.default_law], rtol=1e-12, atol=0)
    # every node process of the suite ended (launch shut them down after the supervisor)
    assert set(_started(text)) == set(SUITE)
    assert survivors == []


@pytest.mark.ros
@pytest.mark.slow
def test_explicit_config_and_design_from_structctl_design(env, tmp_path):
    """``config:=``, ``design_file:=`` (from ``structctl design``) and ``bag:=``: the bag holds
    every message of the run (lockstep: one sensors / estimate / command / applied per sample)."""
    from rosbags.highlevel import AnyReader

    from structctl_ros.core.scenario import load_scenario

    config = REPO / "config" / "two_mass.yaml"
    design = tmp_path / "design.json"
    made = run_ros2(env, "run", "structctl_ros", "structctl", "design", str(config), "-o", str(design),
                    timeout_s=RUN_S)
    assert made.returncode == 0, made.stdout[-2000:] + made.stderr[-2000:]
    run_dir = tmp_path / "run"
    code, text, _ = _launch_to_end(env, tmp_path / "launch.log", f"config:={config}", f"design_file:={design}",
                                "lockstep:=true", "duration:=0.5", f"run_dir:={run_dir}",
                                f"bag:={run_dir / 'bag'}")
    assert code == 0, text[-4000:]
    assert not (run_dir / "design.json").exists()   # the given design, none made at launch
    _assert_healthy_lockstep_run(run_dir, config, design, duration_s=0.5)
    with AnyReader([run_dir / "bag"]) as reader:
        counts = Counter(conn.topic for conn, _, _ in reader.messages())
    n = int(round(0.5 / load_scenario(config).dt_s))
    per_sample = ("/sensors", "/estimate", "/command", "/applied", "/clock")
    assert {t: counts[t] for t in per_sample} == dict.fromkeys(per_sample, n)
    assert counts["/plant_done"] == 1


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("args,argument,detail", [
    (("use_estimator:=false",), "use_estimator", "law 'lqr' feeds back the state estimate"),
    (("config:=/nonexistent/scenario.yaml",), "config", "expected an existing scenario YAML file"),
    (("lockstep:=true", "duration:=99"), "duration", "outside (0, 30]"),
    (("design_file:={other_design}",), "design_file", "was made for config sha256"),
], ids=["state_law_without_estimator", "missing_config", "duration_too_long", "design_of_another_config"])
def test_bad_arguments_fail_at_launch_with_one_line(env, tmp_path, args, argument, detail):
    """Rejected before any node starts: non-zero exit, one error line naming the argument."""
    if any("{other_design}" in a for a in args):   # a design of another scenario than the default
        from structctl_ros.core.control.from_scenario import design_for_scenario
        from structctl_ros.core.scenario import load_scenario
        from structctl_ros.core.control.artifact import save_design

        other = tmp_path / "two_mass_design.json"
        save_design(design_for_scenario(load_scenario(REPO / "config" / "two_mass.yaml")), other)
        args = tuple(a.format(other_design=other) for a in args)
    run_dir = tmp_path / "run"
    code, text, _ = _launch_to_end(env, tmp_path / "launch.log", *args, f"run_dir:={run_dir}", timeout_s=120.0)
    assert code not in (0, None), text[-4000:]
    errors = [line for line in text.splitlines() if "[ERROR]" in line]
    assert len(errors) == 1, text[-4000:]
    assert f"launch argument '{argument}'" in errors[0] and detail in errors[0], errors[0]
    assert not STARTED.search(text)
    assert not run_dir.exists()


@pytest.mark.ros
@pytest.mark.slow
def test_killing_the_supervisor_shuts_the_launch_down(env, tmp_path):
    log = tmp_path / "launch.log"
    proc = start_ros2(env, log, *LAUNCH, "duration:=20", f"run_dir:={tmp_path / 'run'}")   # real time
    code, survivors = None, []
    try:
        text = _wait_for_line(proc, log, r"\[supervisor\]: state running")
        os.kill(_started(text)["supervisor"], signal.SIGKILL)
        code = proc.wait(timeout=120.0)
        survivors = _survivors(text)
    except subprocess.TimeoutExpired:
        pass
    finally:
        stop(proc)
    text = log.read_text(errors="replace")
    assert code not in (0, None), text[-4000:]   # None: launch kept running
    assert "supervisor was killed by signal 9" in text
    assert "done after" not in text   # shut down mid-run, not at the end of the 20 s
    assert survivors == []


@pytest.mark.ros
@pytest.mark.slow
def test_node_list_shows_each_suite_node_once(env, tmp_path):
    log = tmp_path / "launch.log"
    # real time, the config's whole 30 s: room for the listings below (stopped after them)
    proc = start_ros2(env, log, *LAUNCH, "duration:=30", f"run_dir:={tmp_path / 'run'}")
    try:
        _wait_for_line(proc, log, r"\[supervisor\]: state running")
        # a listing spins for a fixed time: on a loaded machine one node's discovery can take
        # longer, so list again until every suite node has been discovered
        for _ in range(8):
            listed = run_ros2(env, "node", "list", "--no-daemon", "--spin-time", "3")
            assert proc.poll() is None, "launch ended while the nodes were listed"
            if listed.returncode != 0 or all(f"/{n}" in listed.stdout.split() for n in SUITE):
                break
    finally:
        stop(proc)
    assert listed.returncode == 0, listed.stderr
    names = listed.stdout.split()   # (plus launch's own launch_ros_<pid> node)
    assert {n: names.count(f"/{n}") for n in SUITE} == {n: 1 for n in SUITE}, listed.stdout
    assert len(names) == len(set(names)), listed.stdout
    assert "exact name" not in listed.stdout + listed.stderr, listed.stderr   # ros2node's duplicate warning


@pytest.mark.ros
@pytest.mark.slow
def test_ctrl_c_in_a_terminal_stops_every_node_cleanly(env, tmp_path):
    """Ctrl-C in a terminal sends SIGINT to the whole process group -- launch and every node --
    and launch forwards one more: each node still stops cleanly and writes its final stats."""
    log, run_dir = tmp_path / "launch.log", tmp_path / "run"
    proc = start_ros2(env, log, *LAUNCH, "duration:=20", f"run_dir:={run_dir}")   # real time
    code = None
    try:
        _wait_for_line(proc, log, r"\[supervisor\]: state running")
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=120.0)
    except subprocess.TimeoutExpired:
        pass
    finally:
        stop(proc)
    text = log.read_text(errors="replace")
    assert code == 0, text[-4000:]
    clean = set(re.findall(r"\[(\w+)-\d+\]: process has finished cleanly", text))
    assert clean == set(SUITE), text[-4000:]
    for node in SUITE:
        assert json.loads((run_dir / f"{node}.json").read_text())["node"] == node


def test_readme_shows_the_verified_launch_line():
    assert README_LINE in (REPO / "README.md").read_text(), f"README.md should show `{README_LINE}`"
