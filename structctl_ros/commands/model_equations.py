"""Text and LaTeX rendering of derived equations of motion.

Used by ``structctl model CONFIG [--latex]`` for Lagrangian configs (the command itself
lives in :mod:`structctl_ros.commands.model`).
"""
from __future__ import annotations

import sympy

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.lagrange import EquationsOfMotion, HamiltonianEquations, LagrangianModel

__all__ = ["format_equations", "latex_symbol_names"]


def latex_symbol_names(model: LagrangianModel) -> dict:
    """LaTeX names: ``theta1_dot`` -> ``\\dot{\\theta}_{1}``, ``delta_x`` -> ``\\delta x``, ``p_x`` -> ``p_{x}``."""
    names = {}
    for c in model.coordinates:
        base = sympy.latex(model.symbols[c])
        names[model.symbols[c]] = base
        for suffix, accent in (("_dot", "dot"), ("_ddot", "ddot")):
            head, _, sub = base.partition("_")
            names[model.symbols[c + suffix]] = f"\\{accent}{{{head}}}" + (f"_{sub}" if sub else "")
        names[model.symbols["delta_" + c]] = f"\\delta {base}"
        names[sympy.Symbol("p_" + c, real=True)] = f"p_{{{base}}}"
    return names


def _plain_lines(title: str, pairs) -> list[str]:
    return [title] + [f"  {sympy.sstr(a)} = {sympy.sstr(b)}" for a, b in pairs]


def format_equations(eom, *, latex: bool = False) -> str:
    """Render equations of motion.

    Parameters
    ----------
    eom : EquationsOfMotion or HamiltonianEquations
        From :func:`~structctl_ros.core.lagrange.derive_equations` or
        :func:`~structctl_ros.core.lagrange.hamilton_equations`.
    latex : bool
        LaTeX ``align*`` environment (``sympy.latex``) instead of plain text (``sympy.sstr``).

    Returns
    -------
    str
    """
    if isinstance(eom, EquationsOfMotion):
        model = eom.model
        pairs = list(zip(eom.lhs, eom.rhs))
        title = f"Lagrange's equations of {model.name!r} (Meirovitch eq. 2.37), coordinates {list(model.coordinates)}:"
        extra = [("M(q)", eom.mass_matrix)]
    elif isinstance(eom, HamiltonianEquations):
        model = eom.model
        pairs = ([(sympy.Symbol(f"{c}_dot", real=True), e) for c, e in zip(model.coordinates, eom.qdot)]
                 + [(sympy.Symbol(f"{p}_dot", real=True), e) for p, e in zip(map(str, eom.p), eom.pdot)])
        title = f"Hamilton's equations of {model.name!r} (Meirovitch eq. 2.44), momenta {[str(p) for p in eom.p]}:"
        extra = [("H", eom.hamiltonian)]
    else:
        raise ConfigError("eom", f"expected EquationsOfMotion or HamiltonianEquations, got {type(eom).__name__}",
                          source="argument")
    if not latex:
        lines = _plain_lines(title, pairs)
        lines += [f"  {name} = {sympy.sstr(value)}" for name, value in extra]
        return "\n".join(lines) + "\n"
    names = latex_symbol_names(model)
    for p in getattr(eom, "p", ()):
        names[sympy.Symbol(f"{p}_dot", real=True)] = f"\\dot{{{names[p]}}}"

    def tex(expr):
        return sympy.latex(expr, symbol_names=names)

    rows = [f"{tex(a)} &= {tex(b)}" for a, b in pairs]
    rows += [f"{'M(q)' if name == 'M(q)' else name} &= {tex(value)}" for name, value in extra]
    body = " \\\\\n".join(rows)
    return f"% {title}\n\\begin{{align*}}\n{body}\n\\end{{align*}}\n"
