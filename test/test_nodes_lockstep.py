"""End to end, separate processes, lockstep: the live nodes reproduce the offline closed loop.

``structctl run CONFIG --lockstep`` starts plant_sim, estimator and controller as their own
processes; the plant's trace must equal ``simulate_closed_loop(scenario, design)`` to 1e-9
in y, u and x (the nodes add no numerical error and lose no sample).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from _node_helpers import REPO, Processes, run_cli


@pytest.fixture
def procs(tmp_path, ros_domain):
    p = Processes(tmp_path)
    yield p
    p.kill_all()


def _lockstep_run(procs, tmp_path, config: str, duration_s: float, *extra: str):
    run_dir = tmp_path / "run"
    code, out = run_cli(["run", str(REPO / config), "--lockstep", "--duration", str(duration_s),
                         "--run-dir", str(run_dir), "--json", *extra], procs)
    assert out, (procs.log_dir / "structctl.err").read_text()
    summary = json.loads(out)
    return code, summary, run_dir


@pytest.mark.parametrize("config,duration_s", [("config/two_mass.yaml", 1.5),
                                               ("config/ten_story_el_centro.yaml", 1.0)])
def test_lockstep_matches_offline_closed_loop(procs, tmp_path, config, duration_s):
    from structctl_ros.suite.processes import load_trace
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control.artifact import load_design

    code, summary, run_dir = _lockstep_run(procs, tmp_path, config, duration_s)
    assert summary["healthy"], summary["problems"]
    assert code == 0
    scenario = load_scenario(REPO / config)
    design = load_design(run_dir / "design.json")
    n = int(round(duration_s / scenario.dt_s))
    ref = simulate_closed_loop(scenario, design, n_steps=n)
    trace = load_trace(run_dir)
    assert trace["y"].shape == ref.y.shape and trace["u"].shape == ref.u.shape
    assert trace["x"].shape == ref.x.shape
    # the run is not trivial: the controller acted and the structure moved
    assert np.max(np.abs(ref.u)) > 0 and np.max(np.abs(ref.x)) > 0
    for key in ("y", "u", "x"):
        diff = np.max(np.abs(trace[key] - getattr(ref, key)))
        assert diff <= 1e-9, f"{key}: max |live - offline| = {diff:g}"
    assert summary["safety"]["lockstep_timeouts"] == 0
    assert summary["safety"]["controller_update_failures"] == 0
    assert all(v == 0 for v in summary["dropped"].values())
    # the summary compares against the uncontrolled structure under the same disturbance
    unc = simulate_closed_loop(scenario, None, n_steps=n)
    np.testing.assert_allclose(summary["response"]["peak_uncontrolled_m"], unc.peak_abs)
    np.testing.assert_allclose(summary["response"]["peak_m"], ref.peak_abs, rtol=1e-9, atol=0)


def test_direct_output_feedback_runs_without_estimator(procs, tmp_path):
    """``--no-estimator --law output_feedback``: u_k = sat(-G y_k) from the sensors directly."""
    from structctl_ros.suite.processes import load_trace
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control.artifact import save_design
    from structctl_ros.core.control.design import design_from_model
    from structctl_ros.core.control.registry import build_law
    from structctl_ros.core.control.runtime import Saturation
    from structctl_ros.core.scenario import design_arguments

    scenario = load_scenario(REPO / "config/two_mass.yaml")
    plant, kwargs = design_arguments(scenario)
    kwargs.update(method="lqr", extra_laws=["output_feedback"],
                  output_gain=np.array([[0.0, 200.0]]))
    design_path = save_design(design_from_model(plant, **kwargs), tmp_path / "dof.json")
    code, summary, run_dir = _lockstep_run(procs, tmp_path, "config/two_mass.yaml", 0.5,
                                           "--design", str(design_path), "--no-estimator",
                                           "--law", "output_feedback")
    assert summary["healthy"], summary["problems"]
    assert summary["nodes"] == ["controller", "plant_sim"]
    assert not (run_dir / "estimator.json").exists()
    trace = load_trace(run_dir)
    from structctl_ros.core.control.artifact import load_design

    law = build_law(load_design(design_path), "output_feedback")
    sat = Saturation(scenario.saturation_n)
    expected = np.array([sat.apply(np.array(law.update(0.0, y))) for y in trace["y"]])
    assert np.max(np.abs(expected)) > 0
    np.testing.assert_array_equal(trace["u"], expected)
