"""State-space assembly (physical / modal) and the input/output maps of io.py."""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.model import channels as io
from structctl_ros.core.model.damping import rayleigh_damping
from structctl_ros.core.errors import ConfigError, ModelError, StructCtlError
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.lumped import shear_building
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.statespace import modal_state_space, physical_state_space

RNG = np.random.default_rng(7)


@pytest.fixture
def building():
    """3-story shear building, Rayleigh damping (proportional)."""
    model = shear_building([2.0e3, 1.5e3, 1.0e3], [4.0e6, 3.0e6, 2.0e6])
    return rayleigh_damping(model, alpha=0.3, beta=2.0e-3)


def _io(model):
    acts = [io.actuator_at_dof(model, "a_top", 2), io.actuator_at_dof(model, "a_1", "floor1")]
    sens = [io.sensor_at_dof(model, "d2", 1, "displacement"),
            io.sensor_at_dof(model, "v3", 2, "velocity"),
            io.sensor_at_dof(model, "acc3", 2, "acceleration"),
            io.sensor_at_dof(model, "acc3_abs", 2, "acceleration", absolute=True)]
    return acts, sens, io.uniform_ground_input(model)


def _transfer(ss, s: complex) -> np.ndarray:
    """[G_u(s) G_w(s)] = C (sI - A)^-1 [B E] + [D F]."""
    rhs = np.hstack([ss.B, ss.E])
    x = np.linalg.solve(s * np.eye(ss.n_states) - ss.A, rhs)
    return ss.C @ x + np.hstack([ss.D, ss.F])


def test_physical_block_structure_and_names(building):
    acts, sens, ground = _io(building)
    ss = physical_state_space(building, acts, sens, ground=ground)
    M, C, K = building.dense()
    n = building.n_dof
    assert ss.A.shape == (2 * n, 2 * n) and ss.B.shape == (2 * n, 2) and ss.E.shape == (2 * n, 1)
    np.testing.assert_allclose(M @ ss.A[n:, :n], -K, atol=1e-6 * np.abs(K).max())
    np.testing.assert_allclose(M @ ss.A[n:, n:], -C, atol=1e-9 * np.abs(C).max())
    np.testing.assert_array_equal(ss.E[n:, 0], -np.ones(n))  # -r for a shear building
    assert ss.state_names[0] == "q:floor1" and ss.state_names[n] == "qd:floor1"
    assert ss.input_names == ("a_top", "a_1") and ss.disturbance_names == ("ground",)
    assert ss.output_names == ("d2", "v3", "acc3", "acc3_abs")


def test_acceleration_feedthrough_equals_equation_of_motion(building):
    acts, sens, ground = _io(building)
    ss = physical_state_space(building, acts, sens, ground=ground)
    M, C, K = building.dense()
    n = building.n_dof
    b = np.column_stack([a.influence for a in acts])
    r = ground.influence
    for _ in range(5):
        q, qd, u, ag = RNG.normal(size=n), RNG.normal(size=n), RNG.normal(size=2), RNG.normal()
        qdd = np.linalg.solve(M, b @ u - M @ r * ag - C @ qd - K @ q)  # M q'' + C q' + K q = b u - M r a_g
        y = ss.C @ np.concatenate([q, qd]) + ss.D @ u + ss.F @ [ag]
        scale = np.abs(qdd).max()
        assert y[0] == pytest.approx(q[1])
        assert y[1] == pytest.approx(qd[2])
        assert y[2] == pytest.approx(qdd[2], abs=1e-9 * scale)
        assert y[3] == pytest.approx(qdd[2] + ag, abs=1e-9 * scale)  # absolute = relative + a_g


def test_modal_eigenvalues_equal_physical_and_closed_form(building):
    acts, sens, ground = _io(building)
    basis = modal_analysis(building)
    phys = physical_state_space(building, acts, sens, ground=ground)
    modal = modal_state_space(building, basis, acts, sens, ground=ground)
    lam_p = np.sort_complex(np.linalg.eigvals(phys.A))
    lam_m = np.sort_complex(np.linalg.eigvals(modal.A))
    w, z = basis.frequencies_rad_s, basis.damping_ratios
    closed = np.sort_complex(np.concatenate([-z * w + 1j * w * np.sqrt(1 - z ** 2),
                                             -z * w - 1j * w * np.sqrt(1 - z ** 2)]))
    np.testing.assert_allclose(lam_m, lam_p, rtol=1e-9)
    np.testing.assert_allclose(lam_m, closed, rtol=1e-9)
    # proportional damping -> the modal damping block is diagonal: 2 zeta w
    np.testing.assert_allclose(-np.diag(modal.A[3:, 3:]), 2 * z * w, rtol=1e-9)
    assert modal.coordinates == "modal" and modal.state_names[:2] == ("eta1", "eta2")


def test_modal_with_all_modes_has_the_physical_transfer_function(building):
    acts, sens, ground = _io(building)
    phys = physical_state_space(building, acts, sens, ground=ground)
    modal = modal_state_space(building, modal_analysis(building), acts, sens, ground=ground)
    np.testing.assert_allclose(modal.D, phys.D, atol=1e-12 * np.abs(phys.D).max())
    np.testing.assert_allclose(modal.F, phys.F, atol=1e-12)
    for s in (0.5j, 10j, 40j + 1.0, 200j):
        gp, gm = _transfer(phys, s), _transfer(modal, s)
        np.testing.assert_allclose(gm, gp, rtol=1e-8, atol=1e-12 * np.abs(gp).max())


def test_truncated_modal_model_matches_static_response_of_retained_modes(building):
    """Truncated model: DC gain of displacement = sum over retained modes phi phi^T / w^2."""
    basis = modal_analysis(building)
    acts = [io.actuator_at_dof(building, "a", 2)]
    sens = [io.sensor_at_dof(building, "d", 2, "displacement")]
    modal = modal_state_space(building, modal_analysis(building, n_modes=2), acts, sens)
    phi, w = basis.shapes[:, :2], basis.frequencies_rad_s[:2]
    expected = np.sum(phi[2] ** 2 / w ** 2)
    assert _transfer(modal, 0.0)[0, 0].real == pytest.approx(expected, rel=1e-10)


def test_beam_ground_influence_is_rigid_translation():
    beam = beam_model(length_m=2.0, n_elements=10, EI_n_m2=1e3, rho_A_kg_m=2.0, left="clamped", right="free")
    r = io.uniform_ground_input(beam).influence
    for x in np.linspace(0.2, 2.0, 17):  # away from the element touching the clamped support
        assert beam.point_interpolation(x) @ r == pytest.approx(1.0, abs=1e-12)
    assert beam.point_interpolation.slope(1.3) @ r == pytest.approx(0.0, abs=1e-12)


def test_point_actuator_and_sensor_use_shape_functions():
    beam = beam_model(length_m=1.0, n_elements=4, EI_n_m2=1.0, rho_A_kg_m=1.0, left="pinned", right="pinned")
    act = io.actuator_at_point(beam, "mid", 0.5)
    sen = io.sensor_at_point(beam, "s", 0.3, "velocity")
    np.testing.assert_allclose(act.influence, beam.point_interpolation(0.5))
    np.testing.assert_allclose(sen.output, beam.point_interpolation(0.3))
    # virtual work: generalized force b = N(x)^T, so b . q = displacement at x for any q
    q = RNG.normal(size=beam.n_dof)
    assert act.influence @ q == pytest.approx(beam.point_interpolation(0.5) @ q)


def test_sparse_2000_dof_beam_modal_state_space():
    beam = beam_model(length_m=10.0, n_elements=1000, EI_n_m2=2.0e5, rho_A_kg_m=10.0,
                      left="pinned", right="pinned", sparse=True)
    assert beam.n_dof == 2000 and beam.is_sparse
    basis = modal_analysis(beam, n_modes=20)
    acts = [io.actuator_at_point(beam, "a", 3.1)]
    sens = [io.sensor_at_point(beam, "acc", 7.3, "acceleration")]
    ss = modal_state_space(beam, basis, acts, sens, ground=io.uniform_ground_input(beam))
    assert ss.A.shape == (40, 40)
    # pinned-pinned closed form: w_k = (k pi / L)^2 sqrt(EI / rhoA)
    k = np.arange(1, 21)
    w_exact = (k * np.pi / 10.0) ** 2 * np.sqrt(2.0e5 / 10.0)
    lam = np.sort(np.abs(np.linalg.eigvals(ss.A).imag))[::2]
    np.testing.assert_allclose(lam, w_exact, rtol=1e-5)
    # B row of mode k is phi_k(3.1): mass-normalized continuous shape sqrt(2/(rhoA L)) sin(k pi x / L)
    np.testing.assert_allclose(np.abs(ss.B[20:, 0]), np.abs(np.sqrt(2 / 100.0) * np.sin(k * np.pi * 0.31)),
                               rtol=1e-4, atol=1e-6)


def test_sparse_and_dense_physical_models_agree():
    kw = dict(length_m=1.0, n_elements=6, EI_n_m2=10.0, rho_A_kg_m=1.0, left="clamped", right="free")
    dense, sparse = beam_model(**kw, sparse=False), beam_model(**kw, sparse=True)
    dense, sparse = (rayleigh_damping(m, alpha=0.1, beta=1e-4) for m in (dense, sparse))
    args = lambda m: ([io.actuator_at_point(m, "tip", 1.0)], [io.sensor_at_point(m, "a", 0.5, "acceleration")])
    a, b = physical_state_space(dense, *args(dense)), physical_state_space(sparse, *args(sparse))
    for name in "ABCD":
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-10,
                                   atol=1e-12 * np.abs(getattr(a, name)).max())


def test_force_disturbance_column():
    model = shear_building([1.0, 1.0], [100.0, 100.0])
    dist = io.actuator_at_dof(model, "wind", 1)
    ss = physical_state_space(model, [], [io.sensor_at_dof(model, "a", 1, "acceleration")],
                              ground=io.uniform_ground_input(model), disturbances=[dist])
    assert ss.disturbance_names == ("ground", "wind")
    np.testing.assert_allclose(ss.E[2:, 1], [0.0, 1.0])  # M = I
    assert ss.B.shape == (4, 0) and ss.D.shape == (1, 0)


def test_bad_dof_names_the_field_and_range(building):
    with pytest.raises(ConfigError) as exc:
        io.actuator_at_dof(building, "a", 42)
    assert "dof" in exc.value.field and "42 is outside 0..2" in str(exc.value)
    with pytest.raises(ConfigError, match="dof"):
        io.sensor_at_dof(building, "s", "floor9", "displacement")
    with pytest.raises(ConfigError, match="dof"):
        io.sensor_at_dof(building, "s", 1.5, "displacement")


def test_bad_kind_and_duplicates(building):
    with pytest.raises(ConfigError) as exc:
        io.sensor_at_dof(building, "s", 0, "strain")
    assert "kind" in exc.value.field and "'strain'" in str(exc.value)
    with pytest.raises(ConfigError, match="absolute"):
        io.sensor_at_dof(building, "s", 0, "velocity", absolute=True)
    a = io.actuator_at_dof(building, "same", 0)
    with pytest.raises(ConfigError, match=r"actuators\[1\].name.*'same'"):
        physical_state_space(building, [a, io.actuator_at_dof(building, "same", 1)], [])
    s = io.sensor_at_dof(building, "s", 0, "velocity")
    with pytest.raises(StructCtlError, match="sensors"):
        physical_state_space(building, [], [s, s])


def test_point_input_needs_interpolation_and_range(building):
    with pytest.raises(ConfigError, match="point_interpolation"):
        io.actuator_at_point(building, "a", 0.5)
    beam = beam_model(length_m=1.0, n_elements=4, EI_n_m2=1.0, rho_A_kg_m=1.0)
    with pytest.raises(ConfigError, match=r"x_m.*outside 0..1 m"):
        io.sensor_at_point(beam, "s", 1.5, "displacement")


def test_wrong_sized_vectors_and_basis(building):
    other = shear_building([1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ConfigError, match=r"actuators\[0\].influence.*length 3"):
        physical_state_space(building, [io.actuator_at_dof(other, "a", 0)], [])
    basis = modal_analysis(building)
    bad = type(basis)(basis.frequencies_rad_s, 2.0 * basis.shapes, basis.damping_ratios, basis.modal_damping)
    with pytest.raises(ModelError, match="mass-normalized"):
        modal_state_space(building, bad, [], [])
