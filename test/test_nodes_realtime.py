"""Real time at 1 kHz for ~2.5 s, separate processes: the loop runs and reports its timing.

No timing thresholds: the figures must be present, finite and consistent with the counts.
"""
from __future__ import annotations

import json
import math

import pytest

from _node_helpers import REPO, Processes, read_json, run_cli


@pytest.fixture
def procs(tmp_path, ros_domain):
    p = Processes(tmp_path)
    yield p
    p.kill_all()


def test_realtime_loop_reports_timing(procs, tmp_path):
    run_dir = tmp_path / "run"
    plot = tmp_path / "response.png"
    code, out = run_cli(["run", str(REPO / "config/two_mass.yaml"), "--duration", "2.5",
                         "--run-dir", str(run_dir), "--json", "--plot", str(plot)], procs)
    assert out, (tmp_path / "structctl.err").read_text()
    summary = json.loads(out)
    assert summary["n_steps"] == 2500 and not summary["lockstep"]
    # every node ran and wrote its final statistics; the plant finished all samples
    plant = read_json(run_dir / "plant_sim.json")["stats"]
    assert plant["done"] is True and plant["samples"] == 2500
    for node in ("estimator", "controller"):
        stats = read_json(run_dir / f"{node}.json")["stats"]
        assert stats["commands" if node == "controller" else "updates"] > 0
        assert math.isfinite(stats["compute_s_p99"]) and stats["compute_s_p99"] > 0
    timing = summary["timing"]
    for key in ("latency_s_p50", "latency_s_p99", "latency_s_max", "period_s_mean", "period_s_std",
                "period_s_max"):
        assert timing[key] is not None and math.isfinite(timing[key]), key
    assert 0 < timing["latency_s_p50"] <= timing["latency_s_p99"] <= timing["latency_s_max"]
    assert timing["period_s_mean"] > 0 and timing["period_s_std"] >= 0
    assert isinstance(timing["deadline_misses"], int) and timing["deadline_misses"] >= 0
    assert plant["period_s_count"] == 2500  # n + 1 ticks: open sample 0 .. close sample n-1
    assert plant["latency_s_count"] > 0
    # the trace holds the per-sample arrival of each answering command (the bench's latency)
    import numpy as np

    with np.load(run_dir / "trace.npz") as trace:
        pub, cmd = trace["publish_wall_ns"], trace["command_wall_ns"]
    answered = cmd > 0
    assert int(answered.sum()) == plant["latency_s_count"]
    assert np.all(cmd[answered] > pub[answered])
    assert abs(float(np.max(cmd[answered] - pub[answered])) / 1e9 - timing["latency_s_max"]) < 1e-6
    # the exit code and the verdict agree with the safety counters
    safe_mode = summary["safety"]["command_timeouts"] or summary["safety"]["controller_update_failures"]
    assert summary["healthy"] == (not summary["problems"])
    assert bool(safe_mode) == any("safe mode" in p for p in summary["problems"])
    assert (code == 0) == summary["healthy"]
    assert summary["effort"]["peak_n"][0] > 0
    assert plot.stat().st_size > 0


def _fifo_allowed() -> bool:
    """Whether this machine lets us use SCHED_FIFO at all (tried on a child process)."""
    import subprocess
    import sys

    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def _policies(pid: int) -> dict[int, tuple[int, int]]:
    import os

    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = (os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority)
        except OSError:  # thread ended meanwhile
            pass
    return out


def test_realtime_priority_covers_hot_loop_dds_and_executor_threads(procs, tmp_path):
    """``realtime_priority`` P: once active, EVERY thread of the node process runs SCHED_FIFO --
    the hot loop and the DDS threads at P, the executor (main) thread at P - 1 (it shares the
    GIL with the hot loop: time-shared, it would be a priority inversion)."""
    import os
    import time

    priority = 30
    proc = procs.node("plant_sim", {"config_file": str(REPO / "config/two_mass.yaml"),
                                    "realtime_priority": priority, "wait_for": "nobody"}, autostart=True)
    main_policy = (os.SCHED_FIFO, priority - 1) if _fifo_allowed() else None
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and proc.poll() is None:
        policies = _policies(proc.pid)
        if main_policy is None or policies.get(proc.pid) == main_policy:
            break
        time.sleep(0.05)  # polling /proc: there is no topic to wait on for a scheduling policy
    assert proc.poll() is None, procs.log("plant_sim")
    if main_policy is None:  # not permitted here: the node must say so, not pretend
        assert "hot loop scheduling not applied" in procs.log("plant_sim")
        return
    policies = _policies(proc.pid)
    assert policies.pop(proc.pid) == main_policy
    assert len(policies) >= 3, policies  # the hot loop plus the middleware's threads
    assert set(policies.values()) == {(os.SCHED_FIFO, priority)}, policies
