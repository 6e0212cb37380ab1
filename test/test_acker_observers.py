"""Ackermann's formula and Luenberger observers (full / reduced order) against theory."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from structctl_ros.core.control.lqr import lqr
from structctl_ros.core.control.observer import (ReducedOrderEstimator, discrete_luenberger, luenberger,
                                                 luenberger_estimator, observer_poles_from_controller,
                                                 reduced_order_observer)
from structctl_ros.core.control.pole_placement import AckermannResult, acker, place
from structctl_ros.core.model.discretize import zoh_matrices
from structctl_ros.core.errors import DesignError


def _textbook_acker(A, b, poles):
    """``K = e_n^T Ctrb^-1 phi(A)`` formed literally (independent of the implementation)."""
    n = A.shape[0]
    ctrb = np.column_stack([np.linalg.matrix_power(A, k) @ b for k in range(n)])
    c = np.real(np.poly(poles))
    phi = sum(ck * np.linalg.matrix_power(A, n - k) for k, ck in enumerate(c))
    return np.linalg.solve(ctrb.T, np.eye(n)[-1]) @ phi


def _plant(seed, n, m, p):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(p, n))


# ---------------------------------------------------------------- Ackermann

def test_acker_inverted_pendulum_double_pole():
    # phi(A) = A^2 + 4 A + 4 I = [[24.6, 4], [82.4, 24.6]], Ctrb = [[0, 1], [1, 0]] -> K = [24.6, 4]
    A = np.array([[0.0, 1.0], [20.6, 0.0]])
    B = np.array([[0.0], [1.0]])
    res = place(A, B, [-2.0, -2.0])
    assert isinstance(res, AckermannResult) and res.method == "acker"
    np.testing.assert_allclose(res.K, [[24.6, 4.0]], rtol=1e-13)
    np.testing.assert_allclose(np.linalg.eigvals(A - B @ res.K), [-2.0, -2.0], atol=1e-8)
    np.testing.assert_allclose(res.achieved_polynomial, [1.0, 4.0, 4.0], rtol=1e-13)
    assert res.polynomial_residual < 1e-14 and res.max_pole_error < 1e-8


def test_acker_triple_pole_matches_characteristic_polynomial():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [6.0, -11.0, 6.0]]) + np.diag([0.3, -0.2, 0.1])
    b = np.array([0.5, -1.0, 2.0])
    res = acker(A, b, [-1.5, -1.5, -1.5])
    # (s + 1.5)^3 = s^3 + 4.5 s^2 + 6.75 s + 3.375
    np.testing.assert_allclose(np.real(np.poly(A - np.outer(b, res.K))), [1.0, 4.5, 6.75, 3.375],
                               rtol=1e-10)
    np.testing.assert_allclose(res.K[0], _textbook_acker(A, b, [-1.5] * 3), rtol=1e-10)
    # a triple eigenvalue is only eps^(1/3)-accurate; the polynomial is what is judged
    assert res.max_pole_error < 1e-4 and res.polynomial_residual < 1e-12


def test_acker_repeated_complex_pair_and_multiple_real_pole():
    A, B, _ = _plant(7, 6, 1, 1)
    req = [-1 + 2j, -1 - 2j, -1 + 2j, -1 - 2j, -3.0, -3.0]
    res = place(A, B, req)
    np.testing.assert_allclose(np.real(np.poly(A - B @ res.K)), np.real(np.poly(req)), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(res.K[0], _textbook_acker(A, B[:, 0], req), rtol=1e-7)


def test_single_input_gain_is_unique_acker_equals_place_poles():
    A, B, _ = _plant(8, 5, 1, 1)
    req = [-1 + 1j, -1 - 1j, -2.0, -3.0, -4.0]
    np.testing.assert_allclose(acker(A, B, req).K, place(A, B, req, method="YT").K, rtol=1e-8)


def test_acker_uncontrollable_names_the_mode():
    with pytest.raises(DesignError, match=r"controllable.*2\+0j"):
        acker(np.diag([1.0, 2.0]), [1.0, 0.0], [-1.0, -2.0])
    with pytest.raises(DesignError, match="single input column"):
        acker(np.eye(2), np.eye(2), [-1.0, -2.0])


# ---------------------------------------------------------------- full-order observers

def test_observer_poles_from_controller_rules():
    pc = np.array([-1 + 4j, -1 - 4j, -2.0, -0.5 + 1j, -0.5 - 1j])
    radial = observer_poles_from_controller(pc, factor=3.0)
    wn_c, wn_o = np.abs(pc), np.abs(radial)
    np.testing.assert_allclose(np.sort(wn_o), 3.0 * np.sort(wn_c), rtol=1e-14)
    np.testing.assert_allclose(np.sort(-radial.real / wn_o), np.sort(-pc.real / wn_c), rtol=1e-14)
    real = observer_poles_from_controller(pc, factor=3.0, rule="real")
    np.testing.assert_allclose(np.sort(real.imag), np.sort(pc.imag), atol=0)
    np.testing.assert_allclose(np.sort(real.real), np.sort(3.0 * pc.real), rtol=1e-14)
    # the two slowest: the pair -0.5 +- 1j; three: a split pair -> one real pole at -|p|
    np.testing.assert_allclose(observer_poles_from_controller(pc, factor=2.0, count=2),
                               [-1 + 2j, -1 - 2j], rtol=1e-14)
    np.testing.assert_allclose(observer_poles_from_controller(pc, factor=2.0, count=4)[-1],
                               -2.0 * np.sqrt(17.0), rtol=1e-14)


def test_full_order_observer_requested_and_derived_poles():
    A, B, C = _plant(5, 5, 2, 1)
    req = [-2.0, -2.0, -2.0, -3 + 1j, -3 - 1j]        # single output: any multiplicity
    obs = luenberger(A, C, req)
    np.testing.assert_allclose(np.real(np.poly(A - obs.L @ C)), np.real(np.poly(req)), rtol=1e-9)
    K = lqr(A, B, np.eye(5), 1.0)
    obs2 = luenberger(A, C, controller_poles=K.closed_loop_poles, factor=5.0)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - obs2.L @ C)),
                               np.sort_complex(5.0 * K.closed_loop_poles), rtol=1e-8)
    with pytest.raises(DesignError, match="exactly one"):
        luenberger(A, C)


def test_discrete_full_order_error_decays_at_the_requested_rate():
    A, B, C = _plant(11, 5, 2, 2)
    D = np.array([[0.3, 0.0], [0.0, -0.2]])
    dt, N, sigma = 0.01, 300, -4.0
    req = [sigma + 3j, sigma - 3j, sigma + 7j, sigma - 7j, sigma]
    res = discrete_luenberger(A, B, C, dt, req, D=D)
    np.testing.assert_allclose(res.observer_poles, np.exp(np.asarray(req) * dt), atol=1e-12)
    est = luenberger_estimator(res)
    Ad, Bd = zoh_matrices(A, B, dt)
    rng = np.random.default_rng(2)
    x, u_prev = rng.normal(size=5), np.zeros(2)
    errors = []
    for k in range(N + 1):
        xh = est.update(k * dt, C @ x + D @ u_prev, u_prev).copy()
        errors.append(x - xh)
        u = rng.normal(size=2)                       # arbitrary excitation: error is independent of it
        x, u_prev = Ad @ x + Bd @ u, u
    F = (np.eye(5) - res.L @ C) @ Ad
    np.testing.assert_allclose(errors[N], np.linalg.matrix_power(F, N) @ errors[0],
                               atol=1e-9 * np.linalg.norm(errors[0]))
    # |z_i|^N = exp(sigma N dt) for every pole: ||e_N|| / ||e_0|| within cond(V)^{+-1} of it
    kappa = np.linalg.cond(np.linalg.eig(F)[1])
    ratio = np.linalg.norm(errors[N]) / np.linalg.norm(errors[0])
    decay = np.exp(sigma * N * dt)
    assert decay / kappa <= ratio <= decay * kappa


# ---------------------------------------------------------------- reduced-order observers

def test_reduced_order_error_dynamics_and_separation():
    A, B, C = _plant(13, 6, 2, 2)
    req = np.array([-3.0, -4.0, -5 + 2j, -5 - 2j])
    obs = reduced_order_observer(A, B, C, req)
    np.testing.assert_allclose(obs.observer_poles, req, atol=1e-9)
    # e = w - what = T x - v with T = R - L C obeys e' = F e iff T A - F T = G_y C and T B = G_u
    T = obs.S[2:] - obs.L @ C
    np.testing.assert_allclose(T @ A - obs.F @ T, obs.G_y @ C, atol=1e-10)
    np.testing.assert_allclose(T @ B, obs.G_u, atol=1e-12)
    # xhat = x when the observer state is exact (v = T x)
    x = np.random.default_rng(0).normal(size=6)
    np.testing.assert_allclose(obs.M_y @ C @ x + obs.M_v @ (T @ x), x, atol=1e-12)
    # separation: plant + reduced observer + u = -K xhat has eig(A - B K) U eig(F)
    pc = np.array([-1.0, -1.5, -2 + 1j, -2 - 1j, -2.5, -3.5])
    K = place(A, B, pc).K
    Acl = np.block([[A - B @ K @ obs.M_y @ C, -B @ K @ obs.M_v],
                    [obs.G_y @ C - obs.G_u @ K @ obs.M_y @ C, obs.F - obs.G_u @ K @ obs.M_v]])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(Acl)),
                               np.sort_complex(np.concatenate([pc, req])), atol=1e-7)


def test_reduced_order_C_identity_estimates_the_unmeasured_states():
    A, B, _ = _plant(17, 4, 1, 1)
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    obs = reduced_order_observer(A, B, C, [-6.0, -6.0])     # repeated: 2 outputs, rank 2
    assert np.array_equal(obs.S, np.eye(4))
    np.testing.assert_allclose(obs.M_y, np.vstack([np.eye(2), obs.L]), atol=0)
    np.testing.assert_allclose(obs.F, A[2:, 2:] - obs.L @ A[:2, 2:], atol=1e-14)
    np.testing.assert_allclose(np.linalg.eigvals(obs.F), [-6.0, -6.0], atol=1e-6)


def test_discrete_reduced_order_estimator_decays_at_the_requested_rate():
    A, B, C = _plant(19, 6, 2, 2)
    D = np.array([[0.1, 0.0], [0.2, 0.4]])
    dt, N, sigma = 0.02, 200, -3.0
    req = [sigma + 2j, sigma - 2j, sigma + 5j, sigma - 5j]
    obs = reduced_order_observer(A, B, C, req, D=D, dt_s=dt)
    np.testing.assert_allclose(obs.observer_poles, np.exp(np.asarray(req) * dt), atol=1e-12)
    est = ReducedOrderEstimator(obs, x0=np.ones(6))
    Ad, Bd = zoh_matrices(A, B, dt)
    rng = np.random.default_rng(4)
    x, u_prev, R = rng.normal(size=6), np.zeros(2), obs.S[2:]
    err = []
    for k in range(N + 1):
        y = C @ x + D @ u_prev
        xh = est.update(k * dt, y, u_prev).copy()
        np.testing.assert_allclose(C @ xh, C @ x, atol=1e-10)     # measured part is exact
        err.append(R @ (x - xh))
        u = rng.normal(size=2)
        x, u_prev = Ad @ x + Bd @ u, u
    np.testing.assert_allclose(err[N], np.linalg.matrix_power(obs.F, N) @ err[0],
                               atol=1e-9 * np.linalg.norm(err[0]))
    kappa = np.linalg.cond(np.linalg.eig(obs.F)[1])
    ratio = np.linalg.norm(err[N]) / np.linalg.norm(err[0])
    assert np.exp(sigma * N * dt) / kappa <= ratio <= np.exp(sigma * N * dt) * kappa


def test_sampled_continuous_reduced_observer_at_rest_decays_as_exp_F_t():
    A, B, C = _plant(23, 4, 1, 1)
    obs = reduced_order_observer(A, B, C, controller_poles=[-1 + 1j, -1 - 1j, -2.0, -3.0], factor=3.0)
    np.testing.assert_allclose(np.sort_complex(obs.observer_poles), [-6.0, -3 - 3j, -3 + 3j], atol=1e-9)
    dt, N = 0.01, 100
    est = ReducedOrderEstimator(obs, dt_s=dt, x0=[1.0, -2.0, 0.5, 3.0])
    R = obs.S[1:]
    e0 = -R @ est.update(0.0, [0.0], [0.0]).copy()        # plant at rest: x = 0, y = 0
    for k in range(1, N + 1):
        xh = est.update(k * dt, [0.0], [0.0])
    np.testing.assert_allclose(-R @ xh, sla.expm(obs.F * N * dt) @ e0, atol=1e-12)


def test_reduced_order_bad_input():
    A, B, C = _plant(29, 4, 1, 2)
    with pytest.raises(DesignError, match="full row rank"):
        reduced_order_observer(A, B, np.vstack([C[0], C[0]]), [-1.0, -2.0])
    with pytest.raises(DesignError, match="expected 2 poles"):
        reduced_order_observer(A, B, C, [-1.0, -2.0, -3.0])
    with pytest.raises(DesignError, match="unobservable"):
        reduced_order_observer(np.diag([1.0, 2.0, 3.0]), np.ones((3, 1)), [[1.0, 1.0, 0.0]],
                               [-1.0, -2.0])
    with pytest.raises(DesignError, match="dt_s"):
        ReducedOrderEstimator(reduced_order_observer(A, B, C, [-1.0, -2.0]))
