"""IMSC closed form, modal force allocation, modal filters, modal LQR on large FE beams."""
from __future__ import annotations

import numpy as np
import pytest

from _control_fixtures import damped_beam, modal_plant, physical_plant
from structctl_ros.core.control.lqr import closed_loop_check, lqr, modal_lqr
from structctl_ros.core.control.modal_control import (imsc, imsc_gains, modal_filter_matrix,
                                                     modal_forces_to_actuators,
                                                     modal_to_physical_gain)
from structctl_ros.core.errors import DesignError


@pytest.mark.parametrize("omega", [0.3, 1.0, 17.0, 850.0])
@pytest.mark.parametrize("r", [1e-4, 0.1, 1.0, 30.0])
def test_imsc_closed_form_equals_2x2_care(omega, r):
    A = np.array([[0.0, omega], [-omega, 0.0]])      # z = [omega eta, eta']
    b = np.array([[0.0], [1.0]])
    care = lqr(A, b, np.eye(2), r)
    g, h = imsc_gains([omega], r)
    # f = -(g/omega)(omega eta) - h eta'
    np.testing.assert_allclose(care.K, [[g[0] / omega, h[0]]], rtol=1e-10, atol=1e-10)
    # closed loop eta'' + h eta' + (omega^2 + g) eta = 0, omega_c^2 = omega sqrt(omega^2 + 1/r)
    wc2 = omega * np.sqrt(omega ** 2 + 1.0 / r)
    np.testing.assert_allclose(omega ** 2 + g[0], wc2, rtol=1e-10)
    np.testing.assert_allclose(np.sort_complex(care.closed_loop_poles),
                               np.sort_complex(np.roots([1.0, h[0], wc2])), rtol=1e-8)


def test_imsc_gains_reject_bad_input():
    with pytest.raises(DesignError, match="r: expected positive"):
        imsc_gains([1.0], 0.0)
    with pytest.raises(DesignError, match="omega_rad_s: expected positive"):
        imsc_gains([0.0], 1.0)


def test_modal_force_allocation_exact_and_least_squares():
    rng = np.random.default_rng(2)
    Gm = rng.normal(size=(3, 6))
    Bsq = rng.normal(size=(3, 3))
    K, res, exact = modal_forces_to_actuators(Bsq, Gm)
    assert exact and res < 1e-12
    np.testing.assert_allclose(Bsq @ K, Gm, atol=1e-12)
    Bthin = rng.normal(size=(3, 2))
    K, res, exact = modal_forces_to_actuators(Bthin, Gm)
    Pperp = np.eye(3) - Bthin @ np.linalg.pinv(Bthin)
    assert not exact
    np.testing.assert_allclose(res, np.linalg.norm(Pperp @ Gm) / np.linalg.norm(Gm), rtol=1e-10)
    with pytest.raises(DesignError, match="node of a controlled mode"):
        modal_forces_to_actuators(np.array([[1.0, 2.0], [2.0, 4.0]]), Gm[:2])


def test_imsc_on_beam_places_each_mode_independently():
    model, basis = damped_beam(20, zeta=0.0, left="pinned", right="pinned", n_modes=6)
    ss = modal_plant(model, basis, [0.21, 0.47], [0.5])
    N = basis.n_modes
    res = imsc(basis.frequencies_rad_s, ss.B[N:], 0.01, modes=[0, 1])
    assert res.exact and res.force_residual < 1e-10
    w = basis.frequencies_rad_s[:2]
    expected = np.concatenate([np.roots([1.0, h, wi * np.sqrt(wi ** 2 + 100.0)])
                               for wi, h in zip(w, res.h)])
    np.testing.assert_allclose(np.sort_complex(res.closed_loop_poles), np.sort_complex(expected),
                               rtol=1e-8)


def test_modal_filter_extracts_modal_coordinates():
    model, basis = damped_beam(15, zeta=0.01, n_modes=8)
    eta = np.arange(1.0, 9.0)
    q = basis.shapes @ eta
    W = modal_filter_matrix(model.mass, basis.shapes, [1, 4])
    np.testing.assert_allclose(W @ q, eta[[1, 4]], rtol=1e-9)




@pytest.mark.parametrize("n_elements", [50, 100])
def test_modal_lqr_verified_on_full_physical_fe_beam(n_elements):
    # the issue: python-control lqr fails / is unstable on the full 200-state model.
    model, basis = damped_beam(n_elements, zeta=0.002)        # all modes damped
    phys, acts, _ = physical_plant(model, [0.4, 1.0], [1.0])
    n = model.n_dof
    Bq = np.column_stack([a.influence for a in acts])
    Bm = basis.shapes.T @ Bq
    res = modal_lqr(basis.frequencies_rad_s, Bm, 1e-3 * np.eye(2), modes=[0, 1, 2],
                    damping_ratios=basis.damping_ratios)
    assert res.reduced.residual < 1e-12
    K_phys = modal_to_physical_gain(res.K_modal, model.mass, basis.shapes, res.modes)
    poles, margin = closed_loop_check(phys.A - phys.B @ K_phys)   # raises if unstable
    assert poles.size == 2 * n and margin > 0
    # the controlled modes' poles are exactly those of the reduced design
    red = res.reduced.closed_loop_poles
    dist = [np.min(np.abs(poles - p)) / abs(p) for p in red]
    assert max(dist) < 1e-6


def test_modal_lqr_500_element_beam_sparse_truncation():
    # 500 elements: 1000 DOFs; sparse modal analysis, verification on the 120 lowest modes
    model, basis = damped_beam(500, zeta=0.002, n_modes=120)
    ss = modal_plant(model, basis, [0.3, 0.7, 1.0], [1.0])
    N = basis.n_modes
    res = modal_lqr(basis.frequencies_rad_s, ss.B[N:], 1e-4 * np.eye(3), modes=[0, 1, 2, 3],
                    damping_ratios=basis.damping_ratios)
    assert res.n_modes_verified == 120
    assert res.least_stable_pole.real < 0
    assert res.full_closed_loop_poles.size == 240
    # the controlled modes got damped: damping ratios of the reduced closed loop >> 0.002
    p = res.reduced.closed_loop_poles
    assert np.min(-p.real / np.abs(p)) > 0.01


def test_modal_lqr_rejects_undamped_residual_modes():
    model, basis = damped_beam(20, zeta=0.0, n_modes=6)
    ss = modal_plant(model, basis, [1.0], [1.0])
    with pytest.raises(DesignError, match=r"full-model closed loop.*Re\(lambda\) >= "):
        modal_lqr(basis.frequencies_rad_s, ss.B[6:], 1.0, modes=[0, 1])
