"""Exact ZOH discretization, transition matrix, Van Loan, and the discrete plant."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from structctl_ros.core.model import channels as io
from structctl_ros.core.model.damping import rayleigh_damping
from structctl_ros.core.model.discretize import (discretize_noise_van_loan, discretize_zoh, transition_matrix)
from structctl_ros.core.errors import ConfigError, SimulationError
from structctl_ros.core.model.lumped import shear_building, spring_mass_chain
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.sim.plants import DiscretePlant, simulate_open_loop
from structctl_ros.core.model.statespace import modal_state_space, physical_state_space

DT = 0.02
N = 60


@pytest.fixture(scope="module")
def building():
    model = shear_building([2.0e3, 1.5e3, 1.0e3], [4.0e6, 3.0e6, 2.0e6])
    model = rayleigh_damping(model, alpha=0.3, beta=2.0e-3)
    acts = [io.actuator_at_dof(model, "a_top", 2)]
    sens = [io.sensor_at_dof(model, "d3", 2, "displacement"), io.sensor_at_dof(model, "acc3", 2, "acceleration")]
    return model, acts, sens, io.uniform_ground_input(model)


def _inputs():
    rng = np.random.default_rng(3)
    return 2.0e3 * rng.normal(size=(N, 1)), 1.5 * rng.normal(size=(N, 1))


def _continuous_zoh(model, u, w, x0):
    """Integrate M q'' + C q' + K q = b u - M r a_g interval by interval (held inputs)."""
    M, C, K = model.dense()
    n = model.n_dof
    b = np.zeros(n)
    b[2] = 1.0
    r = np.ones(n)
    xs = [x0]
    x = x0
    for k in range(N):
        force = b * u[k, 0] - M @ r * w[k, 0]

        def rhs(_t, z, force=force):
            q, qd = z[:n], z[n:]
            return np.concatenate([qd, np.linalg.solve(M, force - C @ qd - K @ q)])

        sol = scipy.integrate.solve_ivp(rhs, (0.0, DT), x, method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        xs.append(x)
    return np.array(xs)


@pytest.mark.parametrize("coords", ["physical", "modal"])
def test_discrete_response_equals_continuous_at_samples(building, coords):
    model, acts, sens, ground = building
    u, w = _inputs()
    if coords == "physical":
        ss = physical_state_space(model, acts, sens, ground=ground)
        to_q = np.eye(6)
    else:
        basis = modal_analysis(model)
        ss = modal_state_space(model, basis, acts, sens, ground=ground)
        to_q = scipy.linalg.block_diag(basis.shapes, basis.shapes)
    dss = discretize_zoh(ss, DT)
    assert dss.method == ("modal" if coords == "modal" else "expm")
    x0_phys = np.array([1e-3, -2e-3, 3e-3, 0.0, 0.01, -0.02])
    x0 = np.linalg.solve(to_q, x0_phys)
    x, y = simulate_open_loop(dss, u, w, x0=x0)
    ref = _continuous_zoh(model, u, w, x0_phys)
    q = x @ to_q.T
    np.testing.assert_allclose(q, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    # outputs follow the sampling convention y_k = C x_k + D u_{k-1} + F w_k (u_{-1} = 0)
    M, C, K = model.dense()
    u_prev = np.vstack([np.zeros((1, 1)), u[:-1]])
    for k in (0, 1, 17, N - 1):
        qk, qdk = ref[k, :3], ref[k, 3:]
        force = np.array([0.0, 0.0, u_prev[k, 0]]) - M @ np.ones(3) * w[k, 0]
        qdd = np.linalg.solve(M, force - C @ qdk - K @ qk)
        assert y[k, 0] == pytest.approx(qk[2], abs=1e-9 * np.abs(ref).max())
        assert y[k, 1] == pytest.approx(qdd[2], rel=1e-7, abs=1e-9)


def test_modal_per_mode_equals_augmented_expm(building):
    model, acts, sens, ground = building
    ss = modal_state_space(model, modal_analysis(model), acts, sens, ground=ground)
    fast, full = discretize_zoh(ss, DT, method="modal"), discretize_zoh(ss, DT, method="expm")
    for a, b in ((fast.Ad, full.Ad), (fast.Bd, full.Bd), (fast.Ed, full.Ed)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14 * np.abs(b).max())


def test_rigid_body_mode_closed_form():
    """Free-free chain: mode 1 has w = 0 -> Ad = [[1, dt], [0, 1]], Bd = b [dt^2/2, dt]."""
    chain = spring_mass_chain([1.0, 2.0], [5.0], fixed_left=False)
    basis = modal_analysis(chain)
    assert basis.frequencies_rad_s[0] == pytest.approx(0.0, abs=1e-6)
    ss = modal_state_space(chain, basis, [io.actuator_at_dof(chain, "f", 0)], [])
    dss = discretize_zoh(ss, 0.1)
    assert dss.method == "modal"
    np.testing.assert_allclose(dss.Ad[np.ix_([0, 2], [0, 2])], [[1.0, 0.1], [0.0, 1.0]], atol=1e-7)
    b1 = ss.B[2, 0]
    np.testing.assert_allclose(dss.Bd[[0, 2], 0], b1 * np.array([0.005, 0.1]), rtol=1e-6)


def test_non_proportional_modal_model_falls_back_to_expm():
    model = shear_building([1.0, 1.0], [100.0, 100.0], story_damping_n_s_m=[1.0, 0.0])
    ss = modal_state_space(model, modal_analysis(model), [io.actuator_at_dof(model, "f", 1)], [])
    assert discretize_zoh(ss, 0.01).method == "expm"
    with pytest.raises(ConfigError, match="method"):
        discretize_zoh(ss, 0.01, method="modal")


def test_transition_matrix_semigroup_and_oscillator_closed_form():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 5)) - 2 * np.eye(5)
    t1, t2 = 0.37, 1.21
    np.testing.assert_allclose(transition_matrix(A, t1 + t2), transition_matrix(A, t1) @ transition_matrix(A, t2),
                               rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(transition_matrix(A, 0.0), np.eye(5))
    w, t = 3.0, 0.7
    osc = np.array([[0.0, 1.0], [-w ** 2, 0.0]])
    expected = np.array([[np.cos(w * t), np.sin(w * t) / w], [-w * np.sin(w * t), np.cos(w * t)]])
    np.testing.assert_allclose(transition_matrix(osc, t), expected, atol=1e-13)


def test_van_loan_matches_numerical_integral_and_scalar_closed_form():
    A = np.array([[0.0, 1.0], [-25.0, -1.0]])
    G = np.array([[0.0], [1.0]])
    Qc = np.array([[0.7]])
    dt = 0.05
    Qd = discretize_noise_van_loan(A, G, Qc, dt)
    integrand = lambda s: (scipy.linalg.expm(A * s) @ G @ Qc @ G.T @ scipy.linalg.expm(A.T * s)).ravel()
    ref, _ = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=1e-16, epsrel=1e-12)
    np.testing.assert_allclose(Qd, ref.reshape(2, 2), rtol=1e-9, atol=1e-16)
    np.testing.assert_allclose(Qd, Qd.T)
    a, q = 2.0, 3.0
    assert discretize_noise_van_loan([[-a]], [[1.0]], [[q]], dt)[0, 0] == pytest.approx(
        q * (1 - np.exp(-2 * a * dt)) / (2 * a), rel=1e-12)


def test_bad_dt_and_qc_shape_name_the_field(building):
    model, acts, sens, ground = building
    ss = physical_state_space(model, acts, sens)
    for bad in (0.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(ConfigError) as exc:
            discretize_zoh(ss, bad)
        assert exc.value.field == "dt_s"
    with pytest.raises(ConfigError, match="Qc"):
        discretize_noise_van_loan(np.eye(2), np.ones((2, 1)), np.eye(2), 0.1)


def test_plant_sampling_convention_and_reset(building):
    model, acts, sens, ground = building
    dss = discretize_zoh(physical_state_space(model, acts, sens, ground=ground), DT)
    u, w = _inputs()
    x, y = simulate_open_loop(dss, u[:3], w[:3])
    assert np.abs(dss.D).max() > 0  # the acceleration sensor has feedthrough
    np.testing.assert_allclose(y[0], dss.C @ x[0] + dss.F @ w[0])                 # u_{-1} = 0
    np.testing.assert_allclose(y[2], dss.C @ x[2] + dss.D @ u[1] + dss.F @ w[2])  # y_k uses u_{k-1}
    np.testing.assert_allclose(x[1], dss.Ad @ x[0] + dss.Bd @ u[0] + dss.Ed @ w[0])
    plant = DiscretePlant(dss)
    plant.step(u[0], w[0])
    np.testing.assert_allclose(plant.state, x[1])
    with pytest.raises(ValueError):
        plant.state[0] = 1.0  # read-only view
    plant.reset()
    assert not plant.state.any() and plant.k == 0
    with pytest.raises(SimulationError, match="u"):
        plant.step(np.zeros(3), w[0])
    with pytest.raises(ConfigError, match="x0"):
        plant.reset(np.zeros(2))


def test_van_loan_survives_stiff_heavily_damped_modes():
    """|lambda| dt ~ 1e4: the direct block exponential overflows; the doubling path must
    still equal the closed form of a scalar stable mode, Qd = g^2 q (1 - e^{2 a dt}) / (-2 a)."""
    dt = 1e-3
    for a in (-1.0, -50.0, -1e4, -1e7):
        qd = discretize_noise_van_loan(np.array([[a]]), np.array([[2.0]]), np.array([[3.0]]), dt)
        exact = 4.0 * 3.0 * (1.0 - np.exp(2 * a * dt)) / (-2 * a)
        assert np.isfinite(qd).all()
        assert qd[0, 0] == pytest.approx(exact, rel=1e-10)
    # a stiff 2x2 block mixed with a slow one, against the Lyapunov identity
    # Qd = P - Phi P Phi^T with A P + P A^T + G Q G^T = 0 (A Hurwitz)
    A = np.array([[0.0, 1.0], [-4e6, -2e4]])  # omega = 2000 rad/s, heavily damped
    G = np.array([[0.0], [1.0]])
    P = scipy.linalg.solve_continuous_lyapunov(A, -G @ G.T)
    Phi = scipy.linalg.expm(A * dt)
    qd = discretize_noise_van_loan(A, G, np.eye(1), dt)
    np.testing.assert_allclose(qd, P - Phi @ P @ Phi.T, rtol=1e-7, atol=1e-14)


def test_plant_steps_decoupled_modes_per_mode_exactly_like_the_dense_product():
    """A 100-mode beam (200 states): the O(ns) per-mode update equals Ad @ x + Bd u + Ed w."""
    from structctl_ros.core.model.damping import modal_damping
    from structctl_ros.core.model.fem import beam_model
    from structctl_ros.core.model.modal import modal_analysis
    from structctl_ros.core.sim.plants import DiscretePlant
    from structctl_ros.core.model.statespace import modal_state_space

    beam = beam_model(length_m=2.0, n_elements=60, EI_n_m2=50.0, rho_A_kg_m=1.5)
    beam = modal_damping(beam, 0.02)
    basis = modal_analysis(beam, n_modes=100)
    acts = [io.actuator_at_point(beam, "tip", 2.0)]
    sens = [io.sensor_at_point(beam, "mid", 1.0, "velocity")]
    dss = discretize_zoh(modal_state_space(beam, basis, acts, sens), 1e-3)
    plant = DiscretePlant(dss)
    assert plant._blocks is not None, "modal model not recognised as decoupled"
    rng = np.random.default_rng(3)
    x = rng.standard_normal(dss.n_states)
    plant.reset(x)
    for _ in range(20):
        u = rng.standard_normal(1)
        x = dss.Ad @ x + dss.Bd @ u
        plant.step(u)
        np.testing.assert_allclose(plant.state, x, rtol=1e-12, atol=1e-12 * np.abs(x).max())
