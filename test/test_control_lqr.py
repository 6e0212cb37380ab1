"""LQR, DLQR, pole allocation and observers against closed forms and invariants."""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.control.lqr import dlqr, lqr
from structctl_ros.core.control.observer import luenberger
from structctl_ros.core.control.pole_placement import place
from structctl_ros.core.errors import DesignError

SQ3 = np.sqrt(3.0)


def test_double_integrator_closed_form():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    res = lqr(A, B, np.eye(2), 1.0)
    np.testing.assert_allclose(res.K, [[1.0, SQ3]], rtol=1e-12)
    np.testing.assert_allclose(res.S, [[SQ3, 1.0], [1.0, SQ3]], rtol=1e-12)
    # closed loop s^2 + sqrt(3) s + 1
    np.testing.assert_allclose(np.sort_complex(res.closed_loop_poles),
                               np.sort_complex(np.roots([1.0, SQ3, 1.0])), atol=1e-12)
    assert res.residual < 1e-13 and res.stability_margin > 0


@pytest.mark.parametrize("a", [0.0, -2.0, 3.0])
@pytest.mark.parametrize("q,r", [(1.0, 1.0), (4.0, 0.25), (0.01, 7.0)])
def test_scalar_lqr_closed_form(a, q, r):
    # a S + S a - S^2 / r + q = 0  ->  S = r (a + sqrt(a^2 + q / r));  a = 0: S = sqrt(q r)
    res = lqr([[a]], [[1.0]], q, r)
    S = r * (a + np.sqrt(a * a + q / r))
    np.testing.assert_allclose(res.S, [[S]], rtol=1e-12)
    np.testing.assert_allclose(res.K, [[S / r]], rtol=1e-12)
    if a == 0.0:
        np.testing.assert_allclose(res.S, [[np.sqrt(q * r)]], rtol=1e-12)
    np.testing.assert_allclose(res.closed_loop_poles, [-np.sqrt(a * a + q / r)], rtol=1e-12)


@pytest.mark.parametrize("a,q,r", [(0.5, 1.0, 1.0), (1.2, 2.0, 0.3), (-0.7, 0.1, 5.0)])
def test_scalar_dlqr_closed_form(a, q, r):
    # S^2 + S (r - q - a^2 r) - q r = 0, positive root
    res = dlqr([[a]], [[1.0]], q, r)
    bq = r - q - a * a * r
    S = 0.5 * (-bq + np.sqrt(bq * bq + 4 * q * r))
    np.testing.assert_allclose(res.S, [[S]], rtol=1e-12)
    np.testing.assert_allclose(res.K, [[a * S / (r + S)]], rtol=1e-12)
    assert abs(res.closed_loop_poles[0]) < 1 and res.discrete


def test_cross_weight_equals_completed_square():
    # J with N is the J without N for A - B R^-1 N^T and Q - N R^-1 N^T
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    N = 0.1 * rng.normal(size=(4, 2))
    Q = np.eye(4)
    R = np.diag([1.0, 2.0])
    res = lqr(A, B, Q, R, N=N)
    Ri = np.linalg.inv(R)
    ref = lqr(A - B @ Ri @ N.T, B, Q - N @ Ri @ N.T, R)
    np.testing.assert_allclose(res.S, ref.S, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(res.K, ref.K + Ri @ N.T, rtol=1e-9, atol=1e-10)


def test_pole_placement_complex_pairs():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    B = rng.normal(size=(6, 2))
    req = np.array([-1 + 2j, -1 - 2j, -3.0, -0.5 + 5j, -0.5 - 5j, -4.0])
    res = place(A, B, req)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - B @ res.K)),
                               np.sort_complex(req), atol=1e-8)
    assert res.max_pole_error < 1e-8
    np.testing.assert_allclose(res.achieved_poles, res.requested_poles, atol=1e-8)


def test_pole_placement_repeated_within_rank_ok_and_beyond_rank_rejected():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(4, 4))
    B2 = rng.normal(size=(4, 2))
    res = place(A, B2, [-2.0, -2.0, -3.0, -3.0])
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A - B2 @ res.K).real), [-3, -3, -2, -2],
                               atol=1e-6)
    with pytest.raises(DesignError, match="repeated 3 times.*rank\\(B\\) = 2"):
        place(A, B2, [-2.0, -2.0, -2.0, -3.0])


def test_pole_placement_rejects_unpaired_complex_pole():
    A = np.zeros((2, 2))
    with pytest.raises(DesignError, match="conjugate"):
        place(A, np.eye(2), [-1 + 1j, -2.0])


def test_pole_placement_wrong_count():
    with pytest.raises(DesignError, match="expected 2 requested poles.*got 3"):
        place(np.zeros((2, 2)), np.eye(2), [-1, -2, -3])


def test_observer_duality():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(5, 5))
    C = rng.normal(size=(2, 5))
    req = [-2 + 1j, -2 - 1j, -3, -4, -5]
    obs = luenberger(A, C, req)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - obs.L @ C)),
                               np.sort_complex(np.asarray(req, complex)), atol=1e-8)
    assert obs.L.shape == (5, 2)


# ---------------------------------------------------------------- bad input

def test_not_stabilizable_names_the_mode():
    A = np.diag([2.5, -1.0])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError, match=r"stabilizable.*2\.5"):
        lqr(A, B, np.eye(2), 1.0)
    with pytest.raises(DesignError, match=r"stabilizable.*2\.5"):
        dlqr(A, B, np.eye(2), 1.0)


def test_undamped_uncontrolled_mode_is_not_stabilizable():
    # two undamped oscillators, the input only drives the first: imaginary-axis mode +-3j
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 0], A[3, 1] = -1.0, -9.0
    B = np.array([[0.0], [0.0], [1.0], [0.0]])
    with pytest.raises(DesignError, match=r"uncontrollable.*3j"):
        lqr(A, B, np.eye(4), 1.0)


def test_stable_uncontrollable_mode_is_fine():
    A = np.diag([-1.0, 0.0])
    B = np.array([[0.0], [1.0]])
    res = lqr(A, B, np.eye(2), 1.0)
    assert np.all(res.closed_loop_poles.real < 0)


def test_weights_validated():
    A = np.zeros((2, 2))
    B = np.eye(2)[:, :1]
    with pytest.raises(DesignError, match=r"Q: expected symmetric positive semidefinite.*-1"):
        lqr(A, B, np.diag([1.0, -1.0]), 1.0)
    with pytest.raises(DesignError, match=r"Q: expected a symmetric matrix"):
        lqr(A, B, [[1.0, 0.5], [0.0, 1.0]], 1.0)
    with pytest.raises(DesignError, match=r"R: expected symmetric positive definite.*0"):
        lqr(A, B, np.eye(2), 0.0)
    with pytest.raises(DesignError, match=r"R: expected symmetric positive definite"):
        lqr(A, B, np.eye(2), -1.0)


def test_shapes_validated():
    with pytest.raises(DesignError, match=r"A: expected a square matrix, got shape \(2, 3\)"):
        lqr(np.zeros((2, 3)), np.zeros((2, 1)), 1.0, 1.0)
    with pytest.raises(DesignError, match=r"B: expected shape \(3, \?\), got \(2, 1\)"):
        lqr(np.zeros((3, 3)), np.zeros((2, 1)), 1.0, 1.0)
    with pytest.raises(DesignError, match=r"Q: expected shape \(2, 2\), got \(3, 3\)"):
        lqr(np.zeros((2, 2)), np.ones((2, 1)), np.eye(3), 1.0)
    with pytest.raises(DesignError, match=r"finite"):
        lqr(np.array([[np.nan]]), [[1.0]], 1.0, 1.0)


def test_unobservable_imaginary_axis_mode_rejected():
    # oscillator with zero state weight: CARE has no stabilizing solution
    A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError):
        lqr(A, B, np.zeros((2, 2)), 1.0)
