"""Controllability / observability: PBH rank, Gramians, per-mode measures."""
from __future__ import annotations

import numpy as np
import pytest

from structctl_ros.core.model import channels as io
from structctl_ros.core.model.analysis import (controllability_gramian, controllability_rank, modal_controllability,
                                         modal_observability, observability_gramian, observability_rank)
from structctl_ros.core.model.damping import rayleigh_damping
from structctl_ros.core.model.discretize import discretize_zoh
from structctl_ros.core.errors import ConfigError, ModelError
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.lumped import shear_building
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.statespace import modal_state_space, physical_state_space


@pytest.fixture(scope="module")
def beam():
    """Pinned-pinned beam, 8 elements: modes alternate symmetric / antisymmetric about midspan."""
    return beam_model(length_m=1.0, n_elements=8, EI_n_m2=1.0, rho_A_kg_m=1.0, left="pinned", right="pinned")


def _symmetric_dimension(model) -> int:
    """Dimension of the subspace of q symmetric about midspan (w even, theta odd)."""
    names = model.dof_names
    mirror = np.zeros((model.n_dof, model.n_dof))
    for i, s in enumerate(names):
        kind, pos = s.split("@")
        x = float(pos.rstrip("m"))
        j = names.index(f"{kind}@{1.0 - x:.3f}m") if f"{kind}@{1.0 - x:.3f}m" in names else None
        mirror[i, j] = 1.0 if kind == "w" else -1.0
    return int(np.sum(np.linalg.eigvalsh(0.5 * (mirror + mirror.T)) > 0.5))


def test_midspan_actuator_cannot_control_antisymmetric_modes(beam):
    basis = modal_analysis(beam, n_modes=4)
    mid = [io.actuator_at_point(beam, "mid", 0.5)]
    ss = modal_state_space(beam, basis, mid, [])
    measure = modal_controllability(ss)
    # mode k of a pinned-pinned beam ~ sin(k pi x / L): zero at midspan for even k
    assert measure.normalized[1] < 1e-10 and measure.normalized[3] < 1e-10
    assert min(measure.normalized[0], measure.normalized[2]) > 0.99  # |sin(pi/2)| = |sin(3 pi/2)|
    test = controllability_rank(ss)
    assert test.rank == 8 - 4 and not test.full
    np.testing.assert_allclose(np.sort(np.abs(test.deficient_eigenvalues.imag)),
                               np.repeat(basis.frequencies_rad_s[[1, 3]], 2), rtol=1e-9)
    # an off-centre actuator controls all four modes
    off = modal_state_space(beam, basis, [io.actuator_at_point(beam, "a", 0.3)], [])
    assert controllability_rank(off).full
    assert modal_controllability(off).normalized.min() > 0.05


def test_pbh_rank_of_physical_beam_equals_symmetric_subspace(beam):
    ss = physical_state_space(beam, [io.actuator_at_point(beam, "mid", 0.5)], [])
    sym = _symmetric_dimension(beam)
    assert 0 < sym < beam.n_dof
    assert controllability_rank(ss).rank == 2 * sym
    assert controllability_rank(ss, method="pbh").rank == controllability_rank(ss.A, ss.B).rank


def test_midspan_sensor_cannot_observe_antisymmetric_modes(beam):
    basis = modal_analysis(beam, n_modes=4)
    ss = modal_state_space(beam, basis, [], [io.sensor_at_point(beam, "v", 0.5, "velocity")])
    measure = modal_observability(ss)
    assert measure.normalized[1] < 1e-10 and measure.normalized[3] < 1e-10 and measure.normalized[0] > 0.1
    assert observability_rank(ss).rank == 4
    both = modal_state_space(beam, basis, [], [io.sensor_at_point(beam, "v", 0.5, "velocity"),
                                               io.sensor_at_point(beam, "d", 0.2, "displacement")])
    assert observability_rank(both).full


def test_kalman_and_pbh_agree_on_a_small_system():
    model = rayleigh_damping(shear_building([1.0, 1.0], [100.0, 50.0]), alpha=0.1, beta=0.01)
    ss = physical_state_space(model, [io.actuator_at_dof(model, "a", 1)], [io.sensor_at_dof(model, "d", 0, "displacement")])
    for fn in (controllability_rank, observability_rank):
        assert fn(ss, method="kalman").rank == fn(ss, method="pbh").rank == 4
    dss = discretize_zoh(ss, 0.01)
    assert controllability_rank(dss).full  # discrete: PBH on Ad, Bd
    uncontrollable = np.zeros((4, 1))
    assert controllability_rank(ss.A, uncontrollable, method="kalman").rank == 0
    assert controllability_rank(ss.A, uncontrollable).rank == 0


def test_gramians_solve_lyapunov_and_sdof_closed_form():
    model = rayleigh_damping(shear_building([2.0, 1.0], [300.0, 200.0]), alpha=0.2, beta=0.005)
    ss = physical_state_space(model, [io.actuator_at_dof(model, "a", 1)],
                              [io.sensor_at_dof(model, "v", 0, "velocity")])
    wc = controllability_gramian(ss)
    wo = observability_gramian(ss)
    A, B, C = ss.A, ss.B, ss.C
    np.testing.assert_allclose(A @ wc.matrix + wc.matrix @ A.T, -B @ B.T, atol=1e-10 * np.abs(B @ B.T).max())
    np.testing.assert_allclose(A.T @ wo.matrix + wo.matrix @ A, -C.T @ C, atol=1e-10)
    assert wc.eigenvalues.min() > 0 and wo.eigenvalues.min() > 0  # full rank <-> controllable/observable
    # SDOF x'' + 2 z w x' + w^2 x = u: Wc = diag(1 / (4 z w^3), 1 / (4 z w))
    w, z = 4.0, 0.05
    sdof = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    np.testing.assert_allclose(controllability_gramian(sdof, np.array([[0.0], [1.0]])).matrix,
                               np.diag([1 / (4 * z * w ** 3), 1 / (4 * z * w)]), rtol=1e-10, atol=1e-14)


def test_gramian_needs_hurwitz_and_modal_measure_needs_modal():
    model = shear_building([1.0], [10.0])  # undamped
    ss = physical_state_space(model, [io.actuator_at_dof(model, "a", 0)], [])
    with pytest.raises(ModelError, match="Hurwitz"):
        controllability_gramian(ss)
    with pytest.raises(ConfigError, match="coordinates"):
        modal_controllability(ss)
    with pytest.raises(ConfigError, match="method"):
        controllability_rank(ss, method="gramian")
    with pytest.raises(ConfigError, match="tol"):
        controllability_rank(ss, tol=2.0)
