"""Modal analysis: orthonormality, dense/sparse agreement, sign convention, helpers."""

import numpy as np
import pytest

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.lumped import lumped_model, shear_building
from structctl_ros.core.model.modal import modal_analysis, participation_factors, truncate


def _beam(n, **kw):
    kw.setdefault("left", "clamped")
    kw.setdefault("right", "free")
    return beam_model(length_m=2.0, n_elements=n, EI_n_m2=3.0, rho_A_kg_m=0.7, **kw)


def _check_orthonormal(model, basis, rtol=1e-9):
    phi = basis.shapes
    mm = phi.T @ (model.mass @ phi)
    kk = phi.T @ (model.stiffness @ phi)
    np.testing.assert_allclose(mm, np.eye(basis.n_modes), atol=rtol)
    lam = basis.frequencies_rad_s**2
    np.testing.assert_allclose(kk, np.diag(lam), atol=rtol * lam.max())


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_mass_normalized_and_diagonalizes_k(method):
    model = _beam(200)
    basis = modal_analysis(model, n_modes=12, method=method)
    _check_orthonormal(model, basis)
    assert np.all(np.diff(basis.frequencies_rad_s) > 0)


def test_full_dense_basis_of_random_spd_pencil():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6))
    b = rng.normal(size=(6, 6))
    model = lumped_model(a @ a.T + 6 * np.eye(6), b @ b.T)
    basis = modal_analysis(model)
    _check_orthonormal(model, basis)
    m, _, k = model.dense()
    # each pair satisfies K phi = w^2 M phi
    np.testing.assert_allclose(k @ basis.shapes, m @ basis.shapes * basis.frequencies_rad_s**2, atol=1e-9)


def test_sparse_equals_dense_on_200_element_beam():
    model = _beam(200)
    s = modal_analysis(model, n_modes=10, method="sparse")
    d = modal_analysis(model, n_modes=10, method="dense")
    np.testing.assert_allclose(s.frequencies_rad_s, d.frequencies_rad_s, rtol=1e-7)
    # same sign convention => the cross-orthogonality matrix is the identity, not +-1 on the diagonal
    np.testing.assert_allclose(s.shapes.T @ (model.mass @ d.shapes), np.eye(10), atol=1e-6)


def test_sign_convention_largest_component_positive():
    basis = modal_analysis(_beam(30), n_modes=6)
    for col in basis.shapes.T:
        assert col[np.argmax(np.abs(col))] > 0


def test_auto_uses_sparse_for_large_beam_and_handles_free_free():
    model = _beam(1000)
    basis = modal_analysis(model, n_modes=50)
    _check_orthonormal(model, basis, rtol=1e-8)
    ff = modal_analysis(_beam(400, left="free", right="free"), n_modes=4)
    lam = ff.frequencies_rad_s
    # two rigid-body modes (translation, rotation), far below the first elastic one
    assert lam[1] < 1e-2 * lam[2]
    np.testing.assert_allclose(lam[2], 4.730041**2 * np.sqrt(3.0 / (0.7 * 16)), rtol=1e-5)


def test_damping_ratios_from_modal_damping_diagonal():
    model = shear_building([1.0, 1.0, 1.0], [100.0, 100.0, 100.0], story_damping_n_s_m=[0.5, 0.5, 0.5])
    basis = modal_analysis(model)
    m, c, k = model.dense()
    np.testing.assert_allclose(basis.modal_damping, basis.shapes.T @ c @ basis.shapes, atol=1e-12)
    np.testing.assert_allclose(basis.damping_ratios,
                               np.diag(basis.modal_damping) / (2 * basis.frequencies_rad_s), rtol=1e-12)
    # story damping proportional to story stiffness => C = (0.5/100) K: zeta = beta w / 2
    np.testing.assert_allclose(basis.damping_ratios, 0.005 * basis.frequencies_rad_s / 2, rtol=1e-10)
    assert basis.is_proportionally_damped


def test_participation_factors_sum_to_total_mass():
    masses = [2.0, 1.5, 1.0, 0.5]
    model = shear_building(masses, [400.0, 300.0, 200.0, 100.0])
    basis = modal_analysis(model)
    r = np.ones(4)
    gamma = participation_factors(model, basis, r)
    # complete basis: sum Gamma_j^2 = r^T M r (effective modal masses add up to total mass)
    np.testing.assert_allclose(np.sum(gamma**2), sum(masses), rtol=1e-12)
    np.testing.assert_allclose(basis.shapes @ gamma, r, atol=1e-12)  # r = Phi Phi^T M r
    with pytest.raises(ConfigError, match="influence"):
        participation_factors(model, basis, np.ones(3))


def test_truncate_and_frequencies_hz():
    basis = modal_analysis(_beam(20), n_modes=6)
    t = truncate(basis, 3)
    assert t.n_modes == 3 and t.shapes.shape == (basis.shapes.shape[0], 3)
    np.testing.assert_array_equal(t.frequencies_rad_s, basis.frequencies_rad_s[:3])
    np.testing.assert_allclose(t.frequencies_hz, t.frequencies_rad_s / (2 * np.pi))
    with pytest.raises(ConfigError, match="n_modes"):
        truncate(basis, 7)


@pytest.mark.parametrize("kwargs", [dict(n_modes=0), dict(n_modes=100), dict(n_modes=2.5), dict(method="qr")])
def test_invalid_modal_arguments(kwargs):
    model = _beam(10)
    field = "method" if "method" in kwargs else "n_modes"
    with pytest.raises(ConfigError) as info:
        modal_analysis(model, **kwargs)
    assert info.value.field == field


def test_top_of_the_spectrum_stays_mass_orthonormal():
    """1000 of the 1200 modes of a 600-element beam: the inverted pencil clusters the top
    eigenvalues; the basis must still satisfy Phi^T M Phi = I and Phi^T K Phi = diag(w^2)."""
    beam = beam_model(length_m=2.0, n_elements=600, EI_n_m2=50.0, rho_A_kg_m=1.5)
    basis = modal_analysis(beam, n_modes=1000, method="dense")
    M, K = beam.mass.toarray(), beam.stiffness.toarray()
    phi, w2 = basis.shapes, basis.frequencies_rad_s**2
    assert np.abs(phi.T @ M @ phi - np.eye(1000)).max() < 1e-10
    assert np.abs(phi.T @ K @ phi - np.diag(w2)).max() < 1e-10 * w2.max()
