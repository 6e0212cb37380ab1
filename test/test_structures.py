"""StructuralModel validation, lumped models and damping models."""
import numpy as np
import pytest
import scipy.sparse

from structctl_ros.core.model.damping import (explicit_damping, modal_damping, rayleigh_coefficients_for,
                                        rayleigh_damping, rayleigh_ratio)
from structctl_ros.core.errors import ConfigError, ModelError
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.lumped import lumped_model, shear_building, spring_mass_chain
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.structure import StructuralModel

M2 = np.diag([2.0, 1.0])
K2 = np.array([[3.0, -1.0], [-1.0, 1.0]])


# ---------------------------------------------------------------- StructuralModel
def test_valid_model_dense_and_sparse():
    m = StructuralModel(mass=M2, stiffness=K2, damping=None, dof_names=("a", "b"))
    assert m.n_dof == 2 and not m.is_sparse
    mm, cc, kk = m.dense()
    np.testing.assert_array_equal(cc, np.zeros((2, 2)))
    s = StructuralModel(mass=scipy.sparse.coo_matrix(M2), stiffness=scipy.sparse.csr_matrix(K2), dof_names=("a", "b"))
    assert s.is_sparse and isinstance(s.mass, scipy.sparse.csr_matrix)
    np.testing.assert_array_equal(s.dense()[2], K2)
    d = m.with_damping(0.1 * K2)
    np.testing.assert_allclose(d.damping, 0.1 * K2)
    assert d.dof_names == ("a", "b") and m.damping.max() == 0.0  # original untouched


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("field, kwargs, words", [
    ("mass", dict(mass=np.array([[2.0, 0.5], [0.0, 1.0]])), ["mass", "symmetric"]),
    ("mass", dict(mass=np.array([[1.0, 2.0], [2.0, 1.0]])), ["mass", "positive definite"]),
    ("mass", dict(mass=np.diag([1.0, 0.0])), ["mass", "positive definite"]),
    ("stiffness", dict(stiffness=np.array([[1.0, 2.0], [2.0, 1.0]])), ["stiffness", "semi-definite"]),
    ("stiffness", dict(stiffness=np.array([[3.0, -1.0], [-1.2, 1.0]])), ["stiffness", "symmetric"]),
    ("damping", dict(damping=-np.eye(2)), ["damping", "semi-definite"]),
])
def test_invalid_matrices_name_the_matrix(field, kwargs, words, sparse):
    args = dict(mass=M2, stiffness=K2, damping=None, dof_names=("a", "b"))
    args.update(kwargs)
    if sparse:
        args = {k: scipy.sparse.csr_matrix(v) if isinstance(v, np.ndarray) else v for k, v in args.items()}
    with pytest.raises(ModelError) as info:
        StructuralModel(**args)
    for word in words:
        assert word in str(info.value)


def test_free_free_psd_stiffness_accepted():
    k = np.array([[1.0, -1.0], [-1.0, 1.0]])  # rigid-body mode
    model = StructuralModel(mass=np.eye(2), stiffness=k, dof_names=("a", "b"))
    np.testing.assert_allclose(modal_analysis(model).frequencies_rad_s, [0.0, np.sqrt(2.0)], atol=1e-7)


@pytest.mark.parametrize("kwargs, words", [
    (dict(stiffness=np.eye(3)), ["stiffness", "(2, 2)", "(3, 3)"]),
    (dict(mass=np.ones((2, 3))), ["mass", "square"]),
    (dict(dof_names=("a",)), ["dof_names", "2", "1"]),
    (dict(dof_names=("a", "a")), ["dof_names", "unique"]),
    (dict(mass=np.array([[np.nan, 0], [0, 1.0]])), ["mass", "finite"]),
])
def test_shape_and_name_errors(kwargs, words):
    args = dict(mass=M2, stiffness=K2, dof_names=("a", "b"))
    args.update(kwargs)
    with pytest.raises(ModelError) as info:
        StructuralModel(**args)
    for word in words:
        assert word in str(info.value)


# ---------------------------------------------------------------- lumped models
@pytest.mark.parametrize("m1, m2, k1, k2", [(1.0, 1.0, 1.0, 1.0), (2.0, 1.0, 3.0, 0.5), (0.3, 7.0, 10.0, 2.0)])
def test_two_mass_system_fig_2_4(m1, m2, k1, k2):
    model = spring_mass_chain([m1, m2], [k1, k2], dampers_n_s_m=[0.1, 0.2])
    np.testing.assert_allclose(model.stiffness, [[k1 + k2, -k2], [-k2, k2]])
    np.testing.assert_allclose(model.damping, [[0.3, -0.2], [-0.2, 0.2]])
    # characteristic equation m1 m2 w^4 - (m1 k2 + m2 (k1 + k2)) w^2 + k1 k2 = 0
    lam = np.sort(np.roots([m1 * m2, -(m1 * k2 + m2 * (k1 + k2)), k1 * k2]).real)
    np.testing.assert_allclose(modal_analysis(model).frequencies_rad_s, np.sqrt(lam), rtol=1e-12)
    assert model.dof_names == ("m1", "m2")


def test_chain_fixed_both_ends_and_free_chain():
    n, k, m = 6, 50.0, 2.0
    fixed = spring_mass_chain([m] * n, [k] * (n + 1), fixed_right=True)
    j = np.arange(1, n + 1)
    np.testing.assert_allclose(modal_analysis(fixed).frequencies_rad_s,
                               2 * np.sqrt(k / m) * np.sin(j * np.pi / (2 * (n + 1))), rtol=1e-12)
    free = spring_mass_chain([m] * n, [k] * (n - 1), fixed_left=False)
    w = modal_analysis(free).frequencies_rad_s
    np.testing.assert_allclose(w, 2 * np.sqrt(k / m) * np.sin((j - 1) * np.pi / (2 * n)), atol=1e-6)


@pytest.mark.parametrize("n", [1, 3, 10])
def test_uniform_shear_building_closed_form(n):
    m, k = 3.0e4, 5.0e7
    model = shear_building([m] * n, [k] * n)
    j = np.arange(1, n + 1)
    expected = 2 * np.sqrt(k / m) * np.sin((2 * j - 1) * np.pi / (2 * (2 * n + 1)))
    np.testing.assert_allclose(modal_analysis(model).frequencies_rad_s, expected, rtol=1e-12)
    assert model.dof_names == tuple(f"floor{i}" for i in j)
    assert model.stiffness[0, 0] == (2 * k if n > 1 else k) and model.stiffness[n - 1, n - 1] == k


@pytest.mark.parametrize("call, field", [
    (lambda: spring_mass_chain([1.0, 1.0], [1.0]), "stiffnesses_n_m"),
    (lambda: spring_mass_chain([1.0, -1.0], [1.0, 1.0]), "masses_kg[1]"),
    (lambda: spring_mass_chain([1.0, 1.0], [1.0, 1.0], dampers_n_s_m=[1.0]), "dampers_n_s_m"),
    (lambda: shear_building([1.0, 1.0], [1.0]), "story_stiffnesses_n_m"),
    (lambda: shear_building([1.0], [0.0]), "story_stiffnesses_n_m[0]"),
])
def test_lumped_input_errors_name_the_argument(call, field):
    with pytest.raises(ConfigError) as info:
        call()
    assert info.value.field == field and field in str(info.value)


def test_lumped_model_default_names():
    assert lumped_model(M2, K2).dof_names == ("q1", "q2")


# ---------------------------------------------------------------- damping
def test_rayleigh_damping_ratios():
    model = shear_building([1.0] * 5, [1000.0] * 5)
    alpha, beta = 0.3, 2e-3
    basis = modal_analysis(rayleigh_damping(model, alpha=alpha, beta=beta))
    w = basis.frequencies_rad_s
    np.testing.assert_allclose(basis.damping_ratios, alpha / (2 * w) + beta * w / 2, rtol=1e-10)
    assert basis.is_proportionally_damped


def test_rayleigh_coefficients_hit_the_two_targets():
    w1, w2, z1, z2 = 3.0, 40.0, 0.02, 0.05
    alpha, beta = rayleigh_coefficients_for(w1, w2, z1, z2)
    np.testing.assert_allclose(rayleigh_ratio([w1, w2], alpha=alpha, beta=beta), [z1, z2], rtol=1e-12)
    with pytest.raises(ConfigError, match="omega2"):
        rayleigh_coefficients_for(3.0, 3.0, 0.02, 0.02)
    with pytest.raises(ConfigError, match="omega1"):
        rayleigh_coefficients_for(-1.0, 3.0, 0.02, 0.02)
    with pytest.raises(ConfigError, match="alpha"):
        rayleigh_damping(shear_building([1.0], [1.0]), alpha=-1.0, beta=0.0)


@pytest.mark.parametrize("sparse", [False, True])
def test_modal_damping_reproduces_ratios(sparse):
    model = beam_model(length_m=1.0, n_elements=30, EI_n_m2=1.0, rho_A_kg_m=1.0, left="clamped", right="free",
                       sparse=sparse)
    ratios = np.array([0.01, 0.02, 0.05, 0.1])
    damped = modal_damping(model, ratios)
    basis = modal_analysis(damped, n_modes=6)
    np.testing.assert_allclose(basis.damping_ratios[:4], ratios, rtol=1e-7)
    np.testing.assert_allclose(basis.damping_ratios[4:], 0.0, atol=1e-9)  # higher modes undamped
    assert basis.is_proportionally_damped


def test_modal_damping_scalar_and_explicit_nonproportional():
    model = shear_building([1.0, 2.0, 1.5], [100.0, 80.0, 60.0])
    basis = modal_analysis(modal_damping(model, 0.03))
    np.testing.assert_allclose(basis.damping_ratios, 0.03, rtol=1e-10)
    c = np.zeros((3, 3))
    c[2, 2] = 4.0  # a single damper on the top floor: non-proportional
    nb = modal_analysis(explicit_damping(model, c))
    assert not nb.is_proportionally_damped
    phi = nb.shapes
    np.testing.assert_allclose(nb.modal_damping, 4.0 * np.outer(phi[2], phi[2]), atol=1e-12)
    with pytest.raises(ModelError, match="damping"):
        explicit_damping(model, np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    with pytest.raises(ConfigError, match="ratios"):
        modal_damping(model, [0.1, -0.1])
