"""Hamilton's canonical equations (Meirovitch eq. 2.44) from a :class:`~.model.LagrangianModel`.

With ``L = 1/2 q'^T A(q) q' + b(q)^T q' + L0(q)`` the momenta ``p = dL/dq' = A q' + b`` are
inverted linearly, ``H = 1/2 (p - b)^T A^-1 (p - b) - L0``, ``q' = dH/dp`` and
``p' = -dH/dq + Q - dF/dq'``.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy

from ..errors import ModelError
from .expressions import real_symbol
from .model import LagrangianModel

__all__ = ["HamiltonianEquations", "hamilton_equations"]


@dataclass(frozen=True, eq=False)
class HamiltonianEquations:
    """Hamilton's canonical equations (Meirovitch eq. 2.44).

    Attributes
    ----------
    q, p : tuple of sympy.Symbol (n,)
        Coordinates and conjugate momenta ``p_<q>``.
    momenta : tuple of sympy.Expr
        ``p_k = dL/dq'_k`` as functions of (q, q').
    velocities : tuple of sympy.Expr
        ``q'_k`` as functions of (q, p).
    hamiltonian : sympy.Expr
        ``H(q, p) = sum p q' - L``.
    generalized_forces : tuple of sympy.Expr
        Non-conservative ``Q_k - dF/dq'_k`` in terms of (q, p, u, w).
    qdot, pdot : tuple of sympy.Expr
        ``q' = dH/dp``, ``p' = -dH/dq + Q``.
    """

    model: LagrangianModel
    q: tuple
    p: tuple
    momenta: tuple
    velocities: tuple
    hamiltonian: sympy.Expr
    generalized_forces: tuple
    qdot: tuple
    pdot: tuple


def hamilton_equations(model: LagrangianModel, *, simplify: bool = True) -> HamiltonianEquations:
    """Derive Hamilton's canonical equations from a Lagrangian model.

    Raises
    ------
    ModelError
        If ``T`` is not quadratic (plus linear) in the rates, so ``p = dL/dq'`` cannot be
        inverted linearly, or a momentum name ``p_<q>`` collides with another name.
    """
    q, qd = model.q, model.qdot
    names = [f"p_{c}" for c in model.coordinates]
    clash = [s for s in names if s in model.symbols]
    if clash:
        raise ModelError(f"Hamiltonian of {model.name!r}: momentum name {clash[0]!r} collides with a model name")
    p = tuple(real_symbol(s) for s in names)
    L = model.lagrangian
    tidy = (lambda e: sympy.factor_terms(sympy.cancel(e))) if simplify else (lambda e: e)
    # L = 1/2 q'^T A(q) q' + b(q)^T q' + L0(q)  =>  H = 1/2 (p - b)^T A^-1 (p - b) - L0
    A = sympy.hessian(L, qd)
    if any(A.has(v) for v in qd) or A.det() == 0:
        raise ModelError(f"Hamiltonian of {model.name!r}: the kinetic energy must be quadratic in the "
                         f"rates with a regular mass matrix to invert p = dL/dq_dot (d2T/dq_dot2 = "
                         f"{sympy.sstr(A)})")
    at_rest = {v: 0 for v in qd}
    b = sympy.Matrix([sympy.diff(L, v) for v in qd]).subs(at_rest)
    L0 = L.subs(at_rest)
    A_inv = A.adjugate() / tidy(A.det())
    dp = sympy.Matrix(p) - b
    vel = {v: tidy(e) for v, e in zip(qd, A_inv * dp)}
    H_kin = tidy((dp.T * A_inv * dp)[0, 0] / 2)
    H = H_kin - L0
    momenta = tuple(tidy(sympy.diff(L, v)) for v in qd)
    nonc = tuple(tidy((Q - sympy.diff(model.dissipation, v)).subs(vel))
                 for Q, v in zip(model.generalized_forces, qd))
    qdot = tuple(tidy(sympy.diff(H, pk)) for pk in p)
    pdot = tuple(tidy(-sympy.diff(H_kin, c)) + sympy.diff(L0, c) + Q for c, Q in zip(q, nonc))
    return HamiltonianEquations(model=model, q=q, p=p, momenta=momenta, velocities=tuple(vel[v] for v in qd),
                                hamiltonian=H, generalized_forces=nonc, qdot=qdot, pdot=pdot)

