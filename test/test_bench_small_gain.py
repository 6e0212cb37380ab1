"""bench/small_gain.py on the 100-DOF space-truss boom: the small-gain verdict against the dense one."""
from __future__ import annotations

import numpy as np
import yaml

from bench import small_gain
from structctl_ros.core.control.from_scenario import design_for_scenario
from structctl_ros.core.control.sampled_verification import controller_for, verify_sampled
from structctl_ros.core.scenario import design_arguments, load_scenario

from _paths import REPO

BOOM = REPO / "config" / "space_truss_boom.yaml"


def test_small_gain_record_covers_every_mode_and_agrees_with_the_dense_loop(tmp_path, monkeypatch):
    monkeypatch.setattr(small_gain, "GRID", 4001)
    cfg = yaml.safe_load(BOOM.read_text())
    cfg["controller"]["verify_modes"] = 10
    path = tmp_path / "boom10.yaml"
    path.write_text(yaml.safe_dump(cfg))
    rec = small_gain.record(path, tmp_path)
    steps = rec["steps"]
    assert [s["kept"] for s in steps][:2] == [10, 20]            # doubled from the config's verify_modes
    assert rec["kept_modes"] + int(rec["case"].split("the other ")[1].split()[0]) == rec["elastic_modes"]
    assert steps[-1]["product"] < 1.0 and rec["ours_stable"]
    # the residual bound shrinks as modes move into the kept loop
    assert all(b["residual"] < a["residual"] for a, b in zip(steps, steps[1:]))
    # and the dense check of the whole loop agrees: stable
    sc = load_scenario(path)
    design = design_for_scenario(sc)
    cfg["controller"]["verify_modes"] = int(sc.structure.n_dof)
    full = tmp_path / "boom_all.yaml"
    full.write_text(yaml.safe_dump(cfg))
    plant, _ = design_arguments(load_scenario(full))
    assert verify_sampled(plant, design).stable


def test_the_sampled_loop_gain_is_that_of_the_closed_loop_transfer(tmp_path):
    """||M(z)|| at one frequency from the record's sweep equals the one from the loop matrices."""
    sc = load_scenario(BOOM)
    design = design_for_scenario(sc)
    plant, _ = design_arguments(sc)
    ctrl = controller_for(design)
    from structctl_ros.core.model.discretize import delayed_zoh
    Phi, G0, G1, d = delayed_zoh(plant.A, plant.B, design.dt_s, 0.0)
    z = np.exp(1j * np.array([0.01, 0.3, 2.0]))
    N = plant.A.shape[0] // 2
    P = small_gain._plant_response(Phi, G0, G1, plant.C, d, np.arange(N), z)
    direct = np.array([plant.C @ np.linalg.solve(zk * np.eye(2 * N) - Phi, G0 + G1 / zk) for zk in z])
    assert np.allclose(P, direct, rtol=1e-9, atol=1e-12 * np.abs(direct).max())
    Ac, Bc, Cc, Dc = small_gain._controller_ss(ctrl)
    # the controller's y -> u map: step the runtime's linear form on an impulse and compare with (Ac..Dc)
    f, K = ctrl.form, ctrl.K
    xi, up = np.zeros(f.F.shape[0]), np.zeros(K.shape[0])
    chi = np.zeros(Ac.shape[0])
    rng = np.random.default_rng(2)
    for _ in range(5):
        y = rng.normal(size=f.Jy.shape[1])
        u = -K @ (f.H @ xi + f.Jy @ y + f.Ju @ up)
        xi = f.F @ xi + f.My @ y + f.Mu @ up + f.Mn @ u
        up = u
        u_ss = Cc @ chi + Dc @ y
        chi = Ac @ chi + Bc @ y
        assert np.allclose(u, u_ss, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(u).max()))
