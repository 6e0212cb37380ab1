"""Rayleigh-Ritz beam: upper bounds converging monotonically to the exact frequencies."""
import numpy as np
import pytest
from scipy.optimize import brentq

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.ritz import rayleigh_ritz_beam

L, EI, RHOA = 1.3, 4.0, 2.5
SCALE = np.sqrt(EI / (RHOA * L**4))
CANTILEVER = np.array([brentq(lambda x: np.cos(x) * np.cosh(x) + 1, a, a + 1.0, xtol=1e-15)
                       for a in (1.5, 4.2, 7.5)]) ** 2 * SCALE
PINNED = (np.pi * np.arange(1, 4)) ** 2 * SCALE
CLAMPED_CLAMPED = np.array([brentq(lambda x: np.cos(x) * np.cosh(x) - 1, a, a + 1.0, xtol=1e-15)
                            for a in (4.2, 7.5, 10.5)]) ** 2 * SCALE


def _ritz(n, left, right):
    model = rayleigh_ritz_beam(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left=left, right=right, n_functions=n)
    return modal_analysis(model, n_modes=min(n, 3)).frequencies_rad_s


@pytest.mark.parametrize("left, right, exact", [("clamped", "free", CANTILEVER), ("pinned", "pinned", PINNED),
                                                ("clamped", "clamped", CLAMPED_CLAMPED)])
def test_monotone_from_above_and_converges(left, right, exact):
    history = {j: [] for j in range(3)}
    for n in range(1, 13):
        w = _ritz(n, left, right)
        for j, wj in enumerate(w):
            history[j].append(wj)
    for j in range(3):
        seq = np.array(history[j])
        assert np.all(seq >= exact[j] * (1 - 1e-9)), (j, seq / exact[j])  # upper bounds
        assert np.all(np.diff(seq) <= 1e-9 * exact[j]), (j, seq / exact[j])  # never increases
        # strictly better every two added functions while far from converged (for symmetric
        # BCs one of each pair of added functions has the wrong symmetry for a given mode)
        far = seq[2:] / exact[j] - 1 > 1e-7
        assert np.all((seq[2:] < seq[:-2])[far])
        np.testing.assert_allclose(seq[-1], exact[j], rtol=1e-7)


def test_ten_functions_are_well_conditioned_and_agree_with_fem():
    model = rayleigh_ritz_beam(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free",
                               n_functions=10)
    np.testing.assert_allclose(model.mass, np.eye(10))
    fem = beam_model(length_m=L, n_elements=40, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free")
    w_fem = modal_analysis(fem, n_modes=3).frequencies_rad_s
    w_ritz = modal_analysis(model, n_modes=3).frequencies_rad_s
    np.testing.assert_allclose(w_ritz, w_fem, rtol=1e-5)


def test_interpolation_satisfies_geometric_bcs_and_matches_fem_mode_shape():
    model = rayleigh_ritz_beam(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free",
                               n_functions=10)
    np.testing.assert_allclose(model.point_interpolation(0.0), 0.0, atol=1e-14)
    np.testing.assert_allclose(model.point_interpolation.slope(0.0), 0.0, atol=1e-14)
    basis = modal_analysis(model, n_modes=1)
    fem = beam_model(length_m=L, n_elements=40, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free")
    fb = modal_analysis(fem, n_modes=1)
    for x in (0.3 * L, 0.8 * L, L):  # both mass-normalized, tip positive
        np.testing.assert_allclose(model.point_interpolation(x) @ basis.shapes[:, 0],
                                   fem.point_interpolation(x) @ fb.shapes[:, 0], rtol=1e-4)


def test_free_free_has_two_rigid_modes():
    w = modal_analysis(rayleigh_ritz_beam(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left="free", right="free",
                                          n_functions=10), n_modes=3).frequencies_rad_s
    assert w[0] < 1e-6 * w[2] and w[1] < 1e-6 * w[2]
    np.testing.assert_allclose(w[2], 4.730041**2 * SCALE, rtol=1e-6)


@pytest.mark.parametrize("kwargs, field", [(dict(n_functions=0), "n_functions"), (dict(left="hinged"), "left"),
                                           (dict(EI_n_m2=0.0), "EI_n_m2")])
def test_invalid_input(kwargs, field):
    args = dict(length_m=L, EI_n_m2=EI, rho_A_kg_m=RHOA, left="clamped", right="free", n_functions=4)
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        rayleigh_ritz_beam(**args)
    assert info.value.field == field
