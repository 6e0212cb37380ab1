"""LIVE lockstep run of the nonlinear double pendulum (LQR + Kalman-Bucy on its linearization):
the node chain must reproduce the offline reference ``simulate_closed_loop`` to 1e-9."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from _paths import REPO

CONFIG = REPO / "config/double_pendulum_lqr.yaml"


def test_live_nonlinear_double_pendulum_matches_offline(ros_domain, tmp_path):
    from structctl_ros.suite.processes import load_trace
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control.artifact import load_design

    run_dir = tmp_path / "run"
    env = dict(os.environ, AMENT_PREFIX_PATH=os.environ.get("AMENT_PREFIX_PATH", sys.prefix), PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "structctl_ros.cli", "run", str(CONFIG), "--lockstep",
                           "--duration", "2", "--run-dir", str(run_dir), "--json"],
                          capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    assert summary["healthy"], summary.get("problems")
    sc = load_scenario(CONFIG)
    trace = load_trace(run_dir)
    n = int(round(2.0 / sc.dt_s))
    assert trace["u"].shape[0] == n
    ref = simulate_closed_loop(sc, load_design(run_dir / "design.json"), n_steps=n)
    # the live plant is the nonlinear one, started from the configured offset
    np.testing.assert_allclose(trace["x"][0], [0.1, -0.1, 0.0, 0.0], atol=0)
    for key, offline in (("y", ref.y), ("u", ref.u), ("x", ref.x)):
        assert np.max(np.abs(trace[key] - offline)) <= 1e-9, key
    angles = trace["x"][:, :2]
    assert np.max(np.abs(angles[-50:])) < 0.3 * np.max(np.abs(angles[:50]))
