"""Equations of motion from energies: Lagrange's and Hamilton's equations (Meirovitch ch. 2-3).

A model is given by its kinetic energy ``T(q, q')``, potential energy ``V(q)``, an optional
Rayleigh dissipation function ``F(q, q')`` and the virtual work of the non-conservative
forces ``dW_nc = sum_k Q_k dq_k``. Lagrange's equations (Meirovitch eq. 2.37, with the
Rayleigh term of eq. 2.40)::

    d/dt(dT/dq'_k) - dT/dq_k + dV/dq_k + dF/dq'_k = Q_k,      k = 1..n

are derived symbolically and written ``M(q) q'' + h(q, q') + dV/dq + dF/dq' = Q``. Hamilton's
canonical equations (eq. 2.44), equilibrium points and their stability (sec. 3.8) and the
linearization into ``M, C, K`` and ``A, B`` (sec. 3.7) follow from the same model.

Modules (dependencies point down the list, no cycles):

``expressions``  safe parsing of the expression strings (token and exponent checks)
``model``        :class:`LagrangianModel`, validated from a mapping or a YAML file (format there)
``hamilton``     :class:`HamiltonianEquations`
``numeric``      :class:`NumericDynamics`, the lambdified ``M(q)``, forcing and Jacobians
``equations``    :class:`EquationsOfMotion`, :func:`derive_equations`
``linearize``    :class:`Linearization`, :func:`linearize`
``equilibria``   :class:`Equilibrium`, :func:`find_equilibria`, :func:`classify_equilibrium`
"""
from __future__ import annotations

from .equations import EquationsOfMotion, derive_equations
from .equilibria import STABILITY_CLASSES, Equilibrium, classify_equilibrium, find_equilibria
from .expressions import MATH_FUNCTIONS, parse_expression
from .hamilton import HamiltonianEquations, hamilton_equations
from .linearize import EQUILIBRIUM_RTOL, Linearization, linearize
from .model import LagrangianModel, lagrangian_from_dict, load_lagrangian
from .numeric import NumericDynamics

__all__ = [
    "LagrangianModel", "EquationsOfMotion", "NumericDynamics", "HamiltonianEquations",
    "Linearization", "Equilibrium", "lagrangian_from_dict", "load_lagrangian",
    "parse_expression", "derive_equations", "hamilton_equations", "linearize",
    "classify_equilibrium", "find_equilibria", "MATH_FUNCTIONS",
    "EQUILIBRIUM_RTOL", "STABILITY_CLASSES",
]
