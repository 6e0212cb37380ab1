"""Lagrange's equations derived symbolically from a :class:`~.model.LagrangianModel`.

Meirovitch eq. 2.37 with the Rayleigh term of eq. 2.40::

    d/dt(dT/dq'_k) - dT/dq_k + dV/dq_k + dF/dq'_k = Q_k,      k = 1..n

written ``M(q) q'' + h(q, q') + dV/dq + dF/dq' = Q`` with ``M = d2T/dq'^2`` and the velocity
terms ``h_k = sum_j d2T/(dq'_k dq_j) q'_j - dT/dq_k`` (centrifugal, Coriolis, gyroscopic).
Parameters stay symbolic; :meth:`EquationsOfMotion.numeric` substitutes their values.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import sympy

from ..errors import ConfigError, ModelError, describe
from .model import LagrangianModel
from .numeric import NumericDynamics

__all__ = ["EquationsOfMotion", "as_equations", "derive_equations"]


def _simp(expr, enabled: bool):
    return sympy.simplify(expr) if enabled else sympy.expand(expr)


@dataclass(frozen=True, eq=False)
class EquationsOfMotion:
    """``M(q) q'' + h(q, q') + dV/dq + dF/dq' = Q(q, q', u, w)`` derived from a model.

    Attributes
    ----------
    model : LagrangianModel
    mass_matrix : sympy.ImmutableMatrix (n, n)
        ``M = d2T/dq'^2`` (symmetric).
    velocity_terms : sympy.ImmutableMatrix (n, 1)
        ``h_k = sum_j d2T/(dq'_k dq_j) q'_j - dT/dq_k``.
    potential_terms : sympy.ImmutableMatrix (n, 1)
        ``dV/dq``.
    dissipation_terms : sympy.ImmutableMatrix (n, 1)
        ``dF/dq'``.
    generalized_forces : sympy.ImmutableMatrix (n, 1)
        ``Q``.
    lhs, rhs : tuple of sympy.Expr, length n
        ``lhs_k = (M q'')_k + h_k + dV/dq_k + dF/dq'_k``, ``rhs_k = Q_k``.
    """

    model: LagrangianModel
    mass_matrix: sympy.ImmutableMatrix
    velocity_terms: sympy.ImmutableMatrix
    potential_terms: sympy.ImmutableMatrix
    dissipation_terms: sympy.ImmutableMatrix
    generalized_forces: sympy.ImmutableMatrix
    lhs: tuple
    rhs: tuple
    _cache: dict = field(default_factory=dict, repr=False)

    q = property(lambda self: self.model.q)
    qdot = property(lambda self: self.model.qdot)
    qddot = property(lambda self: self.model.qddot)

    @property
    def equations(self) -> tuple:
        """``sympy.Eq(lhs_k, rhs_k)`` for each coordinate."""
        return tuple(sympy.Eq(a, b) for a, b in zip(self.lhs, self.rhs))

    @property
    def residuals(self) -> tuple:
        """``lhs_k - rhs_k`` (zero along motions)."""
        return tuple(a - b for a, b in zip(self.lhs, self.rhs))

    def numeric(self, parameters: Mapping[str, float] | None = None) -> NumericDynamics:
        """Compile to numpy (cached for the model's own parameter values).

        Parameters
        ----------
        parameters : mapping, optional
            Values overriding the model's parameters (unknown names raise ConfigError).
        """
        values = dict(self.model.parameters)
        for name, value in (parameters or {}).items():
            if name not in values:
                raise ConfigError(f"parameters.{name}", f"unknown parameter; expected one of {list(values)}",
                                  source="argument")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"parameters.{name}", f"expected a finite number, got {describe(value)}",
                                  source="argument")
            values[name] = float(value)
        key = tuple(sorted(values.items()))
        if key not in self._cache:
            self._cache[key] = NumericDynamics.compile(self, values)
        return self._cache[key]

    def accelerations(self, q, qdot, u=None, w=None) -> np.ndarray:
        """``q''`` (n,) with the model's parameter values (see :meth:`NumericDynamics.accelerations`)."""
        return self.numeric().accelerations(q, qdot, u, w)


def derive_equations(model: LagrangianModel, *, simplify: bool = True) -> EquationsOfMotion:
    """Derive Lagrange's equations (Meirovitch eq. 2.37) symbolically.

    Parameters
    ----------
    model : LagrangianModel
    simplify : bool
        Apply ``sympy.simplify`` to every term (slow for large systems; off -> expanded).

    Returns
    -------
    EquationsOfMotion

    Raises
    ------
    ModelError
        If the mass matrix is identically singular (``T`` not quadratic in some rate).
    """
    q, qd, qdd = model.q, model.qdot, model.qddot
    T, V, F = model.kinetic, model.potential, model.dissipation
    n = len(q)
    momenta = [sympy.diff(T, v) for v in qd]
    mass = sympy.Matrix(n, n, lambda i, j: _simp(sympy.diff(momenta[i], qd[j]), simplify))
    if mass.det() == 0:
        raise ModelError(f"kinetic energy of {model.name!r}: mass matrix d2T/dq_dot2 is singular "
                         f"({sympy.sstr(mass)}); every coordinate needs inertia")
    vel = sympy.Matrix([_simp(sum(sympy.diff(momenta[i], q[j]) * qd[j] for j in range(n))
                              - sympy.diff(T, q[i]), simplify) for i in range(n)])
    pot = sympy.Matrix([_simp(sympy.diff(V, c), simplify) for c in q])
    dis = sympy.Matrix([_simp(sympy.diff(F, v), simplify) for v in qd])
    gen = sympy.Matrix([_simp(Q, simplify) for Q in model.generalized_forces])
    acc = mass * sympy.Matrix(qdd)
    lhs = tuple(acc[i] + vel[i] + pot[i] + dis[i] for i in range(n))
    return EquationsOfMotion(
        model=model, mass_matrix=sympy.ImmutableMatrix(mass), velocity_terms=sympy.ImmutableMatrix(vel),
        potential_terms=sympy.ImmutableMatrix(pot), dissipation_terms=sympy.ImmutableMatrix(dis),
        generalized_forces=sympy.ImmutableMatrix(gen), lhs=lhs, rhs=tuple(gen))


def as_equations(obj: EquationsOfMotion | LagrangianModel) -> EquationsOfMotion:
    """``obj`` itself, or the equations derived from a model (``simplify=True``).

    Raises
    ------
    ConfigError
        Neither an :class:`EquationsOfMotion` nor a :class:`LagrangianModel`.
    """
    if isinstance(obj, EquationsOfMotion):
        return obj
    if isinstance(obj, LagrangianModel):
        return derive_equations(obj)
    raise ConfigError("eom", f"expected EquationsOfMotion or LagrangianModel, got {type(obj).__name__}",
                      source="argument")
