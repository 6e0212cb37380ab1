"""Lagrangian structures in the scenario layer: linearized state space, nonlinear plant,
offline closed loop on the nonlinear double pendulum, ``structctl model`` for model files."""
from __future__ import annotations

import copy
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from structctl_ros.core.control.from_scenario import design_for_scenario as design_for
from structctl_ros.core.sim.closed_loop import simulate_closed_loop
from structctl_ros.core.config import load_config, validate_config
from structctl_ros.core.scenario import build_scenario, load_scenario
from structctl_ros.core.errors import ConfigError

from _paths import REPO

LQR = REPO / "config/double_pendulum_lqr.yaml"
G, C_JOINT = 9.81, 0.02   # double_pendulum_lqr.yaml: m1 = m2 = L1 = L2 = 1, c = 0.02


@pytest.fixture(scope="module")
def lqr_cfg() -> dict:
    return load_config(LQR)


def _scenario(cfg: dict, **simulation):
    cfg = copy.deepcopy(cfg)
    cfg["simulation"].update(simulation)
    return build_scenario(cfg)


def test_state_space_is_the_linearization_of_the_double_pendulum(lqr_cfg):
    sc = build_scenario(lqr_cfg)
    # Meirovitch Ex. 2.5 about theta = 0: M = [[2,1],[1,1]], K = diag(2g, g); joint dampers
    M = np.array([[2.0, 1.0], [1.0, 1.0]])
    K = np.diag([2 * G, G])
    C = C_JOINT * np.array([[2.0, -1.0], [-1.0, 1.0]])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    B = np.vstack((np.zeros((2, 1)), np.linalg.solve(M, [[1.0], [1.0]])))   # F at m2: Q = [L1; L2] F
    np.testing.assert_allclose(sc.continuous.A, A, atol=1e-12)
    np.testing.assert_allclose(sc.continuous.B, B, atol=1e-12)
    np.testing.assert_allclose(sc.continuous.A, sc.lagrangian.linearization.A, atol=1e-12)
    np.testing.assert_allclose(sc.continuous.C, np.hstack((np.eye(2), np.zeros((2, 2)))), atol=0)
    assert [a.name for a in sc.actuators] == ["F"] and sc.saturation_n.tolist() == [20.0]
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)
    np.testing.assert_allclose(w2, [(2 - np.sqrt(2)) * G, (2 + np.sqrt(2)) * G], rtol=1e-12)


def test_inline_model_equals_model_file(lqr_cfg, tmp_path):
    import yaml

    model = yaml.safe_load((REPO / "config/double_pendulum.yaml").read_text())
    raw = yaml.safe_load(LQR.read_text())
    s = raw["structure"]
    inline = {**model, "parameters": {**model["parameters"], **s["parameters"]}, "dissipation": s["dissipation"],
              "type": "lagrangian", "linearize_about": s["linearize_about"], "input_limits_n": s["input_limits_n"]}
    cfg = validate_config({**raw, "structure": inline})
    np.testing.assert_array_equal(build_scenario(cfg).continuous.A, build_scenario(lqr_cfg).continuous.A)


def test_nonlinear_plant_at_an_offset_equilibrium_stays_there(lqr_cfg):
    # a constant force F0 moves the stable equilibrium: tan(theta1) = F0 / ((m1 + m2) g), tan(theta2) = F0 / (m2 g)
    cfg = copy.deepcopy(lqr_cfg)
    cfg["structure"]["linearize_about"] = {"q": None, "u": [3.0]}
    cfg["simulation"]["initial_q"] = None
    sc = build_scenario(cfg)
    np.testing.assert_allclose(sc.lagrangian.q0, [np.arctan(3.0 / (2 * G)), np.arctan(3.0 / G)], atol=1e-10)
    plant = sc.make_plant()
    assert type(plant).__name__ == "DeviationPlant"
    y0 = plant.output(np.zeros(1), np.zeros(0))
    for _ in range(500):
        plant.step(np.zeros(1), np.zeros(0))
    assert np.max(np.abs(y0)) < 1e-12                      # deviations: y - y(q0) = 0
    assert np.max(np.abs(plant.state)) < 1e-10             # u = u0 holds it at rest
    assert np.max(np.abs(plant.inner.state[:2] - sc.lagrangian.q0)) < 1e-10
    # sensors equal C x of the linearization to first order in the deviation
    dx = np.array([1e-4, -2e-4, 3e-4, 1e-4])
    plant.reset(dx)
    np.testing.assert_allclose(plant.output(np.zeros(1), np.zeros(0)), sc.continuous.C @ dx, atol=1e-14)


@pytest.mark.parametrize("integrator", ["rk4", "implicit_midpoint"])
def test_small_offset_nonlinear_response_approaches_the_linear_one(lqr_cfg, integrator):
    n = 1000

    def rel_error(a):
        lin = simulate_closed_loop(_scenario(lqr_cfg, initial_q=[a, -a], plant="linear"), None, n_steps=n)
        non = simulate_closed_loop(_scenario(lqr_cfg, initial_q=[a, -a], integrator=integrator), None, n_steps=n)
        assert np.max(np.abs(lin.x[:, :2])) > 0.5 * a
        return np.max(np.abs(non.x - lin.x)) / a

    e1, e2 = rel_error(0.01), rel_error(0.02)
    # the first neglected terms are cubic: relative error ~ amplitude^2
    assert 1e-6 < e1 < 1e-2
    assert 3.0 < e2 / e1 < 5.0


def _energy_above_equilibrium(sc, x):
    dyn, x_eq = sc.lagrangian.dynamics, sc.lagrangian.x_eq
    e0 = dyn.energy(x_eq[:2], x_eq[2:])
    return np.array([dyn.energy(*np.split(x_eq + xi, 2)) - e0 for xi in x])


def test_lqr_on_the_linearization_stabilizes_the_nonlinear_double_pendulum(lqr_cfg):
    sc = build_scenario(lqr_cfg)
    assert sc.config["simulation"]["plant"] == "nonlinear"
    design = design_for(sc)
    ctrl = simulate_closed_loop(sc, design)
    free = simulate_closed_loop(sc, None)
    np.testing.assert_allclose(ctrl.x[0], [0.1, -0.1, 0.0, 0.0])
    e_ctrl, e_free = _energy_above_equilibrium(sc, ctrl.x), _energy_above_equilibrium(sc, free.x)
    assert e_ctrl[0] > 0.1                                  # 0.1 rad offsets: ~0.15 J
    assert e_ctrl[-1] < 1e-3 * e_ctrl[0]                    # controlled: energy ~ 0
    assert np.max(np.abs(ctrl.x[-50:, :2])) < 5e-3          # angles -> 0
    assert e_free[-1] > 0.3 * e_free[0]                     # light damping alone: slow decay
    assert e_free[-1] > 100 * e_ctrl[-1]
    assert np.max(np.abs(ctrl.u)) > 0


def test_output_feedback_law_reads_the_measurements():
    sc = load_scenario(REPO / "config/two_mass.yaml")
    gain = np.array([[40.0, 80.0]])
    design = design_for(sc, method="output_feedback", output_gain=gain, extra_laws=["lqr"])
    assert design.estimator_kind != "none" and design.law_signals["output_feedback"] == "output"
    res = simulate_closed_loop(sc, design, law="output_feedback", n_steps=400)
    expected = np.clip(-res.y @ gain.T, -50.0, 50.0)
    assert np.max(np.abs(res.u)) > 1e-3
    np.testing.assert_allclose(res.u, expected, atol=1e-12)
    # the state-feedback law of the same design still reads the estimate
    lqr = simulate_closed_loop(sc, design, law="lqr", n_steps=400)
    assert np.max(np.abs(lqr.u - np.clip(-lqr.xhat @ design.gains["lqr"].T, -50, 50))) < 1e-12


@pytest.mark.parametrize("patch, field", [
    ({"actuators": [{"name": "a", "dof": 0}]}, "actuators"),
    ({"damping": {"type": "rayleigh", "alpha": 0.1}}, "damping.type"),
    ({"sensors": [{"name": "acc", "dof": 0, "kind": "acceleration"}]}, "sensors[0].kind"),
    ({"simulation": {"initial_q": [0.1]}}, "simulation.initial_q"),
    ({"structure": {"linearize_about": {"q": [0.0]}}}, "structure.linearize_about.q"),
    ({"structure": {"kinetic": "1/2*theta1_dot**2 + zz"}}, "structure.kinetic"),
    ({"structure": {"linearize_about": {"q": [0.3, 0.0]}}}, "structure.linearize_about"),
    ({"structure": {"linearize_about": {"q": [np.pi, 0.0]}}}, "structure.linearize_about"),
])
def test_config_errors_name_the_field(lqr_cfg, patch, field):
    cfg = copy.deepcopy(lqr_cfg)
    for key, value in patch.items():
        if isinstance(cfg.get(key), dict) and key != "damping":
            cfg[key].update(value)
        else:
            cfg[key] = value
    with pytest.raises(ConfigError) as info:
        build_scenario(cfg)
    assert f"'{field}'" in str(info.value)


def test_linear_configs_keep_their_canonical_form():
    cfg = load_config(REPO / "config/two_mass.yaml")
    assert set(cfg["simulation"]) == {"rate_hz", "duration_s", "seed"}
    with pytest.raises(ConfigError, match="simulation.plant"):
        validate_config({**cfg, "simulation": {**cfg["simulation"], "plant": "nonlinear"}})


def _model_cli(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "structctl_ros.cli", "model", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=180)


def test_model_command_on_a_bare_lagrangian_file():
    proc = _model_cli("config/double_pendulum.yaml", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert len(out["equations"]) == 2 and all(" = " in e for e in out["equations"])
    assert "sin(theta1)" in out["equations"][0] and "F*L1*cos(theta1)" in out["equations"][0]
    down = [e for e in out["equilibria"] if np.allclose(e["q"], 0.0, atol=1e-9)]
    assert len(down) == 1 and down[0]["stability"] == "stable"
    assert all(e["stability"] == "unstable" for e in out["equilibria"] if e is not down[0])
    np.testing.assert_allclose(down[0]["frequencies_rad_s"], np.sqrt([(2 - np.sqrt(2)) * G, (2 + np.sqrt(2)) * G]),
                               rtol=1e-9)
    tex = _model_cli("config/pendulum.yaml", "--latex")
    assert tex.returncode == 0 and "\\begin{align*}" in tex.stdout and "\\ddot{\\theta}" in tex.stdout


def test_model_command_on_a_lagrangian_scenario():
    proc = _model_cli(str(LQR), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["stability"] == "asymptotically_stable" and out["linearized_about"] == [0.0, 0.0]
    assert any("c*" in e for e in out["equations"])
    np.testing.assert_allclose(out["frequencies_rad_s"], np.sqrt([(2 - np.sqrt(2)) * G, (2 + np.sqrt(2)) * G]),
                               rtol=1e-9)
