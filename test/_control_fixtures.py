"""Beam fixtures for the control tests (built with the core model builders)."""
from __future__ import annotations

import numpy as np

from structctl_ros.core.model.damping import modal_damping
from structctl_ros.core.model.fem import beam_model
from structctl_ros.core.model.channels import actuator_at_point, sensor_at_point
from structctl_ros.core.model.modal import modal_analysis
from structctl_ros.core.model.statespace import modal_state_space, physical_state_space


def damped_beam(n_elements, *, zeta, left="clamped", right="free", n_modes=None):
    """Unit beam (L = EI = rhoA = 1) with modal damping ``zeta`` on the modes of the basis."""
    model = beam_model(length_m=1.0, n_elements=n_elements, EI_n_m2=1.0, rho_A_kg_m=1.0,
                       left=left, right=right)
    basis = modal_analysis(model, n_modes=n_modes)
    model = modal_damping(model, zeta, basis=basis)
    return model, modal_analysis(model, n_modes=n_modes)


def modal_plant(model, basis, x_act, x_sens, kinds=("displacement",)):
    acts = [actuator_at_point(model, f"a{i}", x) for i, x in enumerate(np.atleast_1d(x_act))]
    sens = [sensor_at_point(model, f"s{i}{k[0]}", x, k) for i, x in enumerate(np.atleast_1d(x_sens))
            for k in kinds]
    return modal_state_space(model, basis, acts, sens)


def physical_plant(model, x_act, x_sens, kinds=("displacement",)):
    acts = [actuator_at_point(model, f"a{i}", x) for i, x in enumerate(np.atleast_1d(x_act))]
    sens = [sensor_at_point(model, f"s{i}{k[0]}", x, k) for i, x in enumerate(np.atleast_1d(x_sens))
            for k in kinds]
    return physical_state_space(model, acts, sens), acts, sens
