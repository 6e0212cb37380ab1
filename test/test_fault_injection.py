"""Fault injection with real processes and real signals (issue "Fault tolerance").

The suite runs on ``config/two_mass.yaml`` (1 kHz sample rate) with a SLOWED plant:
``realtime_factor = dt / WALL_PERIOD_S``, i.e. one sample period = 50 ms of wall time, so
that "5 sample periods" (250 ms) is meaningful on a loaded 2-core machine where a Python
process is easily descheduled for tens of milliseconds. The supervisor watches topic
freshness with ``stale_after_periods = 3`` and polls every half period.

Each test prints its figures (detection delay in s and periods, periods until the plant
applied the zero command, peak response, commands lost, recovery time) and writes them to
``<tmp>/figures.json``. The only thresholds are the physical ones of the issue: detection
within 5 sample periods, the safe (zero) command applied within the plant's command
timeout (``command_timeout_periods = 5``; the plant zeroes a command older than that, so
at the latest in period timeout + 1 after the last command the plant applied -- seen in its
``applied`` force, since the probe can miss a command in flight at a SIGKILL), a bounded response
(finite, peak <= 2x the uncontrolled peak over the same samples: zero force is the
passive uncontrolled structure).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from structctl_ros.suite.drills import (Drill, detection, drill_kill_restart, drill_stall,  # noqa: E402
                                  write_figures)

from _paths import REPO  # noqa: E402

CONFIG = REPO / "config" / "two_mass.yaml"
WALL_PERIOD_S = 0.05
DETECT_PERIODS = 5          # the issue: detected within 5 sample periods
TIMEOUT_PERIODS = 5         # plant command_timeout_periods


@pytest.fixture
def drill(tmp_path, ros_domain):
    d = Drill(CONFIG, tmp_path / "run", wall_period_s=WALL_PERIOD_S, command_timeout_periods=TIMEOUT_PERIODS)
    d.start()
    yield d
    d.close()


def _report(tmp_path: Path, name: str, figures: dict) -> None:
    print(f"\n{name}: " + json.dumps(figures, indent=1, default=str))
    write_figures(tmp_path / "figures.json", {name: figures, "wall_period_s": WALL_PERIOD_S,
                                              "sample_rate_hz": 1000.0,
                                              "wall_rate_hz": 1.0 / WALL_PERIOD_S})


def _check_held_safe(fig: dict, drill) -> None:
    assert fig["detected"], drill.log_tail()
    assert fig["detection_periods"] <= DETECT_PERIODS, fig
    assert fig["safe_applied"], fig
    assert fig["safe_after_periods"] <= TIMEOUT_PERIODS + 1, fig
    assert fig["bounded"], fig


@pytest.mark.parametrize("node", ["controller", "estimator"])
def test_sigkill_and_restart(drill, tmp_path, node):
    drill.wait_running(min_k=150)   # past the impulse (t = 0.1 s): the structure is moving
    fig = drill_kill_restart(drill, node)
    _report(tmp_path, f"sigkill_{node}", fig)
    _check_held_safe(fig, drill)
    assert fig["recovered"], drill.log_tail()
    assert drill.probe.state() == "running"
    for other in ("plant_sim", "supervisor", *({"controller", "estimator"} - {node})):
        assert drill.alive(other), other


def test_sigkill_plant(drill, tmp_path):
    """Plant gone: estimator and controller stop commanding, report, and stay alive."""
    p = drill.probe
    drill.wait_running(min_k=150)
    t0 = drill.signal("plant_sim", signal.SIGKILL)
    k_last = p.last_k()
    fig = {"injected": "SIGKILL plant_sim", "at_sample": k_last}
    fig |= detection(p, t0, ("sensors", "plant_sim"), drill.dt_s, WALL_PERIOD_S)
    n_before = len(p.samples["command"])
    # the controller and estimator keep reporting (two more heartbeats each)
    beats = {n: p.diagnostics[n].t_s for n in ("controller", "estimator")}
    p.wait(lambda: all(p.diagnostics[n].t_s > beats[n] + 1.0 for n in beats), "heartbeats after the kill")
    late = [p.k(st) for _, st, u in p.samples["command"][n_before:] if any(v != 0 for v in u)]
    fig["commands_after_kill_beyond_last_sample"] = sum(1 for k in late if k > k_last)
    fig["supervisor_state"] = p.state()
    fig["controller_diag"] = p.diag("controller").get("state")
    fig["estimator_diag"] = p.diag("estimator").get("state")
    _report(tmp_path, "sigkill_plant", fig)
    assert fig["detected"] and fig["detection_periods"] <= DETECT_PERIODS, fig
    assert fig["commands_after_kill_beyond_last_sample"] == 0
    assert fig["supervisor_state"] == "safe_mode"
    for node in ("controller", "estimator", "supervisor"):
        assert drill.alive(node), node


@pytest.mark.parametrize("node", ["estimator", "controller"])
def test_sigstop_stall_detected_and_recovered(drill, tmp_path, node):
    drill.wait_running(min_k=150)
    fig = drill_stall(drill, node, stall_periods=20)
    _report(tmp_path, f"sigstop_{node}", fig)
    _check_held_safe(fig, drill)
    assert fig["recovered"], drill.log_tail()


def test_sigkill_recorder_bag_recovers(tmp_path, ros_domain):
    """Recorder killed mid-run: the bag opens after ``structctl bag recover`` and holds every
    sample from its first up to its last flushed chunk, without gaps; the structure stays controlled."""
    from structctl_ros.bag.reader import BagReader

    bag = tmp_path / "bag"
    d = Drill(CONFIG, tmp_path / "run", wall_period_s=0.02, bag_dir=bag, recorder_chunk_bytes=8 * 1024)
    d.start()
    try:
        d.wait_running(min_k=200)
        t0 = d.signal("recorder", signal.SIGKILL)
        k_kill = d.probe.last_k()
        fig = {"injected": "SIGKILL recorder", "at_sample": k_kill}
        fig |= detection(d.probe, t0, ("recorder",), d.dt_s, 0.02)
        d.wait_periods(5)
        fig["supervisor_state"] = d.probe.state()
    finally:
        d.close()
    proc = subprocess.run([sys.executable, "-m", "structctl_ros.cli", "bag", "recover", str(bag), "--json"],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    fig["recover_exit"] = proc.returncode
    assert proc.returncode == 0, proc.stderr[-2000:]
    reader = BagReader(bag)
    stamps = sorted(m.publish_time_ns for m in reader.messages(topics=["/sensors"]))
    ks = [int(round(s / (d.dt_s * 1e9))) for s in stamps]
    fig["recovered_sensor_samples"] = len(ks)
    fig["sensor_samples_lost_at_kill"] = k_kill + 1 - len(ks)
    _report(tmp_path, "sigkill_recorder", fig)
    assert ks and ks == list(range(ks[0], ks[0] + len(ks))), "recovered samples must be contiguous"
    assert fig["supervisor_state"] == "running"   # a lost recorder is no reason for safe mode
