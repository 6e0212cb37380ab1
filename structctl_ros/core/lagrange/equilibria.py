"""Equilibrium points of a Lagrangian model and their stability (Meirovitch sec. 3.8).

Equilibria solve ``f(q, q' = 0, u0, w0) = 0`` (:meth:`~.numeric.NumericDynamics.forcing`):
``scipy.optimize.root`` with the exact Jacobian from user guesses and a grid, optionally
after ``sympy.solve``. Stability follows from the eigenvalues of the linearization, with the
energy (Lyapunov) test in the critical case.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import scipy.optimize
import sympy

from ..errors import ConfigError, describe
from .equations import EquationsOfMotion, as_equations
from .linearize import Linearization, frozen_array, linearize
from .model import LagrangianModel
from .numeric import NumericDynamics, as_vector

__all__ = ["STABILITY_CLASSES", "Equilibrium", "classify_equilibrium", "find_equilibria"]

#: the values of :attr:`Equilibrium.stability`
STABILITY_CLASSES = ("asymptotically_stable", "stable", "unstable", "undetermined")


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """An equilibrium point and its stability (Meirovitch sec. 3.8).

    Attributes
    ----------
    q : ndarray (n,)
    stability : {"asymptotically_stable", "stable", "unstable", "undetermined"}
        From the eigenvalues of ``A``; in the critical case (no eigenvalue in the right
        half-plane, some on the imaginary axis) "stable" if ``K`` is symmetric positive
        definite and ``C`` symmetric positive semi-definite (the energy is a Lyapunov
        function: for a conservative system the Hessian of ``V`` is positive definite),
        else "undetermined".
    eigenvalues : ndarray (2n,) complex
    stiffness_eigenvalues : ndarray (n,)
        Eigenvalues of the symmetric part of ``K`` (the Hessian of ``V`` for conservative systems).
    linearization : Linearization
    """

    q: np.ndarray
    stability: str
    eigenvalues: np.ndarray
    stiffness_eigenvalues: np.ndarray
    linearization: Linearization

    @property
    def stable(self) -> bool:
        """True for "stable" or "asymptotically_stable"."""
        return self.stability in ("stable", "asymptotically_stable")


def _is_sym_psd(mat: np.ndarray, *, strict: bool, tol: float) -> bool:
    scale = max(1.0, float(np.max(np.abs(mat))))
    if np.max(np.abs(mat - mat.T)) > 1e-9 * scale:
        return False
    ev = np.linalg.eigvalsh(0.5 * (mat + mat.T))
    return bool(np.all(ev > tol * scale)) if strict else bool(np.all(ev >= -tol * scale))


def classify_equilibrium(eom: EquationsOfMotion | LagrangianModel, q0, *, u0=None, w0=None,
                         parameters: Mapping[str, float] | None = None, tol: float = 1e-9) -> Equilibrium:
    """Linearize about ``q0`` and classify its stability (see :class:`Equilibrium`).

    Parameters
    ----------
    tol : float
        Relative tolerance on eigenvalue real parts (scaled by ``max |lambda|``).
    """
    lin = linearize(eom, q0, u0=u0, w0=w0, parameters=parameters)
    lam = lin.eigenvalues
    scale = max(1.0, float(np.max(np.abs(lam))))
    if np.max(lam.real) > tol * scale:
        cls = "unstable"
    elif np.all(lam.real < -tol * scale):
        cls = "asymptotically_stable"
    elif _is_sym_psd(lin.stiffness, strict=True, tol=tol) and _is_sym_psd(lin.damping, strict=False, tol=tol):
        cls = "stable"
    else:
        cls = "undetermined"
    kev = np.linalg.eigvalsh(0.5 * (lin.stiffness + lin.stiffness.T))
    return Equilibrium(q=lin.q0, stability=cls, eigenvalues=lam, stiffness_eigenvalues=frozen_array(kev),
                       linearization=lin)


def _wrap(q: np.ndarray, angle_mask: np.ndarray) -> np.ndarray:
    out = q.copy()
    out[angle_mask] = np.pi - np.mod(np.pi - q[angle_mask], 2 * np.pi)
    return out


def find_equilibria(eom: EquationsOfMotion | LagrangianModel, *, u0=None, w0=None,
                    guesses: Sequence | None = None, bounds: Mapping[str, tuple[float, float]] | None = None,
                    grid_points: int = 5, exact: bool = False, parameters: Mapping[str, float] | None = None,
                    tol: float = 1e-10) -> tuple[Equilibrium, ...]:
    """Solve ``h(q, 0) + dV/dq = Q(q, 0, u0, w0)`` for the equilibria and classify them.

    Parameters
    ----------
    eom : EquationsOfMotion or LagrangianModel
    u0, w0 : array_like, optional
        Constant inputs.
    guesses : sequence of (n,) array_like, optional
        Starting points for the numerical solver (scipy ``root`` with the exact Jacobian).
    bounds : mapping coordinate -> (lo, hi), optional
        Box for a grid of ``grid_points`` starting values per coordinate. Default: angles
        span (-pi, pi], other coordinates are started at 0 only (give bounds or guesses).
    exact : bool
        Try ``sympy.solve`` first (exact solutions, e.g. 0 and pi for a pendulum);
        falls back to the numerical search if sympy cannot solve.
    tol : float
        Residual tolerance (relative to the stiffness scale) to accept a root.

    Returns
    -------
    tuple of Equilibrium
        Distinct equilibria (angles wrapped to (-pi, pi]), sorted lexicographically.
    """
    eom = as_equations(eom)
    model = eom.model
    dyn = eom.numeric(parameters)
    n = dyn.n_dof
    u0 = as_vector(u0, dyn.n_inputs, "u0")
    w0 = as_vector(w0, dyn.n_disturbances, "w0")
    if not isinstance(grid_points, int) or isinstance(grid_points, bool) or grid_points < 1:
        raise ConfigError("grid_points", f"expected a positive integer, got {describe(grid_points)}",
                          source="argument")
    mask = np.array([c in model.angles for c in model.coordinates])
    z = np.zeros(n)
    starts = [np.asarray(g, dtype=float) for g in (guesses or [])]
    for i, g in enumerate(starts):
        as_vector(g, n, f"guesses[{i}]")
    starts.extend(_grid(model, bounds, grid_points))
    if exact:
        starts = _exact_roots(eom, dyn, u0, w0) + starts

    def fun(q):
        return -dyn.forcing(q, z, u0, w0)

    def jac(q):
        return dyn.residual_jacobians(q, z, z, u0, w0)["q"]

    found: list[np.ndarray] = []
    for start in starts:
        sol = scipy.optimize.root(fun, start, jac=jac, method="hybr")
        qs = _wrap(sol.x, mask)
        scale = max(1.0, float(np.max(np.abs(jac(qs)))))
        if not np.all(np.isfinite(qs)) or np.max(np.abs(fun(qs))) > tol * scale:
            continue
        if not any(np.max(np.abs(_wrap(qs - f, mask))) < 1e-6 for f in found):
            found.append(qs)
    found.sort(key=lambda v: tuple(np.round(v, 9)))
    return tuple(classify_equilibrium(eom, qs, u0=u0, w0=w0, parameters=parameters) for qs in found)


def _grid(model: LagrangianModel, bounds, points: int) -> list[np.ndarray]:
    axes = []
    bounds = dict(bounds or {})
    for name in bounds:
        if name not in model.coordinates:
            raise ConfigError(f"bounds.{name}", f"expected one of the coordinates {list(model.coordinates)}",
                              source="argument")
    for c in model.coordinates:
        if c in bounds:
            lo, hi = (float(v) for v in bounds[c])
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ConfigError(f"bounds.{c}", f"expected finite lo <= hi, got {describe(bounds[c])}",
                                  source="argument")
            axes.append(np.linspace(lo, hi, points))
        elif c in model.angles:
            axes.append(-np.pi + 2 * np.pi * (np.arange(points) + 1) / points)
        else:
            axes.append(np.zeros(1))
    return [np.array(p) for p in itertools.product(*axes)]


def _exact_roots(eom: EquationsOfMotion, dyn: NumericDynamics, u0, w0) -> list[np.ndarray]:
    m = eom.model
    sub = {m.symbols[k]: sympy.nsimplify(v) for k, v in dyn.parameter_values.items()}
    sub.update({s: sympy.nsimplify(v) for s, v in zip(m.input_symbols, u0)})
    sub.update({s: sympy.nsimplify(v) for s, v in zip(m.disturbance_symbols, w0)})
    sub.update({s: 0 for s in m.qdot + m.qddot})
    eqs = [sympy.simplify(r.subs(sub)) for r in eom.residuals]
    try:
        sols = sympy.solve(eqs, list(m.q), dict=True)
    except (NotImplementedError, ValueError, TypeError):
        return []
    out = []
    for s in sols:
        try:
            vals = [complex(sympy.N(s.get(c, 0))) for c in m.q]
        except (TypeError, ValueError):  # free parameters left: a continuum of equilibria
            continue
        if all(abs(v.imag) < 1e-12 for v in vals):
            out.append(np.array([v.real for v in vals]))
    return out
