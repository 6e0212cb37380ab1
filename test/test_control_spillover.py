"""Spillover of reduced-order controllers and collocated direct output feedback."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from _control_fixtures import damped_beam, modal_plant, physical_plant
from structctl_ros.core.control.design import design_from_model
from structctl_ros.core.control.kalman import kalman_bucy
from structctl_ros.core.control.lqr import modal_lqr
from structctl_ros.core.control.output_feedback import collocated_feedback, output_feedback
from structctl_ros.core.control.spillover import controlled_indices, spillover_analysis
from structctl_ros.core.errors import DesignError

# Balas (1978)-type configuration: pinned-pinned unit beam (omega_k = (k pi)^2), point force
# at x = 0.25, non-collocated displacement sensor at x = 0.6, LQR + Kalman-Bucy observer on
# modes 1-2 (R = 1e-4, high observer bandwidth Qw = 1e6), residual modes 3..10 with 0.5 %
# modal damping. Mode 3 (omega = 9 pi^2 = 88.8 rad/s) is driven by B_R K and seen through
# C_R: it goes unstable.
BALAS = dict(x_act=0.25, x_sens=0.6, R=1e-4, Qw=1e6, modes=[0, 1])


@pytest.fixture(scope="module")
def balas():
    model, basis = damped_beam(20, zeta=0.005, left="pinned", right="pinned", n_modes=10)
    ss = modal_plant(model, basis, BALAS["x_act"], BALAS["x_sens"])
    N = basis.n_modes
    ctl = modal_lqr(basis.frequencies_rad_s, ss.B[N:], BALAS["R"], modes=BALAS["modes"],
                    damping_ratios=basis.damping_ratios)
    idx_c, _, _ = controlled_indices(N, BALAS["modes"])
    obs = kalman_bucy(ss.A[np.ix_(idx_c, idx_c)], ss.C[:, idx_c], BALAS["Qw"], 1.0, G=ss.B[idx_c])
    return model, basis, ss, ctl, obs, idx_c


def test_balas_spillover_instability_is_flagged(balas):
    _, basis, ss, ctl, obs, _ = balas
    res = spillover_analysis(ss.A, ss.B, ss.C, ctl.K_modal, obs.L, BALAS["modes"])
    assert not res.stable
    assert res.least_stable_pole.real > 0 and res.unstable_poles.size >= 1
    # the destabilized pole is the third (first residual) mode
    w3 = basis.frequencies_rad_s[2]
    assert abs(abs(res.least_stable_pole.imag) - w3) < 0.05 * w3
    assert res.control_spillover > 0 and res.observation_spillover > 0
    assert res.residual_modes.tolist() == list(range(2, 10))


def test_without_residual_modes_separation_principle_holds(balas):
    _, _, ss, ctl, obs, idx_c = balas
    Ac, Bc, Cc = ss.A[np.ix_(idx_c, idx_c)], ss.B[idx_c], ss.C[:, idx_c]
    res = spillover_analysis(Ac, Bc, Cc, ctl.K_modal, obs.L, [0, 1])
    assert res.stable and res.control_spillover == 0.0
    expected = np.concatenate([np.linalg.eigvals(Ac - Bc @ ctl.K_modal),
                               np.linalg.eigvals(Ac - obs.L @ Cc)])
    dist = [np.min(np.abs(res.closed_loop_poles - p)) for p in expected]
    assert max(dist) < 1e-6 * np.max(np.abs(expected))


def test_no_control_spillover_means_residual_modes_untouched(balas):
    # B_R = 0 (inputs reach only the controlled modes): closed loop is block triangular
    _, basis, ss, ctl, obs, idx_c = balas
    B = np.zeros_like(ss.B)
    B[idx_c] = ss.B[idx_c]
    res = spillover_analysis(ss.A, B, ss.C, ctl.K_modal, obs.L, BALAS["modes"])
    assert res.stable and res.control_spillover == 0.0


def test_design_from_model_refuses_the_spillover_unstable_design(balas):
    _, _, ss, *_ = balas
    kw = dict(controlled_modes=BALAS["modes"], dt_s=1e-3, control_weight=BALAS["R"],
              process_noise=BALAS["Qw"] * np.diag(ss.B[10:12, 0] ** 2), measurement_noise=1.0)
    with pytest.raises(DesignError, match=r"full-model closed loop.*expected asymptotically stable"):
        design_from_model(ss, **kw)
    d = design_from_model(ss, allow_unstable=True, **kw)
    assert d.stability == "unstable" and d.spillover["least_stable_real"] > 0


# ------------------------------------------------------- collocated direct output feedback

@pytest.fixture(scope="module")
def collocated_beam():
    model, _ = damped_beam(30, zeta=0.001)
    phys, acts, _ = physical_plant(model, [0.5, 1.0], [0.5, 1.0], kinds=("displacement", "velocity"))
    n = model.n_dof
    Bq = np.column_stack([a.influence for a in acts])
    Cd = np.hstack([Bq.T, np.zeros((2, n))])      # y_d = b^T q
    Cv = np.hstack([np.zeros((2, n)), Bq.T])      # y_v = b^T q'
    return phys, Cd, Cv


def _psd(entries, scale):
    L = np.array(entries, dtype=float).reshape(2, 2)
    return scale * (L @ L.T)


@settings(max_examples=25, deadline=None)
@given(gd=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
       gv=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
       sd=st.sampled_from([0.0, 0.1, 10.0]), sv=st.sampled_from([0.0, 0.01, 1.0, 100.0]))
def test_collocated_feedback_stable_for_every_psd_gain(collocated_beam, gd, gv, sd, sv):
    phys, Cd, Cv = collocated_beam
    res = collocated_feedback(phys.A, phys.B, Cd, Cv, G_displacement=_psd(gd, sd),
                              G_velocity=_psd(gv, sv))
    # open loop has 0.1 % modal damping on every mode; PSD collocated gains only add
    # damping / stiffness
    assert res.max_real_part < 0.0


def test_negative_velocity_gain_destabilizes_and_psd_is_enforced(collocated_beam):
    phys, Cd, Cv = collocated_beam
    with pytest.raises(DesignError, match="G_velocity: expected symmetric positive semidefinite"):
        collocated_feedback(phys.A, phys.B, Cd, Cv, G_velocity=-np.eye(2))
    res = output_feedback(phys.A, phys.B, Cv, -np.eye(2), require_psd=False)
    assert res.max_real_part > 0.0      # the property test above can fail


def test_sensor_output_feedback_matches_hand_built_loop(collocated_beam):
    phys, Cd, Cv = collocated_beam
    G = np.diag([1.0, 2.0])
    res = output_feedback(phys.A, phys.B, Cv, G)
    np.testing.assert_allclose(res.closed_loop, phys.A - phys.B @ G @ Cv)
