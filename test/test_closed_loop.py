"""Offline reference closed loop: open-loop equivalence, exact continuous solution, call order."""
from __future__ import annotations

import copy
from types import SimpleNamespace

import numpy as np
import pytest

from structctl_ros.core.control.from_scenario import design_for_scenario as design_for
from structctl_ros.core.sim.closed_loop import simulate_closed_loop
from structctl_ros.core.config import validate_config
from structctl_ros.core.scenario import build_scenario, load_scenario
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.sim.plants import simulate_open_loop

from _paths import REPO

CONFIG_DIR = REPO / "config"

CHAIN = {"structure": {"type": "chain", "masses_kg": [2.0, 1.0], "stiffnesses_n_m": [200.0, 100.0]},
         "actuators": [{"name": "u", "dof": 1, "limit_n": 0.5}],
         "sensors": [{"name": "q1", "dof": 0}, {"name": "v2", "dof": 1, "kind": "velocity", "noise_std": 1e-3}],
         "disturbance": {"type": "step", "dof": 1, "amplitude_n": 3.0},
         "simulation": {"rate_hz": 200.0, "duration_s": 3.0, "seed": 4}}


def build(raw):
    return build_scenario(validate_config(raw))


def test_uncontrolled_run_equals_open_loop_simulation():
    sc = load_scenario(CONFIG_DIR / "ten_story_el_centro.yaml")
    res = simulate_closed_loop(sc, n_steps=3000)
    x, y = simulate_open_loop(sc.discrete, w=sc.disturbance[:3000])
    np.testing.assert_array_equal(res.x, x)
    np.testing.assert_array_equal(res.y, y + sc.sensor_noise[:3000])
    np.testing.assert_array_equal(res.u, 0.0)
    assert res.xhat is None and res.law == "none"
    np.testing.assert_array_equal(res.displacement, x[:-1, :10])
    np.testing.assert_allclose(res.peak_abs, np.max(np.abs(x[:-1, :10]), axis=0))
    np.testing.assert_allclose(res.rms, np.sqrt(np.mean(x[:-1, :10] ** 2, axis=0)))
    np.testing.assert_allclose(res.t_s, np.arange(3000) * sc.dt_s)


def test_step_response_equals_continuous_modal_solution():
    """Undamped chain, step force F at t = 0: q(t) = K^-1 F - sum_j phi_j phi_j^T F cos(w_j t) / w_j^2."""
    sc = build(CHAIN)
    M, _, K = sc.structure.dense()
    lam, phi = np.linalg.eig(np.linalg.solve(M, K))
    phi = phi / np.sqrt(np.einsum("ij,ik,kj->j", phi, M, phi))   # mass-normalize
    omega = np.sqrt(lam.real)
    F = np.array([0.0, 3.0])
    t = np.arange(sc.n_steps) * sc.dt_s
    q = np.linalg.solve(K, F)[None, :] - (np.cos(np.outer(t, omega)) / omega ** 2 * (phi.T @ F)) @ phi.T
    res = simulate_closed_loop(sc)
    np.testing.assert_allclose(res.displacement, q, rtol=0, atol=1e-12 * np.max(np.abs(q)) + 1e-13)
    # the response really moves: dynamic amplification of a suddenly applied load is in (1, 2]
    amplification = np.max(res.displacement[:, 1]) / np.linalg.solve(K, F)[1]
    assert 1.5 < amplification <= 2.0 + 1e-12


def test_modal_model_maps_back_to_physical_displacement():
    raw = copy.deepcopy(CHAIN)
    raw["damping"] = {"type": "modal", "ratio": 0.05}
    phys = simulate_closed_loop(build(raw))
    raw["model"] = {"coordinates": "modal"}
    modal = simulate_closed_loop(build(raw))
    scale = np.max(np.abs(phys.displacement))
    np.testing.assert_allclose(modal.displacement, phys.displacement, atol=1e-10 * scale)


def _fake_output_feedback(G, limits=None):
    return SimpleNamespace(estimator_kind="none", estimator={}, gains={"of": np.asarray(G, dtype=float)},
                           law_signals={"of": "output"}, default_law="of", input_limits=limits, dt_s=None)


def test_call_order_matches_sampling_convention():
    """Independent recursion: y_k = C x_k + D u_{k-1} + F w_k + v_k; u_k = sat(-G y_k)."""
    raw = copy.deepcopy(CHAIN)
    raw["sensors"].append({"name": "a2", "dof": 1, "kind": "acceleration", "noise_std": 1e-2})  # D != 0
    sc = build(raw)
    G = np.array([[0.0, 2.0, 0.01]])
    res = simulate_closed_loop(sc, _fake_output_feedback(G))
    d = sc.discrete
    assert np.any(d.D != 0)
    x = np.zeros(d.n_states)
    u_prev = np.zeros(1)
    for k in range(sc.n_steps):
        y = d.C @ x + d.D @ u_prev + d.F @ sc.disturbance[k] + sc.sensor_noise[k]
        u = np.clip(-G @ y, -0.5, 0.5)
        np.testing.assert_allclose(res.y[k], y, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(res.u[k], u, rtol=1e-12, atol=1e-15)
        x = d.Ad @ x + d.Bd @ u + d.Ed @ sc.disturbance[k]
        u_prev = u
    assert np.max(np.abs(res.u)) == pytest.approx(0.5)  # the scenario limit_n was active
    assert res.law == "of"


def test_run_is_deterministic_and_partial_runs_are_prefixes():
    sc = build(CHAIN)
    design = _fake_output_feedback([[0.0, 5.0]])
    a = simulate_closed_loop(sc, design)
    b = simulate_closed_loop(sc, design, n_steps=100)
    np.testing.assert_array_equal(a.y[:100], b.y)
    np.testing.assert_array_equal(a.x[:101], b.x)
    np.testing.assert_array_equal(simulate_closed_loop(sc, design).u, a.u)
    for bad in (0, sc.n_steps + 1, 2.5):
        with pytest.raises(ConfigError):
            simulate_closed_loop(sc, design, n_steps=bad)


def test_lqr_with_kalman_bucy_reduces_response_of_ten_story_building():
    sc = load_scenario(CONFIG_DIR / "ten_story_el_centro.yaml")
    n = int(round(15.0 / sc.dt_s))  # the strong-motion part of El Centro (15 s)
    design = design_for(sc)
    assert design.stability == "stable" and design.estimator_kind == "kalman_bucy"
    free = simulate_closed_loop(sc, n_steps=n)
    ctrl = simulate_closed_loop(sc, design, n_steps=n)
    summary = ctrl.summary_against(free)
    assert summary["max_rms_ratio"] < 0.7
    assert summary["max_peak_ratio"] < 0.8
    assert all(r < 1.0 for r in summary["rms_ratio"])
    assert np.all(np.abs(ctrl.u) <= sc.saturation_n + 1e-9)
    assert ctrl.xhat.shape == (n, design.n_design_states)
    # the estimate tracks the truth: design state = modal coordinates of the controlled modes
    phi = design_to_physical(sc, design)
    err = ctrl.displacement - ctrl.xhat @ phi.T
    assert np.sqrt(np.mean(err ** 2)) < 0.1 * np.sqrt(np.mean(ctrl.displacement ** 2))


def design_to_physical(sc, design) -> np.ndarray:
    """(n_dof, ns_design) map from the design state to physical displacements."""
    from structctl_ros.core.model.modal import modal_analysis
    basis = modal_analysis(sc.structure, n_modes=design.design_to_model.shape[0] // 2)
    N = basis.shapes.shape[1]
    return basis.shapes @ design.design_to_model[:N]


def test_summary_against_reports_ratios():
    sc = build(CHAIN)
    free = simulate_closed_loop(sc)
    same = simulate_closed_loop(sc)
    s = same.summary_against(free)
    np.testing.assert_allclose(s["peak_ratio"], 1.0)
    assert s["peak_reduction_pct"] == pytest.approx(0.0) and s["dof_names"] == ["m1", "m2"]
