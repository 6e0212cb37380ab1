"""Numerical (numpy) dynamics of a Lagrangian model: lambdified ``M(q)``, forcing, Jacobians.

State ``x = [q; q']`` (2n,), inputs ``u`` (m,), disturbances ``w`` (nw,). The residual of
Lagrange's equations is ``R = lhs - rhs`` (see :mod:`.equations`); the forcing is
``f(q, q', u, w) = -R(q, q', q'' = 0, u, w)``, so that ``M(q) q'' = f``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping, Protocol

import numpy as np
import sympy

from ..errors import ConfigError, SimulationError, describe
from .model import LagrangianModel

__all__ = ["NumericDynamics", "SymbolicEquations", "as_vector"]


class SymbolicEquations(Protocol):
    """What :meth:`NumericDynamics.compile` reads from an
    :class:`~structctl_ros.core.lagrange.equations.EquationsOfMotion` (declared structurally
    so that this module does not import ``equations``, which imports it)."""

    model: LagrangianModel
    mass_matrix: sympy.ImmutableMatrix

    @property
    def residuals(self) -> tuple: ...


def as_vector(value, n: int, field_name: str) -> np.ndarray:
    """``value`` as a finite float vector (n,); ``None`` -> zeros.

    Raises
    ------
    ConfigError
        Wrong length or non-finite entries (``field_name`` named, source "argument").
    """
    if value is None:
        return np.zeros(n)
    arr = np.asarray(value, dtype=np.float64).reshape(-1) if np.ndim(value) else np.full(1, float(value))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(field_name, f"expected {n} finite values, got {describe(value)}", source="argument")
    return arr


@dataclass(frozen=True, eq=False)
class NumericDynamics:
    """Numerical (numpy) functions of a model at fixed parameter values.

    State ``x = [q; q']`` (2n,), inputs ``u`` (m,), disturbances ``w`` (nw,). Build with
    :meth:`EquationsOfMotion.numeric`.

    Attributes
    ----------
    eom : EquationsOfMotion
    parameter_values : mapping str -> float
    """

    eom: SymbolicEquations
    parameter_values: Mapping[str, float]
    _f: Mapping[str, Any] = field(repr=False)

    @classmethod
    def compile(cls, eom: SymbolicEquations, values: Mapping[str, float]) -> "NumericDynamics":
        """Lambdify the equations with parameters substituted by ``values``."""
        m = eom.model
        sub = {m.symbols[k]: sympy.Float(v) for k, v in values.items()}
        q, qd, qdd, u, w = m.q, m.qdot, m.qddot, m.input_symbols, m.disturbance_symbols
        mass = eom.mass_matrix.subs(sub)
        resid = sympy.Matrix(eom.residuals).subs(sub)
        forcing = -resid.subs({a: 0 for a in qdd})          # rhs of M q'' = forcing
        outs = sympy.Matrix([e for _, e in m.outputs]).subs(sub)
        args = (q, qd, qdd, u, w)

        def lam(expr):
            return sympy.lambdify(args, expr, modules="numpy", cse=True)

        funcs = {
            "mass": lam(mass), "forcing": lam(forcing),
            "dR_dq": lam(resid.jacobian(q)), "dR_dqd": lam(resid.jacobian(qd)),
            "dR_du": lam(resid.jacobian(u)) if u else None,
            "dR_dw": lam(resid.jacobian(w)) if w else None,
            "kinetic": lam(m.kinetic.subs(sub)), "potential": lam(m.potential.subs(sub)),
            "outputs": lam(outs), "dy_dq": lam(outs.jacobian(q)), "dy_dqd": lam(outs.jacobian(qd)),
        }
        return cls(eom=eom, parameter_values=MappingProxyType(dict(values)), _f=MappingProxyType(funcs))

    n_dof = property(lambda self: self.eom.model.n_dof)
    n_states = property(lambda self: 2 * self.eom.model.n_dof)
    n_inputs = property(lambda self: len(self.eom.model.inputs))
    n_disturbances = property(lambda self: len(self.eom.model.disturbances))
    n_outputs = property(lambda self: len(self.eom.model.outputs))
    output_names = property(lambda self: tuple(n for n, _ in self.eom.model.outputs))

    def _args(self, q, qd, qdd=None, u=None, w=None):
        n = self.n_dof
        return (as_vector(q, n, "q"), as_vector(qd, n, "qdot"), np.zeros(n) if qdd is None else qdd,
                as_vector(u, self.n_inputs, "u"), as_vector(w, self.n_disturbances, "w"))

    def _eval(self, name: str, args, shape) -> np.ndarray:
        fn = self._f[name]
        if fn is None:
            return np.zeros(shape)
        return np.asarray(fn(*args), dtype=np.float64).reshape(shape)

    def mass(self, q, qdot=None) -> np.ndarray:
        """``M(q)`` (n, n)."""
        n = self.n_dof
        return self._eval("mass", self._args(q, qdot), (n, n))

    def forcing(self, q, qdot, u=None, w=None) -> np.ndarray:
        """``f = Q - h - dV/dq - dF/dq'`` (n,), the right-hand side of ``M(q) q'' = f``.

        Zero at ``q' = 0`` exactly at the equilibria for the inputs ``u, w``.
        """
        return self._eval("forcing", self._args(q, qdot, None, u, w), (self.n_dof,))

    def accelerations(self, q, qdot, u=None, w=None) -> np.ndarray:
        """Solve ``M(q) q'' = Q - h - dV/dq - dF/dq'`` for ``q''`` (n,).

        Raises
        ------
        SimulationError
            If ``M(q)`` is singular at this configuration.
        """
        args = self._args(q, qdot, None, u, w)
        n = self.n_dof
        try:
            return np.linalg.solve(self._eval("mass", args, (n, n)), self._eval("forcing", args, (n,)))
        except np.linalg.LinAlgError:
            raise SimulationError(f"mass matrix of {self.eom.model.name!r} is singular at q = {args[0]}") from None

    def __call__(self, x, u=None, w=None) -> np.ndarray:
        """State derivative ``x' = [q'; q'']`` (2n,) for ``x = [q; q']``."""
        n = self.n_dof
        x = np.asarray(x, dtype=np.float64)
        return np.concatenate((x[n:], self.accelerations(x[:n], x[n:], u, w)))

    def residual_jacobians(self, q, qdot, qddot, u=None, w=None) -> dict[str, np.ndarray]:
        """Jacobians of ``R = lhs - rhs`` w.r.t. q, q', q'' (= M), u and w at a point."""
        args = self._args(q, qdot, np.asarray(qddot, dtype=np.float64), u, w)
        n, mm, nw = self.n_dof, self.n_inputs, self.n_disturbances
        return {"q": self._eval("dR_dq", args, (n, n)), "qdot": self._eval("dR_dqd", args, (n, n)),
                "qddot": self._eval("mass", args, (n, n)), "u": self._eval("dR_du", args, (n, mm)),
                "w": self._eval("dR_dw", args, (n, nw))}

    def state_jacobian(self, x, u=None, w=None) -> np.ndarray:
        """``d x'/d x`` (2n, 2n), exact (from the symbolic residual Jacobians)."""
        n = self.n_dof
        x = np.asarray(x, dtype=np.float64)
        acc = self.accelerations(x[:n], x[n:], u, w)
        jac = self.residual_jacobians(x[:n], x[n:], acc, u, w)
        mass = jac["qddot"]
        out = np.zeros((2 * n, 2 * n))
        out[:n, n:] = np.eye(n)
        out[n:, :n] = -np.linalg.solve(mass, jac["q"])
        out[n:, n:] = -np.linalg.solve(mass, jac["qdot"])
        return out

    def energy(self, q, qdot) -> float:
        """Total mechanical energy ``E = T + V`` (J)."""
        args = self._args(q, qdot)
        return float(self._f["kinetic"](*args)) + float(self._f["potential"](*args))

    def outputs(self, q, qdot) -> np.ndarray:
        """Sensor readings ``y(q, q')`` (p,)."""
        return self._eval("outputs", self._args(q, qdot), (self.n_outputs,))

    def output_jacobian(self, q, qdot) -> np.ndarray:
        """``dy/dx`` (p, 2n)."""
        args, p, n = self._args(q, qdot), self.n_outputs, self.n_dof
        return np.hstack((self._eval("dy_dq", args, (p, n)), self._eval("dy_dqd", args, (p, n))))
