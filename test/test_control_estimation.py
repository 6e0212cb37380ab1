"""Kalman-Bucy, discrete Kalman (filterpy), runtime estimators: closed forms and limits."""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.control.kalman import (discrete_kalman, filterpy_filter, kalman_bucy,
                                              kalman_bucy_covariance)
from structctl_ros.core.control.runtime import (DiscreteKalmanEstimator, KalmanBucyEstimator,
                                               OutputFeedbackLaw, Saturation, StateFeedbackLaw)
from structctl_ros.core.errors import DesignError

OSC_A = np.array([[0.0, 1.0], [-4.0, -0.2]])    # omega = 2, zeta = 0.05
OSC_B = np.array([[0.0], [1.0]])
OSC_C = np.array([[1.0, 0.0]])


@pytest.mark.parametrize("a", [0.0, -1.5, 2.0])
@pytest.mark.parametrize("q,r", [(1.0, 1.0), (9.0, 0.01)])
def test_scalar_kalman_bucy_closed_form(a, q, r):
    # 2 a P - P^2 / r + q = 0 -> P = r (a + sqrt(a^2 + q / r)); a = 0: P = sqrt(q r), L = sqrt(q / r)
    res = kalman_bucy([[a]], [[1.0]], q, r)
    P = r * (a + np.sqrt(a * a + q / r))
    np.testing.assert_allclose(res.P, [[P]], rtol=1e-12)
    np.testing.assert_allclose(res.L, [[P / r]], rtol=1e-12)
    if a == 0.0:
        np.testing.assert_allclose(res.L, [[np.sqrt(q / r)]], rtol=1e-12)
    np.testing.assert_allclose(res.filter_poles, [-np.sqrt(a * a + q / r)], rtol=1e-12)


def test_time_varying_covariance_tanh_closed_form():
    q, r, P0 = 4.0, 0.25, 3.0
    t = np.linspace(0.0, 2.0, 21)
    P = kalman_bucy_covariance([[0.0]], [[1.0]], q, r, P0, t)[:, 0, 0]
    s = np.sqrt(q * r)
    # P' = q - P^2 / r with P(0) = P0 > s:  P = s coth(t sqrt(q/r) + acoth(P0/s))
    ref = s / np.tanh(t * np.sqrt(q / r) + np.arctanh(s / P0))
    np.testing.assert_allclose(P, ref, rtol=1e-8)
    # and it tends to the steady-state solution
    Pss = kalman_bucy(OSC_A, OSC_C, 1.0, 0.01, G=OSC_B).P
    Pt = kalman_bucy_covariance(OSC_A, OSC_C, OSC_B @ OSC_B.T, 0.01, np.eye(2), [0.0, 60.0])
    np.testing.assert_allclose(Pt[-1], Pss, rtol=1e-6)


def test_discrete_kalman_approaches_kalman_bucy_first_order():
    kb = kalman_bucy(OSC_A, OSC_C, 1.0, 0.01, G=OSC_B)
    errs, gain_errs = [], []
    for dt in (4e-3, 2e-3, 1e-3):
        dk = discrete_kalman(OSC_A, OSC_B, OSC_C, 1.0, 0.01, dt, G=OSC_B)
        errs.append(np.linalg.norm(dk.P_prior - kb.P) / np.linalg.norm(kb.P))
        gain_errs.append(np.linalg.norm(dk.K / dt - kb.L) / np.linalg.norm(kb.L))
        assert dk.residual < 1e-10
    assert errs[-1] < 1e-2 and gain_errs[-1] < 2e-2
    for e0, e1 in zip(errs, errs[1:]):
        assert 1.7 < e0 / e1 < 2.3          # O(dt)
    for e0, e1 in zip(gain_errs, gain_errs[1:]):
        assert 1.7 < e0 / e1 < 2.3


def test_van_loan_qd_small_dt_limit():
    dt = 1e-4
    dk = discrete_kalman(OSC_A, OSC_B, OSC_C, 2.0, 0.01, dt, G=OSC_B)
    # Qd = int e^{As} G Q G^T e^{A^T s} ds ~ G Q G^T dt + O(dt^2);  (2,2) entry ~ 2 dt
    np.testing.assert_allclose(dk.Qd[1, 1], 2.0 * dt, rtol=1e-3)
    np.testing.assert_allclose(dk.Rd, [[0.01 / dt]])


def test_filterpy_riccati_converges_to_dare_and_matches_runtime():
    dk = discrete_kalman(OSC_A, OSC_B, OSC_C, 1.0, 0.01, 0.01, G=OSC_B)
    kf = filterpy_filter(dk, P0=100.0 * np.eye(2))
    for _ in range(3000):
        kf.predict(u=np.zeros((1, 1)))
        kf.update(np.zeros((1, 1)))
    kf.predict(u=np.zeros((1, 1)))
    np.testing.assert_allclose(kf.P, dk.P_prior, rtol=1e-8)

    # with the steady-state covariance filterpy's gain is constant = our current-estimator gain
    rng = np.random.default_rng(0)
    ys, us = rng.normal(size=(50, 1)), rng.normal(size=(50, 1))
    kf = filterpy_filter(dk)
    est = DiscreteKalmanEstimator(dk.Ad, dk.Bd, dk.C, dk.D, dk.K)
    u_prev = np.zeros(1)
    for k in range(50):
        if k:
            kf.predict(u=u_prev.reshape(1, 1))
        kf.update(ys[k].reshape(1, 1))
        xhat = est.update(k * 0.01, ys[k], u_prev)
        np.testing.assert_allclose(xhat, kf.x.ravel(), rtol=1e-9, atol=1e-12)
        u_prev = us[k]


def test_kalman_bucy_runtime_steady_state_and_determinism():
    kb = kalman_bucy(OSC_A, OSC_C, 1.0, 0.01, G=OSC_B)
    D = np.zeros((1, 1))
    e1 = KalmanBucyEstimator(OSC_A, OSC_B, OSC_C, D, kb.L, 0.01)
    e2 = KalmanBucyEstimator(OSC_A, OSC_B, OSC_C, D, kb.L, 0.01)
    y, u = np.array([0.3]), np.array([0.7])
    first = e1.update(0.0, y, u)
    assert first is e1.update(0.01, y, u)      # preallocated buffer returned, no new array
    for k in range(2, 3000):
        x1 = e1.update(0.01 * k, y, u)
    for k in range(3000):
        x2 = e2.update(0.01 * k, y, u)
    assert np.array_equal(x1, x2)             # bit-identical for identical inputs
    # constant inputs: xhat -> -(A - L C)^-1 (B u + L y)
    ref = -np.linalg.solve(OSC_A - kb.L @ OSC_C, OSC_B @ u + kb.L @ y)
    np.testing.assert_allclose(x1, ref, rtol=1e-9)


def test_laws_and_saturation():
    law = StateFeedbackLaw(np.array([[1.0, 2.0]]), saturation=Saturation([1.5]))
    np.testing.assert_array_equal(law.update(0.0, np.array([0.1, 0.2])), [-0.5])
    np.testing.assert_array_equal(law.update(0.0, np.array([1.0, 1.0])), [-1.5])
    of = OutputFeedbackLaw(np.array([[2.0]]))
    assert of.signal == "output"
    np.testing.assert_array_equal(of.update(0.0, np.array([0.25])), [-0.5])
    with pytest.raises(DesignError, match="lower < upper"):
        Saturation([1.0], [2.0])


def test_bad_noise_and_undetectable_pair():
    with pytest.raises(DesignError, match="Rv: expected symmetric positive definite"):
        kalman_bucy(OSC_A, OSC_C, 1.0, 0.0, G=OSC_B)
    with pytest.raises(DesignError, match="Qw: expected symmetric positive semidefinite"):
        kalman_bucy(OSC_A, OSC_C, -1.0, 1.0, G=OSC_B)
    A = np.diag([1.0, -1.0])
    with pytest.raises(DesignError, match=r"detectable.*1\+0j"):
        kalman_bucy(A, [[0.0, 1.0]], 1.0, 1.0)
    with pytest.raises(DesignError, match="dt_s"):
        discrete_kalman(OSC_A, OSC_B, OSC_C, 1.0, 1.0, 0.0, G=OSC_B)
