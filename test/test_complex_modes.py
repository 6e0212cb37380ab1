"""Complex modes of generally damped structures and complex-modal control (sec. 8.10)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from structctl_ros.core.control.complex_modal_control import (complex_imsc, complex_imsc_gains,
                                                              complex_modal_lqr)
from structctl_ros.core.control.lqr import lqr
from structctl_ros.core.model.damping import rayleigh_damping
from structctl_ros.core.errors import ModelError
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.lumped import spring_mass_chain
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.complex_modes import (complex_modes, modal_quadratic_forms,
                                                    real_modal_form, symmetric_first_order_form)

X_DAMPER = 0.6


def _beam(c_n_s_m, n_elements=10):
    """Clamped-free unit beam with a dashpot to ground at x = 0.6 (non-proportional)."""
    model = beam_model(length_m=1.0, n_elements=n_elements, EI_n_m2=1.0, rho_A_kg_m=1.0)
    row = model.point_interpolation(X_DAMPER)
    return model, model.with_damping(c_n_s_m * np.outer(row, row))


@pytest.fixture(scope="module")
def damped_beam():
    model, damped = _beam(0.05)
    return model, damped, complex_modes(damped)


def _chain():
    # dashpots only between m1-m2 and m2-m3 (not proportional to M or K)
    model = spring_mass_chain([1.0, 2.0, 1.5], [100.0, 50.0, 80.0], dampers_n_s_m=[0.0, 3.0, 0.2])
    M = model.dense()[0]
    Bq = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return model, np.vstack([np.zeros((3, 2)), np.linalg.solve(M, Bq)])


def test_left_and_right_eigenvectors_are_biorthonormal(damped_beam):
    _, damped, cm = damped_beam
    U, V, lam, A = cm.right, cm.left, cm.eigenvalues, cm.A
    Vh = V.conj().T
    scale = np.max(np.abs(lam))
    np.testing.assert_allclose(A @ U, U * lam, atol=1e-9 * scale)           # right eigenvectors
    np.testing.assert_allclose(Vh @ A, lam[:, None] * Vh, atol=1e-9 * scale * np.max(np.abs(Vh)))
    np.testing.assert_allclose(Vh @ U, np.eye(lam.size), atol=1e-10)
    D = Vh @ A @ U
    np.testing.assert_allclose(D - np.diag(np.diag(D)), 0, atol=1e-10 * scale)
    np.testing.assert_allclose(np.diag(D), lam, atol=1e-10 * scale)
    # symmetric form: the same right eigenvectors are A_s-orthogonal in the transpose sense
    As, Bs = symmetric_first_order_form(damped)
    G = U.T @ As @ U
    assert np.max(np.abs(G - np.diag(np.diag(G)))) < 1e-10 * np.max(np.abs(np.diag(G)))
    np.testing.assert_allclose(U.T @ Bs @ U, -np.diag(lam * np.diag(G)),
                               atol=1e-8 * scale * np.max(np.abs(G)))


def test_discrete_damper_gives_complex_modes_with_consistent_damping(damped_beam):
    model, damped, cm = damped_beam
    assert not modal_analysis(damped).is_proportionally_damped
    m, c, k = modal_quadratic_forms(damped, cm)
    # psi^H (lambda^2 M + lambda C + K) psi = 0 with real m, c, k: zeta = c / (2 sqrt(k m))
    np.testing.assert_allclose(cm.damping_ratios, c / (2.0 * np.sqrt(k * m)), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(cm.natural_frequencies_rad_s, np.sqrt(k / m), rtol=1e-9)
    # conjugate pairs, and genuinely complex shapes (a proportional model has real ones)
    np.testing.assert_array_equal(cm.eigenvalues[1::2], np.conj(cm.eigenvalues[0::2]))
    assert np.min(np.max(np.abs(cm.shapes[:, 0:10:2].imag), axis=0)) > 1e-4
    prop = complex_modes(rayleigh_damping(model, alpha=0.01, beta=1e-4))
    assert np.max(np.abs(prop.shapes.imag)) < 1e-9


def test_light_damper_matches_first_order_perturbation():
    # lambda_j = j w_j - c phi_j(x_d)^2 / 2 + c^2 lambda_2 + O(c^3) with lambda_2 imaginary (the
    # O(c^2) term of a symmetric perturbation of j w_j only shifts the frequency), so
    # zeta_j = c phi_j^2 / (2 w_j) (1 + O(c^2)): the relative deviation quadruples when c doubles
    model, _ = _beam(0.0)
    basis = modal_analysis(model, n_modes=3)
    phi_d = model.point_interpolation(X_DAMPER) @ basis.shapes
    dev = []
    for c in (0.05, 0.1):
        zeta = complex_modes(_beam(c)[1]).damping_ratios[0:6:2]
        pert = c * phi_d ** 2 / (2.0 * basis.frequencies_rad_s)
        dev.append(np.abs(zeta / pert - 1.0))
    assert np.all(dev[0] < 1e-4)
    np.testing.assert_allclose(dev[1] / dev[0], 4.0, rtol=0.02)


def test_complex_modal_coordinates_decouple_the_free_response(damped_beam):
    _, _, cm = damped_beam
    x0 = np.random.default_rng(0).normal(size=cm.A.shape[0])
    t = 0.37
    xt = sla.expm(cm.A * t) @ x0
    np.testing.assert_allclose(cm.modal_coordinates(xt),
                               np.exp(cm.eigenvalues * t) * cm.modal_coordinates(x0), atol=1e-9 * np.max(np.abs(cm.modal_coordinates(x0))))
    np.testing.assert_allclose(cm.state(cm.modal_coordinates(x0)), x0, atol=1e-10)


def test_real_modal_form_is_a_real_block_diagonal_similarity(damped_beam):
    _, _, cm = damped_beam
    form = real_modal_form(cm)
    ns = cm.A.shape[0]
    np.testing.assert_allclose(form.T_inv @ form.T, np.eye(ns), atol=1e-10)
    scale = np.max(np.abs(cm.eigenvalues))
    np.testing.assert_allclose(form.T_inv @ cm.A @ form.T, form.Lambda, atol=1e-9 * scale)
    lam0 = cm.eigenvalues[0]
    np.testing.assert_allclose(form.Lambda[:2, :2], [[lam0.real, lam0.imag], [-lam0.imag, lam0.real]])


def test_overdamped_mode_gives_real_blocks():
    model = spring_mass_chain([1.0, 1.0], [1.0, 1.0], dampers_n_s_m=[6.0, 0.0])
    cm = complex_modes(model)
    form = real_modal_form(cm)
    sizes = sorted(b.size for b in form.blocks)
    assert sizes == [1, 1, 2]                       # one overdamped pair -> two real eigenvalues
    real = cm.eigenvalues[np.abs(cm.eigenvalues.imag) == 0]
    np.testing.assert_allclose(cm.damping_ratios[np.abs(cm.eigenvalues.imag) == 0], 1.0)
    assert np.all(real.real < 0)
    np.testing.assert_allclose(form.T_inv @ cm.A @ form.T, form.Lambda, atol=1e-12)


def test_undamped_rigid_body_mode_is_defective():
    free = spring_mass_chain([1.0, 1.0], [1.0], fixed_left=False)
    with pytest.raises(ModelError, match="defective"):
        complex_modes(free)


# ---------------------------------------------------------------- complex-modal control

def test_modal_space_lqr_equals_full_lqr():
    model, B = _chain()
    cm = complex_modes(model)
    Q = np.diag([3.0, 1.0, 2.0, 0.1, 0.2, 0.3])
    R = np.diag([1.0, 0.5])
    full = lqr(cm.A, B, Q, R)
    res = complex_modal_lqr(cm, B, R, Q=Q)
    np.testing.assert_allclose(res.K_full, full.K, rtol=1e-9, atol=1e-12 * np.max(np.abs(full.K)))
    np.testing.assert_allclose(np.sort_complex(res.full_closed_loop_poles),
                               np.sort_complex(full.closed_loop_poles), atol=1e-9)
    np.testing.assert_allclose(res.reduced.S, res.T.T @ full.S @ res.T, rtol=1e-8,
                               atol=1e-10 * np.max(np.abs(res.reduced.S)))


def test_block_lqr_leaves_the_other_pairs_alone():
    model, B = _chain()
    cm = complex_modes(model)
    res = complex_modal_lqr(cm, B, 0.1, blocks=[1])
    Lc = res.W @ cm.A @ res.T
    expected = np.concatenate([np.linalg.eigvals(Lc - res.W @ B @ res.K_modal),
                               cm.eigenvalues[[0, 1, 4, 5]]])
    np.testing.assert_allclose(np.sort_complex(res.full_closed_loop_poles), np.sort_complex(expected),
                               atol=1e-9)


def test_complex_imsc_closed_form_pole_and_no_effect_on_other_pairs():
    model, B = _chain()
    cm = complex_modes(model)
    q, r = 4.0, 0.5
    res = complex_imsc(cm, B, blocks=[0], q=q, r=r)        # 2 actuators, 1 pair: exact
    lam = cm.eigenvalues[0]
    target = 1j * lam.imag - np.sqrt(lam.real ** 2 + q / r)
    assert res.exact and res.force_residual < 1e-12
    np.testing.assert_allclose(res.target_poles, [target], rtol=1e-14)
    np.testing.assert_allclose(complex_imsc_gains(lam, q, r), lam.real + np.sqrt(lam.real ** 2 + q / r))
    expected = np.concatenate([[target, np.conj(target)], cm.eigenvalues[2:]])
    np.testing.assert_allclose(np.sort_complex(res.full_closed_loop_poles), np.sort_complex(expected),
                               atol=1e-9)
    mu = -3.0 + 9.0j
    placed = complex_imsc(cm, B, blocks=[1], targets=[mu])
    expected = np.concatenate([[mu, np.conj(mu)], cm.eigenvalues[[0, 1, 4, 5]]])
    np.testing.assert_allclose(np.sort_complex(placed.full_closed_loop_poles), np.sort_complex(expected),
                               atol=1e-9)


def test_complex_imsc_with_too_few_actuators_is_least_squares():
    model, B = _chain()
    cm = complex_modes(model)
    res = complex_imsc(cm, B[:, :1], blocks=[0], q=4.0, r=0.5)   # one force, two modal forces
    assert not res.exact and res.force_residual > 1e-3
