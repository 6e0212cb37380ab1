"""Linearization of Lagrange's equations about an equilibrium (Meirovitch sec. 3.7).

With the residual ``R = lhs - rhs`` of :mod:`.equations`: ``M = dR/dq''``, ``C = dR/dq'``
(viscous + gyroscopic), ``K = dR/dq``, ``B_f = -dR/du``, ``E_f = -dR/dw``, and for
``x = [dq; dq']``: ``A = [[0, I], [-M^-1 K, -M^-1 C]]``, ``B = [0; M^-1 B_f]``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import ModelError
from ..model.statespace import StateSpaceModel
from ..model.structure import StructuralModel
from .equations import EquationsOfMotion, as_equations
from .model import LagrangianModel
from .numeric import as_vector

__all__ = ["EQUILIBRIUM_RTOL", "Linearization", "frozen_array", "linearize"]


@dataclass(frozen=True, eq=False)
class Linearization:
    """``M dq'' + C dq' + K dq = B_f du + E_f dw`` about an equilibrium (Meirovitch sec. 3.7).

    Attributes
    ----------
    q0, u0, w0 : ndarray (n,), (m,), (nw,)
    mass, damping, stiffness : ndarray (n, n)
        ``dR/dq''``, ``dR/dq'`` (viscous + gyroscopic), ``dR/dq`` of the residual ``R = lhs - rhs``.
    input_matrix, disturbance_matrix : ndarray (n, m), (n, nw)
        Generalized force per unit input ``-dR/du``, ``-dR/dw``.
    A, B, E : ndarray (2n, 2n), (2n, m), (2n, nw)
        First-order form for ``x = [dq; dq']``.
    C : ndarray (p, 2n)
        Output Jacobian ``dy/dx``.
    """

    model: LagrangianModel
    q0: np.ndarray
    u0: np.ndarray
    w0: np.ndarray
    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    input_matrix: np.ndarray
    disturbance_matrix: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A`` sorted by real part."""
        lam = np.linalg.eigvals(self.A)
        return lam[np.lexsort((lam.imag, lam.real))]

    def to_structural_model(self, *, description: str = "") -> StructuralModel:
        """Return the :class:`~structctl_ros.core.model.structure.StructuralModel` ``(M, C, K)``.

        Raises
        ------
        ModelError
            If ``K`` is indefinite (equilibrium unstable, e.g. an inverted pendulum), ``C`` is
            not symmetric (gyroscopic terms) or ``K`` not symmetric (circulatory forces); then
            use ``A, B`` (or ``mass, damping, stiffness``) directly.
        """
        try:
            return StructuralModel(mass=self.mass, stiffness=self.stiffness, damping=self.damping,
                                   dof_names=self.model.coordinates,
                                   description=description or f"{self.model.name} linearized at q0 = {self.q0.tolist()}")
        except ModelError as exc:
            raise ModelError(f"linearization of {self.model.name!r} at q0 = {self.q0.tolist()} is not a "
                             f"structural model ({exc}); an unstable equilibrium has an indefinite stiffness "
                             "and gyroscopic/circulatory terms are non-symmetric: use the A, B matrices or "
                             "mass/damping/stiffness arrays of the Linearization instead") from None

    def to_state_space(self) -> StateSpaceModel:
        """:class:`~structctl_ros.core.model.statespace.StateSpaceModel` ``(A, B, E, C, 0, 0)``, physical."""
        c = self.model.coordinates
        p = self.C.shape[0]
        return StateSpaceModel(A=self.A, B=self.B, E=self.E, C=self.C, D=np.zeros((p, self.B.shape[1])),
                               F=np.zeros((p, self.E.shape[1])),
                               state_names=tuple(c) + tuple(f"{s}_dot" for s in c),
                               input_names=self.model.inputs, disturbance_names=self.model.disturbances,
                               output_names=tuple(n for n, _ in self.model.outputs))


def frozen_array(arr) -> np.ndarray:
    """A read-only float64 copy of ``arr`` (for the frozen result dataclasses)."""
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


#: relative residual below which (q0, 0) is accepted as an equilibrium
EQUILIBRIUM_RTOL = 1e-8


def linearize(eom: EquationsOfMotion | LagrangianModel, q0, *, u0=None, w0=None,
              parameters: Mapping[str, float] | None = None, check_equilibrium: bool = True) -> Linearization:
    """Linearize about the equilibrium ``(q0, q' = 0)`` with inputs held at ``u0, w0``.

    Parameters
    ----------
    eom : EquationsOfMotion or LagrangianModel
    q0 : (n,) array_like
    u0, w0 : array_like, optional
        Constant inputs (zeros if omitted).
    parameters : mapping, optional
        Parameter overrides.
    check_equilibrium : bool
        Raise :class:`ModelError` if ``(q0, 0)`` does not satisfy the equations.

    Returns
    -------
    Linearization
    """
    eom = as_equations(eom)
    dyn = eom.numeric(parameters)
    n = dyn.n_dof
    q0 = as_vector(q0, n, "q0")
    u0 = as_vector(u0, dyn.n_inputs, "u0")
    w0 = as_vector(w0, dyn.n_disturbances, "w0")
    z = np.zeros(n)
    jac = dyn.residual_jacobians(q0, z, z, u0, w0)
    M, C, K = jac["qddot"], jac["qdot"], jac["q"]
    if check_equilibrium:
        forcing = dyn.forcing(q0, z, u0, w0)
        scale = max(1.0, float(np.max(np.abs(K))))
        if np.max(np.abs(forcing)) > EQUILIBRIUM_RTOL * scale:
            raise ModelError(f"linearize {eom.model.name!r}: q0 = {q0.tolist()} is not an equilibrium for "
                             f"u0 = {u0.tolist()} (generalized force residual {forcing.tolist()})")
    Bf, Ef = -jac["u"], -jac["w"]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -np.linalg.solve(M, K)
    A[n:, n:] = -np.linalg.solve(M, C)
    B = np.vstack((np.zeros((n, Bf.shape[1])), np.linalg.solve(M, Bf)))
    E = np.vstack((np.zeros((n, Ef.shape[1])), np.linalg.solve(M, Ef)))
    return Linearization(model=eom.model, q0=frozen_array(q0), u0=frozen_array(u0), w0=frozen_array(w0),
                         mass=frozen_array(M), damping=frozen_array(C), stiffness=frozen_array(K),
                         input_matrix=frozen_array(Bf), disturbance_matrix=frozen_array(Ef),
                         A=frozen_array(A), B=frozen_array(B), E=frozen_array(E),
                         C=frozen_array(dyn.output_jacobian(q0, z)))
