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
    # the exit code and the verdict agree with the safety counters
    safe_mode = summary["safety"]["command_timeouts"] or summary["safety"]["controller_update_failures"]
    assert summary["healthy"] == (not summary["problems"])
    assert bool(safe_mode) == any("safe mode" in p for p in summary["problems"])
    assert (code == 0) == summary["healthy"]
    assert summary["effort"]["peak_n"][0] > 0
    assert plot.stat().st_size > 0
