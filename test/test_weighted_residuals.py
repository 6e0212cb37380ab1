"""Galerkin and collocation (Meirovitch sec. 8.6-8.7) against Rayleigh-Ritz and the exact beam/rod spectra."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.model import weighted_residuals as wr

L, EI, EA, RHOA = 1.3, 4.0, 7.0e3, 2.5
SCALE = np.sqrt(EI / (RHOA * L**4))
ROD_SCALE = np.sqrt(EA / RHOA) / L
BETA_L_CANTILEVER = np.array([brentq(lambda x: np.cos(x) * np.cosh(x) + 1, a, a + 1.0, xtol=1e-15)
                              for a in (1.5, 4.2, 7.5, 10.5)])


def _beam(left="clamped", right="free"):
    return wr.BeamProblem(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left=left, right=right)


def _beta_l(omega):
    return np.sqrt(np.asarray(omega) / SCALE)


BCS = [("clamped", "free"), ("pinned", "pinned"), ("clamped", "clamped"), ("clamped", "pinned")]


@pytest.mark.parametrize("left, right", BCS)
def test_strong_galerkin_with_comparison_functions_equals_rayleigh_ritz(left, right):
    pb = _beam(left, right)
    fam = wr.polynomial_family(pb, kind="comparison")
    for n in range(2, 9):
        strong = wr.galerkin(pb, fam, n_terms=n, form="strong")
        weak = wr.galerkin(pb, fam, n_terms=n, form="weak")   # Rayleigh-Ritz with the same functions
        assert strong.trial_class == "comparison"
        assert strong.asymmetry < 1e-10                      # self-adjoint on comparison functions
        np.testing.assert_allclose(strong.eigenvalues, weak.eigenvalues, rtol=1e-8)
    if (left, right) == ("clamped", "clamped"):               # only geometric BCs: ritz.py's space
        for n in range(1, 9):
            np.testing.assert_allclose(wr.galerkin(pb, fam, n_terms=n).eigenvalues,
                                       wr.rayleigh_ritz(pb, n_terms=n).eigenvalues, rtol=1e-9)


@pytest.mark.parametrize("left, right", BCS + [("pinned", "free")])
def test_weak_galerkin_with_admissible_polynomials_is_the_ritz_py_model(left, right):
    pb = _beam(left, right)
    fam = wr.polynomial_family(pb, kind="admissible")
    for n in range(1, 11):
        ours = wr.galerkin(pb, fam, n_terms=n, form="weak")
        ref = wr.rayleigh_ritz(pb, n_terms=n)
        top = ref.eigenvalues.max()
        np.testing.assert_allclose(ours.eigenvalues, ref.eigenvalues, rtol=1e-8, atol=1e-12 * top)


def test_cantilever_galerkin_bounds_from_above_and_collocation_converges():
    pb = _beam()
    comp = wr.polynomial_family(pb)
    exact = BETA_L_CANTILEVER ** 2 * SCALE
    ritz = wr.frequency_convergence(pb, method="galerkin", trial=wr.polynomial_family(pb, kind="admissible"),
                                    form="weak", n_terms=range(1, 11), n_modes=4)
    w = ritz.frequencies_rad_s
    ok = ~np.isnan(w)
    assert np.all(w[ok] >= (exact * (1 - 1e-10) * np.ones_like(w))[ok])          # Rayleigh upper bounds
    assert np.all(np.nan_to_num(np.diff(w, axis=0), nan=-1.0) <= 1e-10 * exact)  # nested: monotone
    assert np.isnan(w[0, 1]) and np.isnan(w[2, 3]) and not np.isnan(w[3, 3])
    coll = wr.frequency_convergence(pb, method="collocation", trial=comp, n_terms=[2, 4, 6, 8, 14], n_modes=4)
    err = np.abs(coll.frequencies_rad_s / exact - 1)
    assert np.all(err[1:4, 0] < 1e-2 * err[:3, 0])  # spectral convergence of the fundamental (to round-off)
    assert np.all(err[-1] < 1e-8), err[-1]
    # published values (Meirovitch table 7.1): beta L = 1.8751, 4.6941, 7.8548, 10.9955
    np.testing.assert_allclose(np.round(_beta_l(coll.frequencies_rad_s[-1]), 4),
                               [1.8751, 4.6941, 7.8548, 10.9955], atol=1e-12)


def test_cantilever_galerkin_mode_shape_is_the_exact_eigenfunction():
    pb = _beam()
    res = wr.galerkin(pb, wr.polynomial_family(pb), n_terms=12)
    b = BETA_L_CANTILEVER[0] / L
    sigma = (np.cosh(b * L) + np.cos(b * L)) / (np.sinh(b * L) + np.sin(b * L))
    x = np.linspace(0.0, L, 11)
    exact = np.cosh(b * x) - np.cos(b * x) - sigma * (np.sinh(b * x) - np.sin(b * x))
    got = res.mode_shape(x, 0)
    np.testing.assert_allclose(got / got[-1], exact / exact[-1], atol=1e-8)


def test_simply_supported_sines_are_exact_for_galerkin_and_collocation():
    pb = _beam("pinned", "pinned")
    sines = wr.sine_family(L)
    for n in (1, 3, 7):
        expected = np.pi * np.arange(1, n + 1)
        np.testing.assert_allclose(_beta_l(wr.galerkin(pb, sines, n_terms=n).frequencies_rad_s), expected,
                                   rtol=1e-10)
        pts = np.sort(np.random.default_rng(n).uniform(0.05, 0.95, n)) * L
        np.testing.assert_allclose(_beta_l(wr.collocation(pb, sines, n_terms=n, points_m=pts).frequencies_rad_s),
                                   expected, rtol=1e-9)
    # polynomial comparison functions converge to n pi by collocation too
    coll = wr.collocation(pb, wr.polynomial_family(pb), n_terms=14)
    np.testing.assert_allclose(_beta_l(coll.frequencies_rad_s[:3]), np.pi * np.arange(1, 4), rtol=1e-8)
    # a sine violates the clamped end's slope condition: not even admissible for a cantilever
    with pytest.raises(ConfigError, match="admissible"):
        wr.galerkin(_beam(), sines, n_terms=3)


def test_rod_with_user_callables():
    rod = wr.RodProblem(length_m=L, EA_n=EA, rho_A_kg_m=RHOA, left="clamped", right="free")
    exact = (2 * np.arange(1, 4) - 1) * np.pi / 2 * ROD_SCALE

    def monomials(x, n, d):           # (x/L)^j, j = 1..n: u(0) = 0 but u'(L) != 0 -> admissible
        j = np.arange(1, n + 1)
        coef = np.ones(n)
        for k in range(d):
            coef = coef * (j - k)
        return coef * np.where(j - d >= 0, (x[:, None] / L) ** np.maximum(j - d, 0), 0.0) / L ** d

    prev = np.full(3, np.inf)
    for n in range(3, 9):
        res = wr.galerkin(rod, monomials, n_terms=n, form="weak")
        assert res.trial_class == "admissible"
        w = res.frequencies_rad_s[:3]
        assert np.all(w >= exact * (1 - 1e-10)) and np.all(w <= prev * (1 + 1e-10))
        prev = w
    np.testing.assert_allclose(prev[0], exact[0], rtol=1e-8)
    with pytest.raises(ConfigError, match="comparison"):
        wr.galerkin(rod, monomials, n_terms=3, form="strong")
    with pytest.raises(ConfigError, match="comparison"):
        wr.collocation(rod, monomials, n_terms=3)

    def eigenfunctions(x, n, d):      # sin((2j-1) pi x / 2L): comparison functions, exact modes
        k = (2 * np.arange(1, n + 1) - 1) * np.pi / (2 * L)
        return k ** d * np.sin(np.outer(x, k) + 0.5 * d * np.pi)

    np.testing.assert_allclose(wr.galerkin(rod, eigenfunctions, n_terms=3).frequencies_rad_s, exact, rtol=1e-10)
    np.testing.assert_allclose(wr.collocation(rod, eigenfunctions, n_terms=3).frequencies_rad_s, exact,
                               rtol=1e-10)
    poly = wr.collocation(rod, wr.polynomial_family(rod), n_terms=14)
    np.testing.assert_allclose(poly.frequencies_rad_s[:3], exact, rtol=1e-8)


def test_convergence_helper_and_argument_errors():
    pb = _beam()
    conv = wr.frequency_convergence(pb, method="rayleigh-ritz", n_terms=[2, 4, 8], n_modes=3)
    assert conv.frequencies_rad_s.shape == (3, 3) and np.isnan(conv.frequencies_rad_s[0, 2])
    np.testing.assert_allclose(conv.frequencies_rad_s[2], wr.rayleigh_ritz(pb, n_terms=8).frequencies_rad_s[:3])
    with pytest.raises(ConfigError, match="method"):
        wr.frequency_convergence(pb, method="least-squares", n_terms=[2], n_modes=1)
    with pytest.raises(ConfigError, match="n_terms"):
        wr.galerkin(pb, wr.polynomial_family(pb), n_terms=0)
    with pytest.raises(ConfigError, match="points_m"):
        wr.collocation(pb, wr.polynomial_family(pb), n_terms=2, points_m=[0.0, 0.5])
    with pytest.raises(ConfigError, match="left"):
        wr.BeamProblem(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left="sliding")
