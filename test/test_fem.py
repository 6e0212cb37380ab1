"""Beam and rod finite elements against closed-form continuum solutions."""
import numpy as np
import pytest
from scipy.optimize import brentq

from structctl_ros.core.errors import ConfigError, ModelError, StructCtlError
from structctl_ros.core.model.fem import beam_model, beam_point_slope_row, rod_model
from structctl_ros.core.model.modal import modal_analysis

L, EI, RHOA = 1.7, 2.3, 0.9


def _roots(f, brackets):
    return np.array([brentq(f, a, b, xtol=1e-15, rtol=1e-15) for a, b in brackets])


# cos(bL) cosh(bL) + 1 = 0 (clamped-free); cos cosh - 1 = 0 (clamped-pinned uses tan = tanh)
CANTILEVER_BL = _roots(lambda x: np.cos(x) * np.cosh(x) + 1.0, [(1.5, 2.5), (4.5, 5.0), (7.5, 8.0), (10.5, 11.5)])
CLAMPED_PINNED_BL = _roots(lambda x: np.tan(x) - np.tanh(x), [(3.5, 4.5), (7.0, 7.5)])


def _omega(bl):
    return np.asarray(bl) ** 2 * np.sqrt(EI / (RHOA * L**4))


def _beam(n, **kw):
    kw.setdefault("left", "clamped")
    kw.setdefault("right", "free")
    return beam_model(length_m=L, n_elements=n, EI_n_m2=EI, rho_A_kg_m=RHOA, **kw)


def _freqs(model, r):
    return modal_analysis(model, n_modes=r).frequencies_rad_s


def test_cantilever_roots_are_the_textbook_values():
    np.testing.assert_allclose(CANTILEVER_BL, [1.875104, 4.694091, 7.854757, 10.995541], atol=1e-6)


def test_cantilever_20_elements_first_four_within_1e4():
    w = _freqs(_beam(20), 4)
    np.testing.assert_allclose(w, _omega(CANTILEVER_BL), rtol=1e-4)
    assert np.all(w >= _omega(CANTILEVER_BL))  # consistent mass: Rayleigh-Ritz upper bounds


def test_pinned_pinned_n_pi():
    w = _freqs(_beam(40, left="pinned", right="pinned"), 4)
    np.testing.assert_allclose(w, _omega(np.pi * np.arange(1, 5)), rtol=1e-5)


def test_clamped_pinned():
    w = _freqs(_beam(24, left="clamped", right="pinned"), 2)
    np.testing.assert_allclose(w, _omega(CLAMPED_PINNED_BL), rtol=1e-5)


@pytest.mark.parametrize("mode, meshes", [(0, (4, 8, 16)), (1, (8, 16, 32)), (2, (16, 32, 64))])
def test_convergence_is_h4_from_above(mode, meshes):
    exact = _omega(CANTILEVER_BL)[mode]
    err = np.array([_freqs(_beam(n), mode + 1)[mode] / exact - 1.0 for n in meshes])
    assert np.all(err > 0), err  # from above
    rates = np.log2(err[:-1] / err[1:])
    assert np.all(np.abs(rates - 4.0) < 0.2), rates


def test_lumped_mass_is_below_consistent_and_converges():
    exact = _omega(CANTILEVER_BL)
    w_lumped_40 = _freqs(_beam(40, mass_matrix="lumped"), 4)
    w_cons = _freqs(_beam(40), 4)
    assert np.all(w_lumped_40 < w_cons)
    assert np.all(w_lumped_40 < exact)
    w_lumped_80 = _freqs(_beam(80, mass_matrix="lumped"), 4)
    # HRZ lumping converges (O(h^2)): error shrinks about 4x per halving of h
    e40, e80 = exact - w_lumped_40, exact - w_lumped_80
    np.testing.assert_allclose(np.log2(e40 / e80), 2.0, atol=0.2)
    np.testing.assert_allclose(w_lumped_80, exact, rtol=3e-3)


def test_tip_mass_matches_characteristic_equation():
    # cantilever with tip mass m_t, mu = m_t / (rho A L):
    # 1 + cos l cosh l - mu l (sin l cosh l - cos l sinh l) = 0
    mu = 0.6
    f = lambda x: 1 + np.cos(x) * np.cosh(x) - mu * x * (np.sin(x) * np.cosh(x) - np.cos(x) * np.sinh(x))
    bl = _roots(f, [(0.5, 1.875), (3.0, 4.694)])
    model = _beam(40, point_masses=[(L, mu * RHOA * L)])
    w = _freqs(model, 2)
    np.testing.assert_allclose(w, _omega(bl), rtol=1e-6)
    assert np.all(w < _omega(CANTILEVER_BL[:2]))


def test_heavy_tip_mass_limit_is_spring_mass():
    m_tip = 1e4 * RHOA * L
    w1 = _freqs(_beam(10, point_masses=[(L, m_tip)]), 1)[0]
    k_tip = 3 * EI / L**3
    # massless-beam limit w^2 = 3EI/(m L^3); beam mass adds ~33/140 of rho A L
    np.testing.assert_allclose(w1, np.sqrt(k_tip / (m_tip + 33 / 140 * RHOA * L)), rtol=1e-6)


def test_off_node_point_mass_converges_and_lowers_all_frequencies():
    x = 0.37 * L  # not on a node of the coarse meshes
    fine = _freqs(_beam(200, point_masses=[(x, 0.3)]), 3)
    coarse = [_freqs(_beam(n, point_masses=[(x, 0.3)]), 3) for n in (7, 13)]
    errs = [np.max(np.abs(c / fine - 1)) for c in coarse]
    assert errs[1] < errs[0] < 1e-2
    assert np.all(fine < _omega(CANTILEVER_BL[:3]))  # added mass lowers every frequency


def test_stiff_tip_spring_approaches_clamped_pinned_and_springs_stiffen():
    soft = _freqs(_beam(30, springs=[(L, 5.0 * EI / L**3)]), 2)
    stiff = _freqs(_beam(30, springs=[(L, 1e9 * EI / L**3)]), 2)
    free = _freqs(_beam(30), 2)
    assert np.all(free < soft) and np.all(soft < stiff)
    np.testing.assert_allclose(stiff, _omega(CLAMPED_PINNED_BL), rtol=1e-5)


def test_point_interpolation_is_exact_for_static_tip_load():
    # cubic Hermite elements reproduce w = P x^2 (3L - x) / (6 EI) exactly, also between nodes
    model = _beam(5, sparse=False)
    p = 2.0
    q = np.linalg.solve(model.stiffness, p * model.point_interpolation(L))
    for x in (0.0, 0.13, 0.5 * L, 0.77 * L, L):
        w = model.point_interpolation(x) @ q
        slope = beam_point_slope_row(model, x) @ q
        np.testing.assert_allclose(w, p * x**2 * (3 * L - x) / (6 * EI), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(slope, p * x * (2 * L - x) / (2 * EI), rtol=1e-12, atol=1e-14)


def test_interpolation_at_nodes_picks_the_dof_and_respects_bcs():
    model = _beam(4, left="pinned", right="pinned")
    row = model.point_interpolation(0.5 * L)
    expected = np.zeros(model.n_dof)
    expected[model.dof_index("w@0.850m")] = 1.0
    np.testing.assert_allclose(row, expected, atol=1e-15)
    assert np.all(model.point_interpolation(0.0) == 0.0)  # removed w at a pinned end
    assert "theta@0.000m" in model.dof_names and "w@0.000m" not in model.dof_names
    assert model.n_dof == 2 * 5 - 2


def test_sparse_auto_and_dof_names_unique_for_fine_mesh():
    model = _beam(1000)
    assert model.is_sparse and model.n_dof == 2000
    assert len(set(model.dof_names)) == model.n_dof
    assert not _beam(20).is_sparse


def test_rod_clamped_free_axial_frequencies():
    j = np.arange(1, 4)
    ea = 7.0
    exact = (2 * j - 1) * np.pi / 2 * np.sqrt(ea / RHOA) / L
    w = [modal_analysis(rod_model(length_m=L, n_elements=n, EA_n=ea, rho_A_kg_m=RHOA), n_modes=3)
         .frequencies_rad_s for n in (50, 100)]
    assert np.all(w[0] > w[1]) and np.all(w[1] > exact)  # consistent mass: from above
    np.testing.assert_allclose(np.log2((w[0] - exact) / (w[1] - exact)), 2.0, atol=0.05)  # O(h^2)
    np.testing.assert_allclose(w[1], exact, rtol=1e-3)
    lumped = modal_analysis(rod_model(length_m=L, n_elements=100, EA_n=ea, rho_A_kg_m=RHOA,
                                      mass_matrix="lumped"), n_modes=3).frequencies_rad_s
    assert np.all(lumped < exact)


def test_free_free_rod_has_rigid_mode_and_interpolates_linearly():
    model = rod_model(length_m=L, n_elements=10, EA_n=1.0, rho_A_kg_m=1.0, left="free", right="free")
    w = modal_analysis(model, n_modes=2).frequencies_rad_s
    assert w[0] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(w[1], np.pi / L, rtol=1e-2)
    q = np.array([float(i) for i in range(11)])  # u = 10 x / L
    np.testing.assert_allclose(model.point_interpolation(0.33 * L) @ q, 3.3, rtol=1e-12)


@pytest.mark.parametrize("kwargs, field", [
    (dict(n_elements=0), "n_elements"),
    (dict(EI_n_m2=-1.0), "EI_n_m2"),
    (dict(rho_A_kg_m=0.0), "rho_A_kg_m"),
    (dict(left="welded"), "left"),
    (dict(right="glued"), "right"),
    (dict(point_masses=[(L * 1.5, 1.0)]), "point_masses[0].x_m"),
    (dict(springs=[(0.5, -2.0)]), "springs[0].k_n_m"),
    (dict(mass_matrix="diagonal"), "mass_matrix"),
])
def test_invalid_beam_input_names_the_argument(kwargs, field):
    args = dict(length_m=L, n_elements=4, EI_n_m2=EI, rho_A_kg_m=RHOA)
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        beam_model(**args)
    assert info.value.field == field
    assert field.split("[")[0] in str(info.value)


def test_interpolation_outside_beam_and_non_beam_slope_are_errors():
    model = _beam(4)
    with pytest.raises(ConfigError, match="x_m"):
        model.point_interpolation(-0.1)
    with pytest.raises(ConfigError, match=r"\[0, 1.7\]"):
        model.point_interpolation(L + 0.01)
    rod = rod_model(length_m=L, n_elements=4, EA_n=1.0, rho_A_kg_m=1.0)
    with pytest.raises(ModelError):
        beam_point_slope_row(rod, 0.5)
    with pytest.raises(StructCtlError):
        rod_model(length_m=L, n_elements=1, EA_n=1.0, rho_A_kg_m=1.0, left="clamped", right="clamped")
