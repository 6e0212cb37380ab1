"""Computation delay: held-input augmentation, delay-aware LQR, delay margin, against theory."""
from __future__ import annotations

import math

import numpy as np
import pytest

from test_sampled_verification import simulate_delayed
from structctl_ros.core.control.delay import (augment_held_input, delay_aware_lqr, delay_margin,
                                              design_delay_margin)
from structctl_ros.core.control.lqr import dlqr
from structctl_ros.core.control.sampled_verification import (output_feedback_controller, sampled_loop,
                                                             verify_controller)
from structctl_ros.core.model.discretize import zoh_matrices
from structctl_ros.core.errors import DesignError
from structctl_ros.core.model.channels import actuator_at_dof
from structctl_ros.core.model.lumped import shear_building
from structctl_ros.core.model.statespace import StateSpaceModel, physical_state_space


def scalar_plant(lam: float, beta: float = 1.0) -> StateSpaceModel:
    """``x' = lam x + beta u``, the state measured (``y = x``)."""
    return StateSpaceModel([[lam]], [[beta]], np.zeros((1, 0)), [[1.0]], [[0.0]], np.zeros((1, 0)))


def state_measured_building():
    """2-story shear building (1000 kg, 1e6 N/m, 1e3 N s/m per story), a force on each floor, y = x."""
    model = shear_building([1000.0, 1000.0], [1e6, 1e6], story_damping_n_s_m=[1e3, 1e3])
    acts = [actuator_at_dof(model, "u1", "floor1"), actuator_at_dof(model, "u2", "floor2")]
    ss = physical_state_space(model, acts, [])
    M, K = np.asarray(model.mass), np.asarray(model.stiffness)
    Q = np.block([[K, np.zeros((2, 2))], [np.zeros((2, 2)), M]])     # twice the energy
    plant = StateSpaceModel(ss.A, ss.B, np.zeros((4, 0)), np.eye(4), np.zeros((4, 2)), np.zeros((4, 0)))
    return plant, Q


# --------------------------------------------------------------------------- augmentation


def test_one_period_augmentation_is_the_textbook_form_and_shifts_the_response():
    plant, _ = state_measured_building()
    dt = 1e-3
    Phi, Gam = zoh_matrices(plant.A, plant.B, dt)
    aug = augment_held_input(plant.A, plant.B, dt, delay_periods=1.0)
    n, m = 4, 2
    np.testing.assert_allclose(aug.Phi, np.block([[Phi, Gam], [np.zeros((m, n + m))]]), atol=1e-15)
    np.testing.assert_allclose(aug.Gamma, np.vstack([np.zeros((n, m)), np.eye(m)]), atol=0)
    # the delayed plant's response to u_0, u_1, ... is the undelayed response to 0, u_0, u_1, ...
    rng = np.random.default_rng(3)
    u = rng.standard_normal((40, m))
    xi, x = np.zeros(aug.n_states), np.zeros(n)
    x_ref = [x.copy()]
    for k in range(40):
        x = Phi @ x + Gam @ (u[k - 1] if k else np.zeros(m))
        x_ref.append(x.copy())
    for k in range(40):
        np.testing.assert_allclose(xi[:n], x_ref[k], atol=1e-12 * (1 + np.max(np.abs(x_ref))))
        xi = aug.Phi @ xi + aug.Gamma @ u[k]


def test_fractional_and_multi_period_augmentation_layout():
    A, B, dt = np.array([[0.0, 1.0], [-4.0, -0.4]]), np.array([[0.0], [1.0]]), 0.05
    aug = augment_held_input(A, B, dt, delay_periods=0.4)     # [x; u_{k-1}]
    assert aug.n_lags == 1
    late = zoh_matrices(A, B, 0.6 * dt)
    early = zoh_matrices(A, B, 0.4 * dt)
    np.testing.assert_allclose(aug.Gamma[:2], late[1], rtol=1e-12)           # Gamma0: u_k over the last 0.6 dt
    np.testing.assert_allclose(aug.Phi[:2, 2:], late[0] @ early[1], rtol=1e-12)  # Gamma1: u_{k-1} first
    aug = augment_held_input(A, B, dt, delay_periods=2.0)     # [x; u_{k-1}; u_{k-2}]
    assert aug.n_lags == 2 and not np.any(aug.Gamma[:2]) and not np.any(aug.Phi[:2, 2])
    np.testing.assert_allclose(aug.Phi[:2, 3:], zoh_matrices(A, B, dt)[1], rtol=1e-12)
    assert aug.Phi[3, 2] == 1.0 and aug.Gamma[2, 0] == 1.0
    assert augment_held_input(A, B, dt, delay_periods=0.0).n_states == 2


# --------------------------------------------------------------------------- margins vs closed forms


@pytest.mark.parametrize("lam,k", [(0.0, 150.0), (5.0, 160.0), (-3.0, 120.0)])
def test_scalar_fractional_delay_margin_closed_form(lam, k):
    # x' = lam x + u, u_k = -k x_k applied tau dt late (0 < tau < 1):
    #   z^2 - (a - k Gamma0) z + k Gamma1 = 0,  a = e^{lam dt}
    # Jury: 1 - a + k Gamma > 0 (tau-free) and 1 + a - k Gamma0 + k Gamma1 > 0 hold here; the
    # complex pair reaches |z| = 1 when k Gamma1 = 1, i.e. at
    #   theta* = -ln(1 - lam e^{-lam dt} / k) / lam       (-> 1 / k for lam -> 0).
    dt = 0.01
    theta = 1.0 / k if lam == 0.0 else -math.log(1.0 - lam * math.exp(-lam * dt) / k) / lam
    assert 0.0 < theta < dt

    def phi(t):                    # int_0^t e^{lam s} ds
        return t if lam == 0.0 else math.expm1(lam * t) / lam
    for tau in np.linspace(0.0, theta / dt, 11):        # the other two Jury conditions on [0, tau*]
        a, g0, g1 = math.exp(lam * dt), phi((1 - tau) * dt), math.exp(lam * (1 - tau) * dt) * phi(tau * dt)
        assert 1 - a + k * (g0 + g1) > 0 and 1 + a - k * g0 + k * g1 > 0
    a, g0 = math.exp(lam * dt), phi(dt - theta)
    assert (a - k * g0) ** 2 < 4.0                     # complex pair at the crossing
    res = delay_margin(scalar_plant(lam), output_feedback_controller([[k]]), dt, tol_periods=1e-9)
    assert res.bounded and res.stable_at_zero
    assert res.margin_s == pytest.approx(theta, rel=1e-6)
    assert res.bracket_periods[0] <= theta / dt <= res.bracket_periods[1]
    # just inside and outside: stable / unstable
    for f, stable in ((0.99, True), (1.01, False)):
        assert verify_controller(scalar_plant(lam), output_feedback_controller([[k]]), dt,
                                 delay_periods=f * theta / dt).stable is stable


@pytest.mark.parametrize("d", [1, 2, 3])
def test_integrator_integer_delay_bound(d):
    # x_{k+1} = x_k - g x_{k-d} is stable iff 0 < g < g*(d) = 2 sin(pi / (2 (2 d + 1)))
    # (the roots cross |z| = 1 at z = e^{+-i pi / (2d + 1)}); at g = g*(d) the margin is exactly d periods.
    dt = 1e-3
    g_star = 2.0 * math.sin(math.pi / (2 * (2 * d + 1)))
    plant = scalar_plant(0.0)
    for f, stable in ((0.98, True), (1.02, False)):
        law = output_feedback_controller([[f * g_star / dt]])
        assert verify_controller(plant, law, dt, delay_periods=float(d)).stable is stable
    res = delay_margin(plant, output_feedback_controller([[g_star / dt]]), dt, tol_periods=1e-9)
    assert res.margin_periods == pytest.approx(d, abs=1e-6)


# --------------------------------------------------------------------------- delay-aware design


R_AGGRESSIVE = 1e-11     # zero-delay DLQR poles near |z| = 0.01 (s ~ -4.6e3 1/s at dt = 1 ms)


def test_zero_delay_design_fails_one_period_delay_aware_design_holds():
    plant, Q = state_measured_building()
    dt = 1e-3
    Phi, Gam = zoh_matrices(plant.A, plant.B, dt)
    ideal = dlqr(Phi, Gam, Q, R_AGGRESSIVE)
    naive = output_feedback_controller(ideal.K)
    assert verify_controller(plant, naive, dt).stable
    late = verify_controller(plant, naive, dt, delay_periods=1.0)
    assert not late.stable and late.spectral_radius > 1.01
    aware = delay_aware_lqr(plant.A, plant.B, dt, Q, R_AGGRESSIVE, delay_periods=1.0)
    res = verify_controller(plant, aware.controller(), dt, delay_periods=1.0)
    assert res.stable
    # the executed loop is the augmented DLQR loop plus m zeros of the law's own copy of u_{k-1}
    # (it equals the plant's held command); zeros of nilpotent blocks scatter by ~sqrt(eps)
    z, ref = res.poles_z, aware.result.closed_loop_poles
    m = plant.n_inputs
    assert np.sum(np.abs(z) < 1e-6) == np.sum(np.abs(ref) < 1e-6) + m
    np.testing.assert_allclose(np.sort_complex(z[np.abs(z) >= 1e-6]), np.sort_complex(ref[np.abs(ref) >= 1e-6]),
                               rtol=1e-9)
    assert aware.K_state.shape == (m, 4) and aware.K_held.shape == (m, m)


def _grows(plant, K, dt, delay_periods, n_steps=1500):
    """Direct simulation of the delayed state feedback: is the late response larger than the early one?"""
    x0 = np.array([0.01, 0.02, 0.0, 0.0])
    xs = simulate_delayed(plant, dt, delay_periods, n_steps, x0, lambda k, y: -K @ y)
    norms = np.linalg.norm(xs, axis=1)
    return float(np.max(norms[-100:])) > float(np.max(norms[:100]))


def test_delay_margin_matches_the_onset_of_divergence_in_simulation():
    plant, Q = state_measured_building()
    dt = 1e-3
    Phi, Gam = zoh_matrices(plant.A, plant.B, dt)
    K = dlqr(Phi, Gam, Q, R_AGGRESSIVE).K
    res = delay_margin(plant, output_feedback_controller(K), dt)
    assert res.bounded and 0.2 < res.margin_periods < 3.0
    assert res.bracket_periods[1] - res.bracket_periods[0] <= 1e-6
    assert res.margin_s == pytest.approx(res.margin_periods * dt)
    assert not _grows(plant, K, dt, 0.9 * res.margin_periods)
    assert _grows(plant, K, dt, 1.1 * res.margin_periods)


def test_unbounded_and_zero_margins():
    # a slow loop keeps stable up to the scan limit; an unstable one has margin 0
    plant = scalar_plant(0.0)
    slow = delay_margin(plant, output_feedback_controller([[1.0]]), 1e-3, max_periods=2.0)
    assert not slow.bounded and slow.margin_periods == math.inf and slow.bracket_periods[0] == 2.0
    bad = delay_margin(plant, output_feedback_controller([[3.0 / 1e-3]]), 1e-3)
    assert not bad.stable_at_zero and bad.margin_periods == 0.0 and bad.n_evaluations == 1
    assert bad.radius_at_zero == pytest.approx(2.0)    # z = 1 - g, g = 3


def test_design_delay_margin_uses_the_runtime_loop():
    from test_sampled_verification import shear_plant
    from structctl_ros.core.control.design import design_from_model
    plant = shear_plant(2, [(2, "displacement")])
    design = design_from_model(plant, controlled_modes=[0, 1], dt_s=1e-3, control_weight=1e-8,
                               process_noise=1e3, measurement_noise=1e-14)
    res = design_delay_margin(plant, design, max_periods=3.0)
    assert res.bounded
    lo, hi = res.bracket_periods
    from structctl_ros.core.control.sampled_verification import verify_sampled
    assert verify_sampled(plant, design, delay_periods=lo).stable
    assert not verify_sampled(plant, design, delay_periods=hi).stable


def test_invalid_arguments():
    plant = scalar_plant(0.0)
    with pytest.raises(DesignError, match="max_periods"):
        delay_margin(plant, output_feedback_controller([[1.0]]), 1e-3, max_periods=0.0)
    with pytest.raises(DesignError, match="held_weight"):
        delay_aware_lqr([[0.0]], [[1.0]], 1e-3, 1.0, 1.0, held_weight=-1.0)
    with pytest.raises(DesignError, match="delay_periods"):
        augment_held_input([[0.0]], [[1.0]], 1e-3, delay_periods=float("nan"))
    assert sampled_loop(plant, output_feedback_controller([[1.0]]), 1e-3, delay_periods=2.5).n_lags == 3


@pytest.mark.parametrize("shape", ["smooth", "kinked", "flat_then_steep"])
def test_the_crossing_bracket_holds_the_root_within_tol_in_few_evaluations(shape):
    from structctl_ros.core.control.delay import _narrow
    root = 0.73137
    funcs = {"smooth": lambda t: 0.9 + 0.4 * (t - root) + 0.3 * (t - root) ** 2 + 0.1,
             "kinked": lambda t: max(1.0 + 0.2 * (t - root), 0.99 + 0.05 * t - 0.05 * root + 0.01),
             "flat_then_steep": lambda t: 1.0 + (t - root) ** 9 + 1e-3 * (t - root)}
    calls = []

    def radius(t):
        calls.append(t)
        return funcs[shape](t)

    good, bad = 0.7, 0.75
    good, bad = _narrow(radius, 1.0, 1e-6, good, radius(good) - 1.0, bad, radius(bad) - 1.0)
    assert good - 1e-12 <= root <= bad + 1e-12 and bad - good <= 1e-6
    assert funcs[shape](good) < 1.0 <= funcs[shape](bad)
    bisection = math.ceil(math.log2(0.05 / 1e-6))
    assert len(calls) - 2 <= bisection + 2          # never much worse than bisection
    if shape != "flat_then_steep":
        assert len(calls) - 2 < bisection // 2      # and far better on a smooth crossing



def test_a_known_start_radius_is_the_one_the_scan_would_compute():
    """``design_for_scenario`` hands the verification's spectral radius to the delay margin:
    it must be that of the loop the scan starts on, and the margin must not change."""
    from test_sampled_verification import shear_plant
    from structctl_ros.core.control.design import design_from_model
    from structctl_ros.core.control.sampled_verification import verify_sampled
    plant = shear_plant(2, [(2, "displacement")])
    design = design_from_model(plant, controlled_modes=[0, 1], dt_s=1e-3, control_weight=1e-8,
                               process_noise=1e3, measurement_noise=1e-14)
    ver = verify_sampled(plant, design)
    fresh = design_delay_margin(plant, design, max_periods=3.0)
    reused = design_delay_margin(plant, design, max_periods=3.0, start_radius=ver.spectral_radius)
    assert fresh.scan_radius[0] == ver.spectral_radius
    assert reused.margin_periods == fresh.margin_periods and reused.n_evaluations == fresh.n_evaluations
    assert np.array_equal(reused.scan_radius, fresh.scan_radius)
