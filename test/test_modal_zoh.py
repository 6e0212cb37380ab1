"""The mode-by-mode ZOH of a large uncoupled modal model equals the augmented exponential."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from structctl_ros.core.model import discretize
from structctl_ros.core.model.discretize import MODAL_ZOH_MIN_STATES, delayed_zoh, zoh_matrices


def _modal(r: int, m: int, seed: int, *, couple: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``A = [[0, I], [-W^2, -2 Z W]]`` with frequencies from 0 (rigid) to stiff, damping ratios
    from 0 to overdamped; ``B = [0; b]``; ``couple`` adds one off-diagonal damping entry."""
    rng = np.random.default_rng(seed)
    w = np.concatenate([[0.0, 0.5], rng.uniform(1.0, 3000.0, r - 2)])
    z = np.concatenate([[0.0, 0.0], rng.uniform(0.0, 1.5, r - 2)])
    A = np.zeros((2 * r, 2 * r))
    A[:r, r:] = np.eye(r)
    A[r:, :r] = -np.diag(w**2)
    A[r:, r:] = -np.diag(2 * z * w)
    A[r + 3, r + 5] = -couple
    B = np.vstack([np.zeros((r, m)), rng.normal(size=(r, m))])
    return A, B


def _dense(A, B, dt):
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    ex = scipy.linalg.expm(aug * dt)
    return ex[:n, :n], ex[:n, n:]


def _close(a, b, rtol=1e-12):
    assert np.max(np.abs(a - b)) <= rtol * max(1.0, float(np.max(np.abs(b))))


@pytest.mark.parametrize("dt", [1e-3, 0.013])
def test_large_uncoupled_modal_zoh_equals_the_augmented_exponential(dt):
    A, B = _modal(MODAL_ZOH_MIN_STATES // 2 + 40, 3, seed=1)
    Phi, Gamma = zoh_matrices(A, B, dt)
    Phi_ref, Gamma_ref = _dense(A, B, dt)
    _close(Phi, Phi_ref)
    _close(Gamma, Gamma_ref)
    # Phi is block diagonal by construction; the undamped rigid mode integrates exactly
    r = A.shape[0] // 2
    assert Phi[0, 0] == 1.0 and Phi[0, r] == pytest.approx(dt, rel=1e-15)
    assert Gamma[0] == pytest.approx(0.5 * dt**2 * B[r], rel=1e-12)


def test_fractional_delay_of_a_large_modal_model_equals_the_dense_split():
    A, B = _modal(60, 2, seed=2)
    dt, tau = 2e-3, 0.37
    Phi, G0, G1, d = delayed_zoh(A, B, dt, 2 + tau)
    late, g_late = _dense(A, B, (1 - tau) * dt)
    early, g_early = _dense(A, B, tau * dt)
    assert d == 2
    _close(Phi, late @ early)
    _close(G0, g_late)
    _close(G1, late @ g_early)


def test_the_mode_by_mode_path_is_taken_only_for_uncoupled_large_models(monkeypatch):
    calls = []
    real = discretize._pairwise_zoh
    monkeypatch.setattr(discretize, "_pairwise_zoh", lambda *a: calls.append(1) or real(*a))
    A, B = _modal(40, 1, seed=3)
    zoh_matrices(A, B, 1e-3)
    assert calls == [1]
    coupled, _ = _modal(40, 1, seed=3, couple=1e-2)     # a coupling above roundoff: dense
    Phi, _ = zoh_matrices(coupled, B, 1e-3)
    assert calls == [1]
    _close(Phi, _dense(coupled, B, 1e-3)[0])
    B_eta = B.copy()
    B_eta[0] = 1.0                                      # an input on a displacement row: dense
    zoh_matrices(A, B_eta, 1e-3)
    small_A, small_B = _modal(MODAL_ZOH_MIN_STATES // 2 - 1, 1, seed=4)
    zoh_matrices(small_A, small_B, 1e-3)                # below the size threshold: dense
    assert calls == [1]


def test_roundoff_coupling_of_a_projected_damping_matrix_takes_the_modal_path_and_agrees():
    """Rayleigh damping projected on the modes (``Phi^T C Phi``) is diagonal only to roundoff."""
    A, B = _modal(50, 2, seed=5)
    r = A.shape[0] // 2
    rng = np.random.default_rng(6)
    noise = rng.normal(size=(r, r)) * 1e-16 * np.max(np.abs(A[r:]))
    A[r:, r:] += noise - np.diag(np.diag(noise))
    Phi, Gamma = zoh_matrices(A, B, 2e-3)
    assert not np.any(Phi[r, r + 1:r + 3])               # sampled mode by mode: no coupling kept
    Phi_ref, Gamma_ref = _dense(A, B, 2e-3)   # keeps the roundoff coupling the modal path drops
    _close(Phi, Phi_ref, rtol=1e-11)
    _close(Gamma, Gamma_ref, rtol=1e-11)
