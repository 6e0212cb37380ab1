"""Actuator dynamics appended to a structure: limits, exact equivalences, control-structure interaction."""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.control.lqr import lqr
from structctl_ros.core.control.results import pole_frequency_damping
from structctl_ros.core.control.sampled_verification import output_feedback_controller, verify_controller
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.model.channels import Actuator, actuator_at_dof, sensor_at_dof, uniform_ground_input
from structctl_ros.core.model.lumped import shear_building, spring_mass_chain
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.actuators import (ActiveMassDriver, FirstOrderActuator, HydraulicActuator,
                                                SecondOrderActuator, augment_with_actuators)
from structctl_ros.core.model.statespace import StateSpaceModel, modal_state_space, physical_state_space
from structctl_ros.core.model.structure import StructuralModel

MASS, STIFF, DAMP = 1000.0, 1e6, 1e3


def building(n=3, *, top_actuator=True):
    model = shear_building([MASS] * n, [STIFF] * n, story_damping_n_s_m=[DAMP] * n)
    act = actuator_at_dof(model, "u", f"floor{n}" if top_actuator else "floor1")
    sens = [sensor_at_dof(model, f"d{i}", f"floor{i}", "displacement") for i in range(1, n + 1)]
    sens += [sensor_at_dof(model, "v1", "floor1", "velocity")]
    return model, act, physical_state_space(model, [act], sens, ground=uniform_ground_input(model))


def dc_gain(ss):
    return ss.C @ np.linalg.solve(-ss.A, ss.B) + ss.D


def tf(ss, s, which="B"):
    """Transfer matrix C (sI - A)^-1 [B | E] + [D | F] at the complex frequency s."""
    inp, ff = (ss.B, ss.D) if which == "B" else (ss.E, ss.F)
    return ss.C @ np.linalg.solve(s * np.eye(ss.n_states) - ss.A, inp) + ff


def nearest_error(poles, ref):
    return max(float(np.min(np.abs(poles - p))) for p in ref)


# --------------------------------------------------------------------------- limits


@pytest.mark.parametrize("actuator", [FirstOrderActuator(50.0), SecondOrderActuator(80.0, 0.6)])
def test_unit_dc_gain_actuators_keep_the_ideal_static_response(actuator):
    _, act, ss = building()
    aug = augment_with_actuators(ss, [actuator]).model
    np.testing.assert_allclose(dc_gain(aug), dc_gain(ss), rtol=1e-10, atol=1e-18)


def test_fast_first_order_actuator_tends_to_the_ideal_closed_loop_at_rate_one_over_bandwidth():
    # open loop the augmented A is block triangular: exactly the structure's poles plus -w_a.
    # Under feedback u = -K x the lag matters; it vanishes as O(1 / w_a).
    _, _, ss = building()
    K = lqr(ss.A, ss.B, np.eye(6) * 1e6, 1e-4).K
    ideal = np.linalg.eigvals(ss.A - ss.B @ K)
    errs = []
    for wa in (1e4, 1e5, 1e6):
        aug = augment_with_actuators(ss, [FirstOrderActuator(wa)]).model
        open_loop = np.linalg.eigvals(aug.A)
        assert nearest_error(open_loop, np.append(np.linalg.eigvals(ss.A), -wa)) < 1e-9 * wa
        poles = np.linalg.eigvals(aug.A - aug.B @ np.hstack([K, np.zeros((1, 1))]))
        far = poles[np.argmin(poles.real)]       # lambda + w_a = -w_a K (lambda - A)^-1 B ~ K B
        assert far.real == pytest.approx(-wa + float((K @ ss.B)[0, 0]), rel=1e-3) and abs(far.imag) < 1e-6 * wa
        errs.append(nearest_error(poles, ideal))
    assert errs[-1] < 1e-3 * np.max(np.abs(ideal))
    for e0, e1 in zip(errs, errs[1:]):
        assert 8.0 < e0 / e1 < 12.0


def test_hydraulic_without_leakage_is_the_oil_column_spring():
    # alpha = 0: f' = beta u - gamma v integrates to f = -gamma d + const, so the ram adds the
    # stiffness gamma between floor 1 and the ground, plus one pole at s = 0 (the constant).
    model, act, ss = building(top_actuator=False)
    hyd = HydraulicActuator.from_physical(bulk_modulus_pa=1.0e9, ram_area_m2=1e-3, volume_m3=5e-3,
                                          flow_gain_m2_s=0.5, leakage_m3_s_pa=0.0)
    gamma = 2 * 1.0e9 * 1e-3 ** 2 / 5e-3          # 2 B A^2 / V = 4e5 N/m (Dyke et al. 1995)
    assert hyd.gamma_n_m == pytest.approx(gamma) and hyd.alpha_1_s == 0.0
    assert hyd.beta == pytest.approx(2 * 1.0e9 * 1e-3 * 0.5 / 5e-3)
    poles = np.linalg.eigvals(augment_with_actuators(ss, [hyd], influences=act.influence).model.A)
    b = act.influence
    stiffened = StructuralModel(mass=model.mass, damping=model.damping, dof_names=model.dof_names,
                                stiffness=np.asarray(model.stiffness) + gamma * np.outer(b, b))
    ref = np.append(np.linalg.eigvals(physical_state_space(stiffened, [act], []).A), 0.0)
    assert nearest_error(poles, ref) < 1e-8 * np.max(np.abs(ref))
    # with leakage, at rest (v = 0) the ram force per unit command is beta / alpha
    leaky = HydraulicActuator(alpha_1_s=30.0, beta=3e6, gamma_n_m=gamma)
    aug = augment_with_actuators(ss, [leaky], influences=act.influence).model
    np.testing.assert_allclose(dc_gain(aug), dc_gain(ss) * 3e6 / 30.0, rtol=1e-9, atol=1e-18)


# --------------------------------------------------------------------------- active mass driver


def test_amd_with_spring_equals_the_structure_with_one_more_mass():
    # AMD (m_a, k_a, c_a) on floor 3 == 4-mass chain; the actuator pushes floor 3 by +u and the
    # mass by -u; the ground acceleration reaches the AMD mass too. Compare transfer functions.
    ma, ka, ca = 30.0, 2.4e4, 40.0
    model, act, ss = building()
    chain = spring_mass_chain([MASS] * 3 + [ma], [STIFF] * 3 + [ka], dampers_n_s_m=[DAMP] * 3 + [ca])
    pair = Actuator("u", np.array([0.0, 0.0, 1.0, -1.0]))
    sens = [sensor_at_dof(chain, f"d{i}", f"m{i}", "displacement") for i in range(1, 4)]
    sens += [sensor_at_dof(chain, "v1", "m1", "velocity")]
    ref = physical_state_space(chain, [pair], sens, ground=uniform_ground_input(chain))
    amd = ActiveMassDriver(ma, ka, ca)
    phys = augment_with_actuators(ss, [amd], influences=act.influence, ground_columns=[0]).model
    floor_sensors = [sensor_at_dof(model, f"d{i}", f"floor{i}", "displacement") for i in range(1, 4)]
    floor_sensors += [sensor_at_dof(model, "v1", "floor1", "velocity")]
    mss = modal_state_space(model, modal_analysis(model), [act], floor_sensors,
                            ground=uniform_ground_input(model))
    modal = augment_with_actuators(mss, [amd], ground_columns=[0]).model     # b from B (all 3 modes)
    for s in (3j, 14j, 40j, 2.0 + 57j, 120j):
        for which in ("B", "E"):
            G_ref = tf(ref, s, which)
            for aug in (phys, modal):
                np.testing.assert_allclose(tf(aug, s, which), G_ref, rtol=1e-8,
                                           atol=1e-12 * np.max(np.abs(G_ref)))


def test_free_amd_adds_a_double_pole_at_zero_to_any_structure_feedback():
    # no spring: the structure receives exactly u, whatever the mass does, so u = -K x_s leaves the
    # structure's closed loop unchanged and the undriven-by-feedback mass drifts (s = 0, twice)
    _, act, ss = building()
    aug = augment_with_actuators(ss, [ActiveMassDriver(30.0)], influences=act.influence)
    K = lqr(ss.A, ss.B, np.eye(6) * 1e4, 1e-4).K
    Kfull = np.hstack([K, np.zeros((1, 2))])
    poles = np.linalg.eigvals(aug.model.A - aug.model.B @ Kfull)
    ref = np.append(np.linalg.eigvals(ss.A - ss.B @ K), [0.0, 0.0])
    assert nearest_error(poles, ref) < 1e-6 * np.max(np.abs(ref))
    assert np.sum(np.abs(poles) < 1e-4) == 2


def test_actuator_aware_lqr_is_stable_where_the_ideal_force_design_is_not():
    # AMD tuned at twice the first frequency (2 % damping). Its centering spring makes the delivered
    # force f/u = m_a s^2 / (m_a s^2 + c_a s + k_a) (floor held): below w_a the force is opposite to
    # the command, so the ideal design's damping feedback of mode 1 becomes negative damping.
    model, act, ss = building()
    M, K = np.asarray(model.mass), np.asarray(model.stiffness)
    Q = np.block([[K, np.zeros((3, 3))], [np.zeros((3, 3)), M]])
    R = 1e-5
    w1 = float(np.sqrt(np.linalg.eigvalsh(np.linalg.solve(M, K))[0]))
    ma, wa = 30.0, 2.0 * w1
    amd = ActiveMassDriver(ma, ma * wa ** 2, 2 * 0.02 * ma * wa)
    am = augment_with_actuators(ss, [amd], influences=act.influence)
    A, B = am.model.A, am.model.B
    ideal = np.hstack([lqr(ss.A, ss.B, Q, R).K, np.zeros((1, 2))])
    # aware design: the same Q, R plus the AMD's energy (stroke s = y_a - q_3)
    S = np.zeros((2, 8))
    S[0, 6], S[0, 2], S[1, 7], S[1, 5] = 1.0, -1.0, 1.0, -1.0
    Qa = np.zeros((8, 8))
    Qa[:6, :6] = Q
    Qa += S.T @ np.diag([amd.stiffness_n_m, ma]) @ S
    aware = lqr(A, B, Qa, R).K
    p_ideal = np.linalg.eigvals(A - B @ ideal)
    p_aware = np.linalg.eigvals(A - B @ aware)
    assert p_ideal.real.max() > 0.1
    assert p_aware.real.max() < -0.1 and np.min(pole_frequency_damping(p_aware)[1]) > 0.02
    # the same verdicts on the sampled loop (1 kHz, the full augmented state measured)
    full = StateSpaceModel(A, B, np.zeros((8, 0)), np.eye(8), np.zeros((8, 1)), np.zeros((8, 0)))
    assert not verify_controller(full, output_feedback_controller(ideal), 1e-3).stable
    assert verify_controller(full, output_feedback_controller(aware), 1e-3, delay_periods=1.0).stable
    assert am.actuator_states[0].tolist() == [6, 7]
    # applied force f = u + k_a (y_a - q_3) + c_a (y_a' - q_3')
    assert am.force_state[0, 6] == amd.stiffness_n_m and am.force_state[0, 2] == -amd.stiffness_n_m
    assert am.force_input[0, 0] == 1.0


# --------------------------------------------------------------------------- validation


def test_invalid_arguments():
    _, act, ss = building()
    with pytest.raises(ConfigError, match="bandwidth_rad_s"):
        FirstOrderActuator(0.0)
    with pytest.raises(ConfigError, match="stiffness_n_m"):
        ActiveMassDriver(10.0, -1.0)
    with pytest.raises(ConfigError, match="expected 1 entries"):
        augment_with_actuators(ss, [None, None])
    with pytest.raises(ConfigError, match="influences"):
        augment_with_actuators(ss, [ActiveMassDriver(10.0, 100.0)])   # physical model, no b
    with pytest.raises(ConfigError, match="ground_columns"):
        augment_with_actuators(ss, [None], ground_columns=[3])
    ideal = augment_with_actuators(ss, [None])
    np.testing.assert_array_equal(ideal.model.A, ss.A)
    assert ideal.actuator_states[0].size == 0
