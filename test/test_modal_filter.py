"""Modal filters of a distributed sensor array (Meirovitch sec. 8.5) against theory."""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.control.modal_control import modal_filter_matrix
from structctl_ros.core.control.modal_filter import (interpolation_operator, sensor_array_filter,
                                                     sensor_shapes)
from structctl_ros.core.errors import DesignError
from structctl_ros.core.model.fem import beam_model, rod_model
from structctl_ros.core.model.modal import modal_analysis

MODELLED = np.arange(5)


def _beam(n_elements, left="clamped", right="free", n_modes=None):
    model = beam_model(length_m=1.0, n_elements=n_elements, EI_n_m2=1.0, rho_A_kg_m=1.0,
                       left=left, right=right)
    return model, modal_analysis(model, n_modes=n_modes)


@pytest.fixture(scope="module")
def beam20():
    return _beam(20)                      # 40 DOFs, all 40 modes: the "true" response basis


def _response(basis, seed):
    """Random modal amplitudes inside the quasi-static envelope a_k = (w_1 / w_k)^2."""
    w = basis.frequencies_rad_s
    a = (w[0] / w) ** 2
    return a * np.random.default_rng(seed).uniform(-1.0, 1.0, w.size), a


@pytest.mark.parametrize("method", ["interpolation", "least_squares"])
def test_dense_array_recovers_modal_coordinates_within_predicted_error(beam20, method):
    model, basis = beam20
    x = np.linspace(0.0, 1.0, 41)[1:]                    # 40 displacement / velocity sensors
    filt = sensor_array_filter(model, basis, x, modes=MODELLED, method=method)
    phi_s = sensor_shapes(model, basis.shapes, x)
    for seed in range(5):
        eta, a = _response(basis, seed)
        eta_dot = _response(basis, 100 + seed)[0] * basis.frequencies_rad_s[0]
        q, q_dot = basis.shapes @ eta, basis.shapes @ eta_dot
        y = np.array([model.point_interpolation(xj) @ q for xj in x])   # sensors read the FE field
        np.testing.assert_allclose(y, phi_s @ eta, atol=1e-13)
        y_dot = np.array([model.point_interpolation(xj) @ q_dot for xj in x])
        bound = filt.error_bound(a)
        assert np.all(np.abs(filt.apply(y) - eta[MODELLED]) <= bound * (1 + 1e-9) + 1e-14)
        bound_dot = filt.error_bound(a * basis.frequencies_rad_s[0])
        assert np.all(np.abs(filt.apply(y_dot) - eta_dot[MODELLED]) <= bound_dot * (1 + 1e-9) + 1e-14)
    # the predicted error is small for a dense array: below 1e-4 of the mode-1 amplitude
    assert np.max(filt.error_bound(a)) < 1e-4


def test_interpolation_filter_is_the_mass_weighted_filter_of_the_interpolated_profile(beam20):
    model, basis = beam20
    x = np.linspace(0.0, 1.0, 41)[1:]
    P = interpolation_operator(model, x)
    filt = sensor_array_filter(model, basis, x, modes=MODELLED)
    np.testing.assert_allclose(filt.W, modal_filter_matrix(model.mass, basis.shapes, MODELLED) @ P,
                               rtol=1e-13, atol=1e-15)
    # a cubic through the clamp (w = w' = 0 at x = 0) with w'' = 0 at the free end is rebuilt exactly
    xn = np.linspace(0.0, 1.0, 21)
    cubic = lambda s: s * s * (3.0 - s)                  # w(0) = w'(0) = 0, w''(1) = 0
    w_rows = np.array([model.point_interpolation(v) for v in xn])
    s_rows = np.array([model.point_interpolation.slope(v) for v in xn])
    q = w_rows.T @ cubic(xn) + s_rows.T @ (6.0 * xn - 3.0 * xn ** 2)
    np.testing.assert_allclose(P @ cubic(x), q, atol=1e-12)


@pytest.mark.parametrize("interpolation,order", [("cubic", 4), ("linear", 2)])
def test_quadrature_error_converges_at_the_interpolation_order(interpolation, order):
    # the FE mesh (80 elements) is finer than the arrays, so the shapes are smooth at the
    # sensor scale and the spline error bound ~ h^4 |w''''| (linear: h^2 |w''|) applies
    model, basis = _beam(80, n_modes=30)
    errors = [sensor_array_filter(model, basis, np.linspace(0, 1, s + 1)[1:], modes=range(4),
                                  interpolation=interpolation).retained_error for s in (10, 20, 40)]
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 0.7 * 2 ** order) and np.all(ratios < 1.6 * 2 ** order), ratios


def test_least_squares_is_exact_in_the_modelled_modes_and_interpolation_is_not(beam20):
    model, basis = beam20
    x = np.linspace(0.0, 1.0, 11)[1:]
    eta = np.zeros(basis.n_modes)
    eta[MODELLED] = [1.0, -0.5, 0.3, 0.2, -0.1]
    y = sensor_shapes(model, basis.shapes, x) @ eta
    ls = sensor_array_filter(model, basis, x, modes=MODELLED, method="least_squares")
    np.testing.assert_allclose(ls.apply(y), eta[MODELLED], atol=1e-12)
    assert ls.retained_error < 1e-12 and ls.condition < 10
    quad = sensor_array_filter(model, basis, x, modes=MODELLED)
    err = np.abs(quad.apply(y) - eta[MODELLED])
    assert 1e-6 < np.max(err) <= np.max(quad.error_bound(np.abs(eta))) * (1 + 1e-9)


def test_rod_with_a_sensor_at_every_node_is_exact():
    # linear rod elements: the nodal values are the DOFs, so interpolation through them is exact
    model = rod_model(length_m=2.0, n_elements=16, EA_n=3.0, rho_A_kg_m=0.5)
    basis = modal_analysis(model)
    filt = sensor_array_filter(model, basis, np.linspace(0.0, 2.0, 17)[1:], modes=range(6))
    assert filt.retained_error < 1e-12 and np.max(filt.spillover) < 1e-12


def test_bad_input():
    model, basis = _beam(6)
    with pytest.raises(DesignError, match="at least 5 sensors"):
        sensor_array_filter(model, basis, [0.3, 0.6, 0.9], modes=range(5), method="least_squares")
    with pytest.raises(DesignError, match="strictly increasing"):
        sensor_array_filter(model, basis, [0.5, 0.4])
    with pytest.raises(DesignError, match=r"in \[0, 1\] m"):
        sensor_array_filter(model, basis, [0.5, 1.5])
    with pytest.raises(DesignError, match="method"):
        sensor_array_filter(model, basis, [0.5, 1.0], method="kalman")
