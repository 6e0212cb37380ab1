"""Craig-Bampton synthesis of a clamped-free beam from FE substructures (Meirovitch sec. 7.6-7.7)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from structctl_ros.core.errors import ConfigError, ModelError
from structctl_ros.core.model.fem import beam_element_matrices, beam_model
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model import substructure as cb

L, EI, RHOA, NE = 2.0, 3.5, 1.2, 8    # NE elements per substructure


def _beta_l(f, guesses):
    return np.array([brentq(f, g - 0.5, g + 0.5, xtol=1e-14) for g in guesses])


def _halves():
    left = beam_model(length_m=L / 2, n_elements=NE, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free")
    right = beam_model(length_m=L / 2, n_elements=NE, EI_n_m2=EI, rho_A_kg_m=RHOA, left="free", right="free")
    a = cb.Component.from_model(left, ["w@1.000m", "theta@1.000m"], name="root")
    b = cb.Component.from_model(right, ["w@0.000m", "theta@0.000m"], name="tip")
    return (a, b), ([0, 1], [0, 1])


def _full():
    return beam_model(length_m=L, n_elements=2 * NE, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free")


def test_assembly_of_unreduced_halves_is_the_full_beam():
    comps, maps = _halves()
    assembled = cb.assemble_components(comps, maps)
    full = _full()
    assert assembled.n_dof == full.n_dof
    np.testing.assert_allclose(modal_analysis(assembled).frequencies_rad_s,
                               modal_analysis(full).frequencies_rad_s, rtol=1e-9)


def test_all_fixed_interface_modes_reproduce_the_full_model():
    comps, maps = _halves()
    syn = cb.craig_bampton(comps, maps, n_modes=[len(c.interior) for c in comps])
    err = syn.reduction_error(_full(), n_modes=8)
    assert err.max_relative_error < 1e-9


def test_frequencies_converge_from_above_as_modes_are_added():
    comps, maps = _halves()
    full = _full()
    history = []
    for k in range(0, 9):
        syn = cb.craig_bampton(comps, maps, n_modes=k)
        err = syn.reduction_error(full, n_modes=2)   # Guyan (k = 0) has 2 DOFs
        history.append(err.relative_error)
    history = np.array(history)
    assert np.all(history >= -1e-11)                        # Rayleigh: upper bounds
    assert np.all(np.diff(history, axis=0) <= 1e-11)        # nested subspaces: never worse
    assert history[0, 0] > 1e-2 and history[-1, 0] < 1e-8   # Guyan is coarse, 8 modes converge
    assert np.all(history[1:, 0] < history[:-1, 0] + 1e-15)
    # higher modes need more component modes: 4 kept per half give the lowest 4 within 1e-3
    err4 = cb.craig_bampton(comps, maps, n_modes=4).reduction_error(full, n_modes=4)
    assert np.all(err4.relative_error >= -1e-11) and err4.max_relative_error < 1e-3


def test_reduced_matrices_structure_and_fixed_interface_physics():
    comps, maps = _halves()
    syn = cb.craig_bampton(comps, maps, n_modes=3)
    assembled = cb.assemble_components(comps, maps)
    M, _, K = assembled.dense()
    T = syn.transformation
    Mr, _, Kr = syn.model.dense()
    np.testing.assert_allclose(T.T @ M @ T, Mr, rtol=1e-12, atol=1e-12 * np.abs(Mr).max())
    np.testing.assert_allclose(T.T @ K @ T, Kr, rtol=1e-12, atol=1e-10 * np.abs(Kr).max())
    # modal block: diag(w^2), decoupled from the interface in K (constraint modes are static)
    root, tip = syn.components
    w2 = np.concatenate([root.fixed_interface_frequencies_rad_s, tip.fixed_interface_frequencies_rad_s]) ** 2
    np.testing.assert_allclose(Kr[:6, :6], np.diag(w2), atol=1e-9 * w2.max())
    np.testing.assert_allclose(Kr[:6, 6:], 0.0, atol=1e-9 * np.abs(Kr).max())
    np.testing.assert_allclose(Mr[:6, :6], np.eye(6), atol=1e-12)
    # root half with its interface held is a clamped-clamped beam, the tip half a cantilever
    scale = np.sqrt(EI / (RHOA * (L / 2) ** 4))
    cc = _beta_l(lambda x: np.cos(x) * np.cosh(x) - 1, [4.73, 7.85, 11.0]) ** 2 * scale
    cf = _beta_l(lambda x: np.cos(x) * np.cosh(x) + 1, [1.875, 4.694, 7.855]) ** 2 * scale
    for got, bcs, exact in ((root, ("clamped", "clamped"), cc), (tip, ("clamped", "free"), cf)):
        fe = beam_model(length_m=L / 2, n_elements=NE, EI_n_m2=EI, rho_A_kg_m=RHOA, left=bcs[0], right=bcs[1])
        w = got.fixed_interface_frequencies_rad_s
        np.testing.assert_allclose(w, modal_analysis(fe, n_modes=3).frequencies_rad_s, rtol=1e-10)
        assert np.all(w >= exact) and np.all(w <= exact * (1 + 3e-3))   # FE bounds from above
    assert syn.model.dof_names[:2] == ("root.eta1", "root.eta2") and syn.model.dof_names[-1] == "interface2"


def _element_chain(n_el: int, h: float, free_left_removed: bool):
    """Beam of n_el elements (dense), optionally with the left node's two DOFs removed (clamp)."""
    ke, me = beam_element_matrices(h, EI, RHOA)
    n = 2 * (n_el + 1)
    K, M = np.zeros((n, n)), np.zeros((n, n))
    for e in range(n_el):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += ke
        M[s, s] += me
    if free_left_removed:
        K, M = K[2:, 2:], M[2:, 2:]
    return M, K


def test_three_components_with_two_interfaces():
    h = L / 12
    Ma, Ka = _element_chain(4, h, True)     # clamped root, boundary = its right node
    Mb, Kb = _element_chain(4, h, False)    # middle piece, boundary = both end nodes
    Mc, Kc = _element_chain(4, h, False)    # tip piece, boundary = its left node
    comps = (cb.Component(Ma, Ka, boundary=(6, 7), name="a"),
             cb.Component(Mb, Kb, boundary=(0, 1, 8, 9), name="b"),
             cb.Component(Mc, Kc, boundary=(0, 1), name="c"))
    maps = ([0, 1], [0, 1, 2, 3], [2, 3])
    full = beam_model(length_m=L, n_elements=12, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free")
    exact = cb.craig_bampton(comps, maps, n_modes=[6, 6, 8]).reduction_error(full, n_modes=6)
    assert exact.max_relative_error < 1e-9
    coarse = cb.craig_bampton(comps, maps, n_modes=[1, 1, 1]).reduction_error(full, n_modes=3)
    assert np.all(coarse.relative_error > -1e-11) and coarse.max_relative_error > 1e-6


def test_invalid_components_and_maps_are_rejected():
    M, K = _element_chain(3, 0.5, False)   # free-free
    with pytest.raises(ModelError, match="rigid-body"):
        cb.craig_bampton_component(cb.Component(M, K, boundary=(0,), name="floating"), n_modes=1)
    comps, _ = _halves()
    with pytest.raises(ConfigError, match=r"interface_maps\[1\]"):
        cb.craig_bampton(comps, ([0, 1], [0]), n_modes=1)
    with pytest.raises(ConfigError, match="missing"):
        cb.craig_bampton(comps, ([0, 2], [0, 2]), n_modes=1)
    with pytest.raises(ConfigError, match="root.n_modes"):
        cb.craig_bampton(comps, ([0, 1], [0, 1]), n_modes=[99, 1])
    with pytest.raises(ConfigError, match="boundary"):
        cb.Component(M, K, boundary=(0, 0), name="dup")
