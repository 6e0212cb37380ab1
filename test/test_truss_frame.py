"""Truss and frame finite elements and exact rigid-body modes against closed-form theory."""
import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import quad
from scipy.optimize import brentq

from structctl_ros.core.errors import ConfigError, ModelError
from structctl_ros.core.model.fem import beam_element_matrices
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.frame import (building_frame, frame2d_model, frame3d_model,
                                            timoshenko_element_matrices)
from structctl_ros.core.model.rigid_body import rigid_body_modes, split_rigid_modes
from structctl_ros.core.model.truss import (MemberGeometry, boom_geometry, member_elongation_rows,
                                            member_force_influence, truss_model)

EA = 1.0e7      # N, every truss member
RHO_A = 0.5     # kg/m
CANTILEVER_BL = 1.8751040687119611   # cos(x) cosh(x) + 1 = 0
FREE_FREE_BL = 4.730040744862704     # cos(x) cosh(x) - 1 = 0


def _chain(nodes):
    nodes = np.asarray(nodes, dtype=float)
    n = nodes.shape[0] - 1
    return MemberGeometry(nodes_m=nodes, members=np.column_stack([np.arange(n), np.arange(1, n + 1)]))


# ----------------------------------------------------------------------------- two-bar truss
TWO_BAR_NODES = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 1.5]])   # supports A, B; free node P


@pytest.mark.parametrize("mass_matrix, dim", [("consistent", 2), ("lumped", 2), ("consistent", 3)])
def test_two_bar_truss_frequencies_closed_form(mass_matrix, dim):
    """Bars A-P and B-P pinned at A and B, point mass m at P (2 DOFs u = (u_x, u_y)).

    Bar i (length L_i, unit vector c_i from its support to P) elongates by c_i . u, so
    U = sum 1/2 (EA_i / L_i) (c_i . u)^2 and K = sum k_i c_i c_i^T with k_i = EA_i / L_i.
    Its velocity grows linearly from the support, T_i = 1/2 (rho A_i L_i / 3) |u'|^2
    (consistent mass; lumping puts rho A_i L_i / 2 at P), so M = m_eff I with
    m_eff = m + sum rho A_i L_i / 3 (or / 2) and the frequencies are
    w^2 = [ (K11 + K22) / 2 +- sqrt(((K11 - K22) / 2)^2 + K12^2) ] / m_eff.
    In 3-D the same truss in the plane z = 0 with P's z fixed must give the same pair.
    """
    ea, rho, m_p = np.array([2.0e6, 5.0e6]), np.array([1.2, 0.4]), 3.0
    nodes = TWO_BAR_NODES if dim == 2 else np.column_stack([TWO_BAR_NODES, np.zeros(3)])
    geom = MemberGeometry(nodes_m=nodes, members=np.array([[0, 2], [1, 2]]))
    supports = {0: "pinned", 1: "pinned"} | ({2: "z"} if dim == 3 else {})
    model = truss_model(geom, EA_n=ea, rho_A_kg_m=rho, supports=supports, point_masses={2: m_p},
                        mass_matrix=mass_matrix)
    assert model.dof_names == ("n2.x", "n2.y")
    k = np.zeros((2, 2))
    lengths = []
    for (ax, ay), e in zip(TWO_BAR_NODES[:2], ea):
        v = TWO_BAR_NODES[2] - (ax, ay)
        length = np.hypot(*v)
        lengths.append(length)
        k += e / length * np.outer(v / length, v / length)
    share = 1.0 / 3.0 if mass_matrix == "consistent" else 0.5
    m_eff = m_p + share * float(rho @ lengths)
    mean, half = 0.5 * (k[0, 0] + k[1, 1]), np.hypot(0.5 * (k[0, 0] - k[1, 1]), k[0, 1])
    expected = np.sqrt(np.array([mean - half, mean + half]) / m_eff)
    np.testing.assert_allclose(modal_analysis(model).frequencies_rad_s, expected, rtol=1e-12)


def test_member_actuator_in_a_statically_determinate_truss_strains_only_itself():
    """Equal and opposite forces u along bar 0 are equilibrated by bar 0 alone in a
    statically determinate truss: bar 0 carries tension u (elongation u L_0 / EA_0), bar 1
    nothing. The influence vector is the elongation row transposed (virtual work)."""
    geom = MemberGeometry(nodes_m=TWO_BAR_NODES, members=np.array([[0, 2], [1, 2]]))
    model = truss_model(geom, EA_n=[2.0e6, 5.0e6], rho_A_kg_m=1.0, supports={0: "pinned", 1: "pinned"})
    u = 100.0
    b = member_force_influence(model, geom, 0)
    rows = member_elongation_rows(model, geom)
    np.testing.assert_array_equal(b, rows[0])
    q = np.linalg.solve(model.stiffness, b * u)
    np.testing.assert_allclose(rows @ q, [u * geom.lengths_m[0] / 2.0e6, 0.0], atol=1e-18)


# ----------------------------------------------------------------------------- rigid-body modes
def _free_models():
    boom3 = boom_geometry(n_bays=4, bay_length_m=1.0, depth_m=1.0, dim=3)
    boom2 = boom_geometry(n_bays=5, bay_length_m=1.0, depth_m=0.8, dim=2)
    return [
        ("truss3d", boom3, truss_model(boom3, EA_n=EA, rho_A_kg_m=RHO_A)),
        ("truss3d-lumped", boom3, truss_model(boom3, EA_n=EA, rho_A_kg_m=RHO_A, mass_matrix="lumped")),
        ("frame2d", boom2, frame2d_model(boom2, EA_n=EA, EI_n_m2=2e3, rho_A_kg_m=RHO_A)),
        ("frame3d", boom3, frame3d_model(boom3, EA_n=EA, EIy_n_m2=1e3, EIz_n_m2=2e3, GJ_n_m2=8e2,
                                         rho_A_kg_m=RHO_A, rho_J_kg_m=1e-3, mass_matrix="lumped")),
    ]


@pytest.mark.parametrize("name, geom, model", _free_models(), ids=lambda v: v if isinstance(v, str) else "")
def test_free_free_structure_has_exact_rigid_body_modes(name, geom, model):
    """Rigid motion strains nothing: K R = 0 for the 3 (2-D) or 6 (3-D) geometric rigid modes;
    the raw eigenvalues of (K, M) show exactly that many round-off zeros; modal_analysis and
    split_rigid_modes report them as 0.0 and agree with the raw elastic eigenvalues."""
    n_rigid = 3 if geom.dim == 2 else 6
    rigid = rigid_body_modes(model, geom)
    assert rigid.shape == (model.n_dof, n_rigid)
    m, _, k = model.dense()
    assert np.abs(k @ rigid).max() <= 1e-12 * np.abs(k).max() * np.abs(rigid).max()
    lam = scipy.linalg.eigh(k, m, eigvals_only=True)
    assert np.all(np.abs(lam[:n_rigid]) <= 1e-12 * lam[-1])      # round-off zeros
    assert lam[n_rigid] >= 1e-6 * lam[-1]                         # the first elastic one is not
    r = n_rigid + 4
    expected = np.concatenate([np.zeros(n_rigid), np.sqrt(lam[n_rigid:r])])
    for basis in (modal_analysis(model, n_modes=r), split_rigid_modes(model, rigid, n_modes=r)):
        w = basis.frequencies_rad_s
        assert np.all(w[:n_rigid] == 0.0) and np.all(w[n_rigid:] > 0.0)
        np.testing.assert_allclose(w[n_rigid:], expected[n_rigid:], rtol=1e-9)
        phi = basis.shapes
        np.testing.assert_allclose(phi.T @ m @ phi, np.eye(r), atol=1e-10)
        # the zero-frequency shapes span exactly the rigid-body motions
        resid = phi[:, :n_rigid] - rigid @ np.linalg.lstsq(rigid, phi[:, :n_rigid], rcond=None)[0]
        assert np.abs(resid).max() < 1e-8 * np.abs(phi[:, :n_rigid]).max()


def test_member_actuators_are_self_equilibrated():
    """An active member applies internal forces only: no net force or moment on the free
    body, i.e. R^T b = 0 for every rigid mode R (so it cannot excite rigid-body motion)."""
    geom = boom_geometry(n_bays=3, bay_length_m=1.0, depth_m=0.7, dim=3)
    model = truss_model(geom, EA_n=EA, rho_A_kg_m=RHO_A)
    rigid = rigid_body_modes(model, geom)
    b = np.column_stack([member_force_influence(model, geom, e) for e in range(geom.n_members)])
    assert np.abs(rigid.T @ b).max() < 1e-14
    assert np.abs(member_elongation_rows(model, geom) @ rigid).max() < 1e-14


def test_split_rigid_modes_rejects_a_supported_structure():
    geom = boom_geometry(n_bays=2, bay_length_m=1.0, depth_m=1.0, dim=2)
    model = truss_model(geom, EA_n=EA, rho_A_kg_m=RHO_A, supports={0: "pinned", 1: "y"})
    with pytest.raises(ModelError, match="K @ R = 0"):
        split_rigid_modes(model, rigid_body_modes(model, geom))


def test_free_boom_converges_to_the_equivalent_beam_as_bays_are_refined():
    """Box boom of N square bays (side d = 1 m) versus the free-free Euler-Bernoulli beam
    with EI_eq = sum EA y^2 = 4 EA (d/2)^2, m = mass per bay / bay length, L = N d.

    Relative to L the bays get finer as N grows. The equivalence error has an O(1/N) part
    (each end carries half a batten frame more than the uniform beam, lowering w) and an
    O(1/N^2) part (shear flexibility of the diagonals, rotary inertia), so doubling N must
    shrink it by a factor between 1/4 and 1/2 (asserted: 0.25..0.6). The two bending planes
    stay degenerate to 1 %: the face diagonals are invariant under a quarter turn about the
    axis, only the batten-frame diagonals break that symmetry. The large (sparse, 492 DOF) case also checks the
    deflated sparse solver against the dense generalized eigenproblem."""
    errors = []
    for n_bays in (10, 20, 40):
        geom = boom_geometry(n_bays=n_bays, bay_length_m=1.0, depth_m=1.0, dim=3)
        model = truss_model(geom, EA_n=EA, rho_A_kg_m=RHO_A)
        basis = split_rigid_modes(model, rigid_body_modes(model, geom), n_modes=8)
        w_y, w_z = basis.frequencies_rad_s[6:8]
        mass_per_bay = RHO_A * (4 + 4 * np.sqrt(2) + 4 + np.sqrt(2))   # longerons, diagonals, batten frame
        w_beam = FREE_FREE_BL**2 * np.sqrt(EA * 1.0 / (mass_per_bay * float(n_bays) ** 4))
        errors.append(w_y / w_beam - 1.0)
        assert abs(w_z / w_y - 1.0) < 1e-2
    assert model.is_sparse     # N = 40: the sparse deflated solver was used
    m, _, k = model.dense()
    lam = scipy.linalg.eigh(k, m, eigvals_only=True, subset_by_index=[6, 7])
    np.testing.assert_allclose(basis.frequencies_rad_s[6:8], np.sqrt(lam), rtol=1e-9)
    errors = np.abs(errors)
    ratios = errors[1:] / errors[:-1]
    assert np.all((ratios > 0.25) & (ratios < 0.6)), (errors, ratios)
    assert errors[-1] < 0.03


# ----------------------------------------------------------------------------- cantilevered truss beam
def _tip_mass_beta(mu: float) -> float:
    """First root of 1 + cos b cosh b + mu b (cos b sinh b - sin b cosh b) = 0 (cantilever with
    tip mass mu m L, Blevins 1979, table 8-8)."""
    f = lambda x: 1 + np.cos(x) * np.cosh(x) + mu * x * (np.cos(x) * np.sinh(x) - np.sin(x) * np.cosh(x))
    return brentq(f, 1.0, CANTILEVER_BL + 1e-12, xtol=1e-14)


def _cantilever_mode_ratio() -> float:
    """c = L^2 int phi'''^2 / int phi''^2 = int phi'^2 / int phi^2 * L^2 of the first cantilever mode."""
    b = CANTILEVER_BL
    s = (np.cosh(b) + np.cos(b)) / (np.sinh(b) + np.sin(b))
    d2 = lambda x: b**2 * (np.cosh(b * x) + np.cos(b * x) - s * (np.sinh(b * x) + np.sin(b * x)))
    d3 = lambda x: b**3 * (np.sinh(b * x) - np.sin(b * x) - s * (np.cosh(b * x) + np.cos(b * x)))
    return quad(lambda x: d3(x) ** 2, 0, 1)[0] / quad(lambda x: d2(x) ** 2, 0, 1)[0]


@pytest.mark.parametrize("mass_matrix", ["consistent", "lumped"])
def test_cantilevered_truss_beam_matches_equivalent_euler_bernoulli_beam(mass_matrix):
    """Planar truss beam, N = 40 square bays (d = 1 m), both root nodes pinned.

    Equivalent beam: EI_eq = sum E A_i y_i^2 = 2 EA (d/2)^2, m = mass per bay / bay length.
    Equivalence error budget (all lower w): the free-end batten adds 1/2 rho A d beyond the
    uniform beam's mass (-0.56 % at N = 40, removed exactly by the tip-mass closed form);
    shear flexibility of the panels, GA = EA_d b d^2 / l_d^3, lowers w by c s / 2 with
    s = EI_eq / (GA L^2) and c = 4.65 (first-order Rayleigh, complementary shear energy);
    chord rotary inertia rho I = (chord mass / length) (d/2)^2 adds c rho I / (2 m L^2).
    Asserted: |w / w_EB - 1| < 1 %, and after the tip-mass correction the residual is
    between 0.8 and 1.5 times the shear + rotary prediction (the rest is the O((b/L)^2)
    error of concentrating the member mass at the stations).
    """
    n_bays, d = 40, 1.0
    geom = boom_geometry(n_bays=n_bays, bay_length_m=d, depth_m=d, dim=2)
    supports = {int(i): "pinned" for i in geom.nodes_where(0, 0.0)}
    model = truss_model(geom, EA_n=EA, rho_A_kg_m=RHO_A, supports=supports, mass_matrix=mass_matrix)
    w = modal_analysis(model, n_modes=1).frequencies_rad_s[0]
    L, ei = n_bays * d, 2 * EA * (d / 2) ** 2
    m = RHO_A * (2 * d + d + np.sqrt(2) * d) / d
    scale = np.sqrt(ei / (m * L**4))
    assert abs(w / (CANTILEVER_BL**2 * scale) - 1.0) < 0.01
    residual = w / (_tip_mass_beta(0.5 * RHO_A * d / (m * L)) ** 2 * scale) - 1.0
    c = _cantilever_mode_ratio()
    ga = EA * d * d**2 / np.sqrt(2 * d * d) ** 3
    predicted = -0.5 * c * (ei / (ga * L**2) + 2 * RHO_A * (d / 2) ** 2 / (m * L**2))
    assert 0.8 < residual / predicted < 1.5, (residual, predicted)


# ----------------------------------------------------------------------------- frames
def _portal_stiffness(ei_c, ei_g, h, span):
    """Fixed-base portal, slope-deflection: joint rotation theta (4 + 6 g) = 6 Delta / h with
    g = (I_g / span) / (I_c / h); column shear (EI_c / h^2)(12 Delta / h - 6 theta); two
    columns give k = 24 EI_c / h^3 (1 + 6 g) / (4 + 6 g) (-> 24 EI_c / h^3 for a rigid girder)."""
    g = (ei_g / span) / (ei_c / h)
    return 24 * ei_c / h**3 * (1 + 6 * g) / (4 + 6 * g)


@pytest.mark.parametrize("ei_girder", [2.0e4, 5.0e9])
def test_portal_frame_sway_frequency(ei_girder):
    """Portal (1 bay, 1 story) with the mass m as point masses m/2 at the two top joints and
    (nearly) massless, axially rigid members: w = sqrt(k / m) with the slope-deflection k.
    One element per member is exact here (end-loaded Euler-Bernoulli members)."""
    h, span, ei_c, m = 3.0, 5.0, 1.0e4, 2.0e3
    geom = building_frame(n_bays=1, n_stories=1, bay_width_m=span, story_height_m=h)
    base = {int(i): "clamped" for i in geom.nodes_where(1, 0.0)}
    top = geom.nodes_where(1, h)
    model = frame2d_model(geom, EA_n=1e6 * ei_c / h**2, EI_n_m2={"column": ei_c, "beam": ei_girder},
                          rho_A_kg_m=1e-6 * m / span, supports=base,
                          point_masses={int(i): m / 2 for i in top})
    w = modal_analysis(model, n_modes=1).frequencies_rad_s[0]
    np.testing.assert_allclose(w, np.sqrt(_portal_stiffness(ei_c, ei_girder, h, span) / m), rtol=1e-5)


def test_building_frame_with_rigid_beams_is_a_uniform_shear_building():
    """3 bays x 4 stories, beams 1e6 times stiffer than the columns, axially rigid members,
    floor mass m lumped at the floor joints: each story is a spring k = 4 * 12 EI_c / h^3
    (4 columns clamped-guided), a uniform shear building with
    w_j = 2 sqrt(k / m) sin((2 j - 1) pi / (2 (2 N + 1))), j = 1..N."""
    n_st, n_bays, h, w_bay, ei_c, m = 4, 3, 3.2, 6.0, 2.0e5, 1.0e4
    geom = building_frame(n_bays=n_bays, n_stories=n_st, bay_width_m=w_bay, story_height_m=h)
    base = {int(i): "clamped" for i in geom.nodes_where(1, 0.0)}
    floors = {int(i): m / (n_bays + 1) for s in range(1, n_st + 1) for i in geom.nodes_where(1, s * h)}
    model = frame2d_model(geom, EA_n=1e7 * ei_c / h**2, EI_n_m2={"column": ei_c, "beam": 1e6 * ei_c},
                          rho_A_kg_m=1e-7 * m / w_bay, supports=base, point_masses=floors)
    k = (n_bays + 1) * 12 * ei_c / h**3
    j = np.arange(1, n_st + 1)
    expected = 2 * np.sqrt(k / m) * np.sin((2 * j - 1) * np.pi / (2 * (2 * n_st + 1)))
    np.testing.assert_allclose(modal_analysis(model, n_modes=n_st).frequencies_rad_s, expected, rtol=1e-5)


def _timoshenko_ss_frequencies(n_max, L, EI, kGA, rhoA, rhoI):
    """Both spectra of the simply supported Timoshenko beam, ascending. With w = W sin(k x),
    psi = Psi cos(k x), k = n pi / L, the equations rhoA w'' = kGA (w'' - psi')'' ... give
    (kGA k^2 - rhoA w^2)(EI k^2 + kGA - rhoI w^2) - (kGA k)^2 = 0, a quadratic in w^2."""
    out = []
    for n in range(1, n_max + 1):
        k = n * np.pi / L
        a = rhoA * rhoI
        b = -(rhoA * (EI * k**2 + kGA) + rhoI * kGA * k**2)
        c = kGA * k**2 * (EI * k**2 + kGA) - (kGA * k) ** 2
        disc = np.sqrt(b * b - 4 * a * c)
        out += [(-b - disc) / (2 * a), (-b + disc) / (2 * a)]
    return np.sqrt(np.sort(out))


def _ss_beam(L, n_el, **props):
    geom = _chain(np.column_stack([np.linspace(0.0, L, n_el + 1), np.zeros(n_el + 1)]))
    supports = {i: "x" for i in range(n_el + 1)} | {0: ("x", "y"), n_el: ("x", "y")}  # pure bending
    return frame2d_model(geom, supports=supports, EA_n=1.0, **props)


@pytest.mark.parametrize("slenderness", [5.0, 100.0])
def test_timoshenko_simply_supported_beam(slenderness):
    """Steel rectangle b x h, kappa = 5/6, L / h = 5 (thick) and 100 (slender).

    The FE frequencies are Rayleigh-Ritz upper bounds (conforming w and psi, consistent mass)
    of the Timoshenko closed form (both spectra sorted). With shear the element's frequency
    error falls as h^2 (its shear strain is the static one, -(EI / kappa GA) d3w/dx3, which
    misses the inertia load), so 30 -> 60 elements divide it by ~4 (asserted 3.5..4.5) and
    60 elements are within 1.5e-3 for the first 4 modes. Thick: below Euler-Bernoulli by
    >= 5 % (mode 1), more for every higher mode (shear + rotary inertia). Slender: Timoshenko tends to Euler-Bernoulli
    (n pi)^2 sqrt(EI / (rho A L^4)), below it by (n pi r / L)^2 (1 + E / (kappa G)) / 2."""
    E, nu, rho, kappa, b, h = 2.1e11, 0.3, 7850.0, 5.0 / 6.0, 0.05, 0.1
    G, A, I = E / (2 * (1 + nu)), b * h, b * h**3 / 12
    L = slenderness * h
    props = dict(EI_n_m2=E * I, kappa_GA_n=kappa * G * A, rho_A_kg_m=rho * A, rho_I_kg_m=rho * I)
    timo = _timoshenko_ss_frequencies(6, L, E * I, kappa * G * A, rho * A, rho * I)[:4]
    w30, w = (modal_analysis(_ss_beam(L, n, **props), n_modes=4).frequencies_rad_s for n in (30, 60))
    assert np.all(w30 > w) and np.all(w > timo)
    ratio = (w30 - timo) / (w - timo)
    if slenderness < 10:
        assert np.all((ratio > 3.5) & (ratio < 4.5)), ratio
    np.testing.assert_allclose(w, timo, rtol=1.5e-3)
    n = np.arange(1, 5)
    eb = (n * np.pi) ** 2 * np.sqrt(E * I / (rho * A * L**4))
    first_order = 0.5 * (n * np.pi) ** 2 * (I / A / L**2) * (1 + E / (kappa * G))
    if slenderness < 10:
        assert w[0] < 0.95 * eb[0] and np.all(np.diff(w / eb) < 0)   # shear effect grows as (n h / L)^2
    else:
        np.testing.assert_allclose(1 - timo / eb, first_order, rtol=0.05)
        np.testing.assert_allclose(w, eb, rtol=2 * first_order.max())


def test_timoshenko_element_closed_form_stiffness_and_euler_bernoulli_limit():
    """The interdependent-interpolation element's stiffness equals the closed form
    EI/((1+phi) L^3) [[12, 6L, -12, 6L], [6L, (4+phi)L^2, -6L, (2-phi)L^2], ...], and as
    kappa GA -> inf with rho I = 0 it is the Hermite (Euler-Bernoulli) element."""
    L, ei, ga, rho_a = 0.7, 3.0, 50.0, 2.0
    phi = 12 * ei / (ga * L * L)
    k, _ = timoshenko_element_matrices(L, ei, ga, rho_a, 0.1)
    exact = ei / ((1 + phi) * L**3) * np.array([
        [12, 6 * L, -12, 6 * L], [6 * L, (4 + phi) * L * L, -6 * L, (2 - phi) * L * L],
        [-12, -6 * L, 12, -6 * L], [6 * L, (2 - phi) * L * L, -6 * L, (4 + phi) * L * L]])
    np.testing.assert_allclose(k, exact, rtol=1e-13, atol=1e-13 * np.abs(exact).max())
    for mass_matrix in ("consistent", "lumped"):
        kt, mt = timoshenko_element_matrices(L, ei, np.inf, rho_a, 0.0, mass_matrix=mass_matrix)
        kb, mb = beam_element_matrices(L, ei, rho_a, mass_matrix=mass_matrix)
        np.testing.assert_allclose(kt, kb, atol=1e-13 * np.abs(kb).max())
        np.testing.assert_allclose(mt, mb, atol=1e-14 * np.abs(mb).max())


def test_skew_3d_frame_cantilever_bending_torsion_and_axial():
    """A cantilever along the skew axis (1, 2, 2)/3 with orientation vector z, EI_y < EI_z,
    40 elements: its lowest frequencies are the union of Euler-Bernoulli cantilever bending
    in both planes beta_j^2 sqrt(EI / (rho A L^4)), torsion and axial (2 j - 1) pi / (2 L) times
    sqrt(GJ / rho J) and sqrt(EA / rho A) (linear elements: error ((2 j - 1) pi h / 2 L)^2 / 24,
    <= 6e-4 for j = 2; Hermite ~ (beta h)^4, far less; asserted 1e-3); the first mode (weak plane,
    bending about y') deflects along z' = x' x y', y' = z - (z . x') x' normalized."""
    L, n_el = 2.0, 40
    e_x = np.array([1.0, 2.0, 2.0]) / 3.0
    geom = MemberGeometry(nodes_m=np.outer(np.linspace(0, L, n_el + 1), e_x),
                          members=np.column_stack([np.arange(n_el), np.arange(1, n_el + 1)]))
    ea, eiy, eiz, gj, rho_a, rho_j = 1.0e5, 1.0e3, 4.0e3, 40.0, 1.0, 2.0e-3
    model = frame3d_model(geom, EA_n=ea, EIy_n_m2=eiy, EIz_n_m2=eiz, GJ_n_m2=gj, rho_A_kg_m=rho_a,
                          rho_J_kg_m=rho_j, orientation=[0.0, 0.0, 1.0], supports={0: "clamped"})
    basis = modal_analysis(model, n_modes=8)
    bl = np.array([CANTILEVER_BL, 4.694091132974175, 7.854757438237613])
    bending = [bl**2 * np.sqrt(ei / (rho_a * L**4)) for ei in (eiy, eiz)]
    rods = np.pi / (2 * L) * np.outer([1, 3], [np.sqrt(gj / rho_j), np.sqrt(ea / rho_a)]).ravel()
    expected = np.sort(np.concatenate(bending + [rods]))
    expected = expected[:6]   # 27.8 (y'), 55.6 (z'), 111 (torsion), 174 (y'), 248 (axial), 333 (torsion)
    assert np.all(np.diff(expected) > 0.2 * expected[1:])    # well separated: unambiguous matching
    np.testing.assert_allclose(basis.frequencies_rad_s[:6], expected, rtol=1e-3)
    y = np.array([0.0, 0.0, 1.0]) - e_x[2] * e_x
    z_local = np.cross(e_x, y / np.linalg.norm(y))
    tip = [model.dof_index(f"n{n_el}.{s}") for s in "xyz"]
    u_tip = basis.shapes[tip, 0]
    assert abs(u_tip @ z_local) > (1 - 1e-9) * np.linalg.norm(u_tip)


# ----------------------------------------------------------------------------- mass conservation
def _mass_cases():
    boom2 = boom_geometry(n_bays=3, bay_length_m=0.9, depth_m=0.6, dim=2)
    boom3 = boom_geometry(n_bays=3, bay_length_m=0.9, depth_m=0.6, dim=3)
    rho2 = np.linspace(0.2, 1.1, boom2.n_members)
    rho3 = {"longeron": 0.8, "batten": 0.3, "diagonal": 0.2, "batten_diagonal": 0.25}
    pm = {1: 2.0, 4: 0.5}
    cases = []
    for mm in ("consistent", "lumped"):
        cases += [
            (f"truss2d-{mm}", boom2, rho2, lambda g, mm=mm: truss_model(g, EA_n=EA, rho_A_kg_m=rho2,
                                                                       point_masses=pm, mass_matrix=mm)),
            (f"truss3d-{mm}", boom3, rho3, lambda g, mm=mm: truss_model(g, EA_n=EA, rho_A_kg_m=rho3,
                                                                       point_masses=pm, mass_matrix=mm)),
            (f"frame2d-timoshenko-{mm}", boom2, rho2, lambda g, mm=mm: frame2d_model(
                g, EA_n=EA, EI_n_m2=1e3, kappa_GA_n=1e5, rho_I_kg_m=1e-3, rho_A_kg_m=rho2,
                point_masses=pm, mass_matrix=mm)),
            (f"frame3d-{mm}", boom3, rho3, lambda g, mm=mm: frame3d_model(
                g, EA_n=EA, EIy_n_m2=1e3, EIz_n_m2=2e3, GJ_n_m2=5e2, rho_A_kg_m=rho3, rho_J_kg_m=1e-3,
                point_masses=pm, mass_matrix=mm)),
        ]
    return cases, pm


@pytest.mark.parametrize("case", range(8))
def test_lumped_and_consistent_mass_conserve_total_mass(case):
    """For every translation direction a, r_a^T M r_a = sum rho A_i L_i + sum point masses
    (the kinetic energy of a unit rigid translation), and directions do not couple."""
    cases, pm = _mass_cases()
    _, geom, rho, build = cases[case]
    model = build(geom)
    rho_members = np.array([rho[g] for g in geom.groups]) if isinstance(rho, dict) else rho
    total = float(rho_members @ geom.lengths_m) + sum(pm.values())
    r = rigid_body_modes(model, geom)[:, :geom.dim]
    np.testing.assert_allclose(r.T @ (model.mass @ r), total * np.eye(geom.dim), rtol=1e-13, atol=1e-13 * total)
    if "lumped" in model.description and "truss" in model.description:
        m = model.dense()[0]
        assert np.count_nonzero(m - np.diag(np.diag(m))) == 0


# ----------------------------------------------------------------------------- argument errors
def test_invalid_arguments_name_the_field():
    geom = boom_geometry(n_bays=2, bay_length_m=1.0, depth_m=1.0, dim=2)
    cases = [
        (lambda: truss_model(geom, EA_n={"longeron": EA}, rho_A_kg_m=1.0), "EA_n"),
        (lambda: truss_model(geom, EA_n=-1.0, rho_A_kg_m=1.0), "EA_n[0]"),
        (lambda: truss_model(geom, EA_n=EA, rho_A_kg_m=1.0, supports={0: "rz"}), "supports[0]"),
        (lambda: truss_model(geom, EA_n=EA, rho_A_kg_m=1.0, supports={99: "pinned"}), "supports"),
        (lambda: member_force_influence(truss_model(geom, EA_n=EA, rho_A_kg_m=1.0), geom, 99), "member"),
        (lambda: MemberGeometry(nodes_m=[[0, 0], [0, 0]], members=[[0, 1]]), "members[0]"),
        (lambda: boom_geometry(n_bays=0, bay_length_m=1.0, depth_m=1.0), "n_bays"),
        (lambda: frame2d_model(boom_geometry(n_bays=1, bay_length_m=1.0, depth_m=1.0, dim=3), EA_n=1.0,
                               EI_n_m2=1.0, rho_A_kg_m=1.0), "geometry"),
    ]
    for call, field in cases:
        with pytest.raises(ConfigError) as info:
            call()
        assert info.value.field == field
    with pytest.raises(ModelError, match="no mass"):
        truss_model(geom, EA_n=EA, rho_A_kg_m=0.0)
