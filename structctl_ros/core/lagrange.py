"""Equations of motion from energies: Lagrange's and Hamilton's equations (Meirovitch ch. 2-3).

A model is given by its kinetic energy ``T(q, q')``, potential energy ``V(q)``, an optional
Rayleigh dissipation function ``F(q, q')`` and the virtual work of the non-conservative
forces ``dW_nc = sum_k Q_k dq_k``. Lagrange's equations (Meirovitch eq. 2.37, with the
Rayleigh term of eq. 2.40)::

    d/dt(dT/dq'_k) - dT/dq_k + dV/dq_k + dF/dq'_k = Q_k,      k = 1..n

are derived symbolically and written ``M(q) q'' + h(q, q') + dV/dq + dF/dq' = Q``, with the
mass matrix ``M = d2T/dq'^2`` and the velocity terms ``h_k = sum_j d2T/(dq'_k dq_j) q'_j - dT/dq_k``
(centrifugal, Coriolis, gyroscopic). Hamilton's canonical equations (eq. 2.44), equilibrium
points and their stability (sec. 3.8) and the linearization into ``M, C, K`` and ``A, B``
(sec. 3.7) follow from the same model.

YAML format
-----------
::

    name: double_pendulum                 # optional, default "lagrangian"
    type: lagrangian                      # optional marker, must be "lagrangian" if given
    description: "Meirovitch Ex. 2.4"     # optional
    coordinates: [theta1, theta2]         # generalized coordinates q (required, unique names)
    angles: [theta1, theta2]              # optional: coordinates that are angles (2 pi periodic)
    parameters: {m1: 1.0, m2: 1.0, L1: 1.0, L2: 1.0, g: 9.81}   # name: finite number
    inputs: [F]                           # control inputs u (optional)
    disturbances: []                      # external disturbance inputs w (optional)
    kinetic: "1/2*(m1+m2)*L1**2*theta1_dot**2 + ..."             # T(q, q_dot) (required)
    potential: "-(m1+m2)*g*L1*cos(theta1) - m2*g*L2*cos(theta2)"  # V(q) (required)
    dissipation: "1/2*c*theta1_dot**2"    # Rayleigh F(q, q_dot) (optional, default 0)
    virtual_work: "F*(L1*cos(theta1)*delta_theta1 + L2*cos(theta2)*delta_theta2)"
    # ... or instead of virtual_work (not both):
    generalized_forces: {theta1: "F*L1*cos(theta1)", theta2: "F*L2*cos(theta2)"}
    outputs: {tip_x: "L1*sin(theta1) + L2*sin(theta2)"}   # optional sensors y(q, q_dot);
                                          # default: the coordinates themselves

Symbols allowed in the expressions: for each coordinate ``q`` the coordinate itself, its
rate ``q_dot`` and (only in ``virtual_work``) the virtual displacement ``delta_q``; the
parameters; the inputs and disturbances (only in ``virtual_work``/``generalized_forces``);
``pi`` and the functions ``sin cos tan asin acos atan atan2 sinh cosh tanh exp log sqrt Abs
sign``. ``T`` and ``F`` may not contain inputs, ``V`` may not contain rates. ``^`` means
``**``. Fractions such as ``1/2`` are exact. Missing ``generalized_forces`` entries are 0.
Anything else (unknown names, attribute access, strings, keywords...) is rejected with a
:class:`~structctl_ros.core.errors.ConfigError` naming the field and the symbol.
Parameters stay symbolic in the derived equations; their values are used by the numerical
functions (:meth:`EquationsOfMotion.numeric`), the equilibria and the linearization.
"""
from __future__ import annotations

import io
import itertools
import keyword
import math
import tokenize
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.optimize
import sympy
from sympy.parsing.sympy_parser import auto_number, convert_xor, parse_expr

from .errors import ConfigError, ModelError, describe

__all__ = [
    "LagrangianModel", "EquationsOfMotion", "NumericDynamics", "HamiltonianEquations",
    "Linearization", "Equilibrium", "lagrangian_from_dict", "load_lagrangian",
    "parse_expression", "derive_equations", "hamilton_equations", "linearize",
    "classify_equilibrium", "find_equilibria", "MATH_FUNCTIONS",
]

#: functions and constants usable in the expressions (nothing else is in scope)
MATH_FUNCTIONS: Mapping[str, Any] = MappingProxyType({
    name: getattr(sympy, name) for name in (
        "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
        "exp", "log", "sqrt", "Abs", "sign", "pi")
})
_OPERATORS = frozenset({"+", "-", "*", "/", "**", "^", "(", ")", ","})
_MAX_EXPR_CHARS = 20000
_MAX_NUMERIC_EXPONENT = 1000
_TOP_KEYS = ("name", "type", "description", "coordinates", "angles", "parameters", "inputs",
             "disturbances", "kinetic", "potential", "dissipation", "virtual_work",
             "generalized_forces", "outputs")
#: the only globals visible to the generated code (number wrappers of ``auto_number`` and the
#: unevaluated operators used by ``evaluate=False``); no builtins
_SAFE_GLOBALS = {"__builtins__": {}, **{k: getattr(sympy, k) for k in (
    "Integer", "Float", "Rational", "Add", "Mul", "Pow", "Symbol")}}


# --------------------------------------------------------------------------- parsing
def _symbol(name: str) -> sympy.Symbol:
    return sympy.Symbol(name, real=True)


def _check_tokens(text: str, field_name: str, allowed: Mapping[str, Any],
                  forbidden: Mapping[str, str]) -> None:
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(text).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError) as exc:
        raise ConfigError(field_name, f"expected a valid expression, got {describe(text)} ({exc})") from None
    for tok in tokens:
        if tok.type in (tokenize.NEWLINE, tokenize.NL, tokenize.ENDMARKER, tokenize.INDENT,
                        tokenize.DEDENT):
            continue
        if tok.type == tokenize.NAME:
            if tok.string in allowed or tok.string in MATH_FUNCTIONS:
                continue
            if tok.string in forbidden:
                raise ConfigError(field_name, f"symbol {tok.string!r} ({forbidden[tok.string]}) "
                                              "is not allowed in this expression")
            choices = sorted(allowed)
            raise ConfigError(field_name, f"unknown symbol {tok.string!r}; expected one of "
                                          f"{choices[:12]}{'...' if len(choices) > 12 else ''} or a math "
                                          "function (sin, cos, exp, sqrt, ...)")
        if tok.type == tokenize.NUMBER:
            if tok.string[-1] in "jJ":
                raise ConfigError(field_name, f"expected real numbers, got imaginary literal {tok.string!r}")
            continue
        if tok.type == tokenize.OP and tok.string in _OPERATORS:
            continue
        raise ConfigError(field_name, f"unsupported token {tok.string!r} in {describe(text)}; expected "
                                      "numbers, names, + - * / ** ^ ( ) and commas")


def _check_powers(expr: sympy.Basic, field_name: str) -> None:
    for node in sympy.preorder_traversal(expr):
        if isinstance(node, sympy.Pow) and node.exp.is_number:
            try:
                big = abs(complex(node.exp.evalf(15))) > _MAX_NUMERIC_EXPONENT
            except (TypeError, ValueError):
                big = True
            if big:
                raise ConfigError(field_name, f"numeric exponent too large in {describe(str(node))}; "
                                              f"expected |exponent| <= {_MAX_NUMERIC_EXPONENT}")


def parse_expression(text, field_name: str, allowed: Mapping[str, sympy.Symbol], *,
                     forbidden: Mapping[str, str] | None = None) -> sympy.Expr:
    """Parse one expression safely.

    Parameters
    ----------
    text : str or int or float
        The expression (numbers are accepted as constants).
    field_name : str
        Config field used in error messages, e.g. ``"kinetic"``.
    allowed : mapping name -> sympy.Symbol
        The only names (besides :data:`MATH_FUNCTIONS`) that may appear.
    forbidden : mapping name -> str, optional
        Known names that are not allowed here, with a description for the message.

    Returns
    -------
    sympy.Expr

    Raises
    ------
    ConfigError
        Unknown or forbidden symbol, syntax error, non-real constant, huge exponent.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ConfigError(field_name, f"expected an expression string, got {type(text).__name__} {describe(text)}")
    if not isinstance(text, str):
        if not math.isfinite(text):
            raise ConfigError(field_name, f"expected a finite number, got {text!r}")
        return sympy.nsimplify(text) if isinstance(text, int) else sympy.Float(text)
    if not text.strip():
        raise ConfigError(field_name, "expected an expression, got an empty string")
    if len(text) > _MAX_EXPR_CHARS:
        raise ConfigError(field_name, f"expected at most {_MAX_EXPR_CHARS} characters, got {len(text)}")
    _check_tokens(text, field_name, allowed, forbidden or {})
    local = dict(MATH_FUNCTIONS)
    local.update(allowed)
    trans = (auto_number, convert_xor)
    try:
        raw = parse_expr(text, local_dict=dict(local), global_dict=dict(_SAFE_GLOBALS),
                         transformations=trans, evaluate=False)
        _check_powers(raw, field_name)
        expr = parse_expr(text, local_dict=dict(local), global_dict=dict(_SAFE_GLOBALS),
                          transformations=trans)
    except ConfigError:
        raise
    except Exception as exc:  # SyntaxError, TypeError (wrong arity) ... from user text
        raise ConfigError(field_name, f"expected a valid expression, got {describe(text)} "
                                      f"({type(exc).__name__}: {exc})") from None
    if not isinstance(expr, sympy.Expr):
        raise ConfigError(field_name, f"expected a scalar expression, got {describe(text)}")
    if expr.has(sympy.I, sympy.zoo, sympy.nan, sympy.oo, -sympy.oo):
        raise ConfigError(field_name, f"expected a real finite expression, got {describe(str(expr))}")
    return expr


# --------------------------------------------------------------------------- model
@dataclass(frozen=True, eq=False)
class LagrangianModel:
    """A system given by energies in generalized coordinates (validated, immutable).

    Attributes
    ----------
    name : str
    coordinates : tuple of str, length n
    parameters : mapping str -> float
    inputs, disturbances : tuple of str (m control inputs u, nw disturbance inputs w)
    kinetic, potential, dissipation : sympy.Expr
        ``T(q, q')``, ``V(q)``, Rayleigh ``F(q, q')`` (0 if not given).
    generalized_forces : tuple of sympy.Expr, length n
        ``Q_k(q, q', u, w)``.
    outputs : tuple of (str, sympy.Expr)
        Sensor channels ``y_i(q, q')``.
    angles : tuple of str
        Coordinates that are angles (equilibria are wrapped to (-pi, pi]).
    symbols : mapping str -> sympy.Symbol
        Every name usable in the expressions (coordinates, ``<q>_dot``, ``delta_<q>``,
        ``<q>_ddot``, parameters, inputs, disturbances).
    """

    name: str
    coordinates: tuple
    parameters: Mapping[str, float]
    inputs: tuple
    disturbances: tuple
    kinetic: sympy.Expr
    potential: sympy.Expr
    dissipation: sympy.Expr
    generalized_forces: tuple
    outputs: tuple
    angles: tuple = ()
    description: str = ""
    symbols: Mapping[str, sympy.Symbol] = field(default_factory=dict)

    @property
    def n_dof(self) -> int:
        """Number of generalized coordinates ``n``."""
        return len(self.coordinates)

    def _syms(self, fmt: str, names=None) -> tuple:
        return tuple(self.symbols[fmt.format(c)] for c in (self.coordinates if names is None else names))

    q = property(lambda self: self._syms("{}"), doc="coordinate symbols (n,)")
    qdot = property(lambda self: self._syms("{}_dot"), doc="rate symbols ``<q>_dot`` (n,)")
    qddot = property(lambda self: self._syms("{}_ddot"), doc="acceleration symbols ``<q>_ddot`` (n,)")
    delta = property(lambda self: self._syms("delta_{}"), doc="virtual displacements ``delta_<q>``")
    parameter_symbols = property(lambda self: self._syms("{}", tuple(self.parameters)), doc="(np,)")
    input_symbols = property(lambda self: self._syms("{}", self.inputs), doc="u symbols (m,)")
    disturbance_symbols = property(lambda self: self._syms("{}", self.disturbances), doc="w symbols (nw,)")

    @property
    def lagrangian(self) -> sympy.Expr:
        """``L = T - V``."""
        return self.kinetic - self.potential


def _name_list(raw, field_name: str, *, required: bool = False) -> tuple[str, ...]:
    if raw is None:
        if required:
            raise ConfigError(field_name, "required: expected a non-empty list of names, got nothing")
        return ()
    if isinstance(raw, str) or not isinstance(raw, (list, tuple)):
        raise ConfigError(field_name, f"expected a list of names, got {type(raw).__name__} {describe(raw)}")
    if required and not raw:
        raise ConfigError(field_name, "expected a non-empty list of names, got []")
    for i, name in enumerate(raw):
        _check_identifier(name, f"{field_name}[{i}]")
    if len(set(raw)) != len(raw):
        dup = sorted({s for s in raw if list(raw).count(s) > 1})
        raise ConfigError(field_name, f"expected unique names, found duplicates {dup}")
    return tuple(raw)


def _check_identifier(name, field_name: str) -> None:
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name) \
            or name.startswith("_"):
        raise ConfigError(field_name, f"expected a Python-style identifier not starting with '_', got {describe(name)}")
    if name in MATH_FUNCTIONS:
        raise ConfigError(field_name, f"name {name!r} is reserved (a math function or constant)")


def _parameters(raw, field_name: str) -> dict[str, float]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise ConfigError(field_name, f"expected a mapping name: number, got {type(raw).__name__}")
    out = {}
    for name, value in raw.items():
        _check_identifier(name, f"{field_name}.{name}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{field_name}.{name}", f"expected a finite number, got {describe(value)}")
        out[name] = float(value)
    return out


class _Namespace:
    """Registry of all names with their kind; detects collisions."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.kind: dict[str, str] = {}
        self.symbols: dict[str, sympy.Symbol] = {}

    def add(self, name: str, kind: str, field_name: str) -> None:
        if name in self.kind:
            raise ConfigError(self.prefix + field_name, f"name {name!r} ({kind}) collides with the "
                                                        f"{self.kind[name]} of the same name")
        self.kind[name] = kind
        self.symbols[name] = _symbol(name)

    def subset(self, *kinds: str) -> dict[str, sympy.Symbol]:
        return {n: s for n, s in self.symbols.items() if self.kind[n].split(" ")[0] in kinds}

    def others(self, allowed: Mapping) -> dict[str, str]:
        return {n: k for n, k in self.kind.items() if n not in allowed}


def lagrangian_from_dict(raw: Mapping, *, field_prefix: str = "") -> LagrangianModel:
    """Validate a Lagrangian model description (the YAML format of the module docstring).

    Parameters
    ----------
    raw : mapping
        Parsed YAML.
    field_prefix : str
        Prepended to field names in errors (e.g. ``"model."`` when nested in a scenario).

    Returns
    -------
    LagrangianModel

    Raises
    ------
    ConfigError
        Naming the offending field: missing/unknown keys, bad names, non-numeric parameters,
        unknown symbols, non-linear virtual work, ...
    """
    p = field_prefix
    if not isinstance(raw, Mapping):
        raise ConfigError(p.rstrip(".") or "<root>", f"expected a mapping, got {type(raw).__name__}")
    unknown = sorted(set(raw) - set(_TOP_KEYS), key=str)
    if unknown:
        raise ConfigError(p + str(unknown[0]), f"unknown key; expected one of {list(_TOP_KEYS)}")
    if raw.get("type", "lagrangian") != "lagrangian":
        raise ConfigError(p + "type", f"expected 'lagrangian', got {describe(raw.get('type'))}")
    for key in ("kinetic", "potential", "coordinates"):
        if key not in raw:
            raise ConfigError(p + key, "required key is missing")
    coords = _name_list(raw["coordinates"], p + "coordinates", required=True)
    params = _parameters(raw.get("parameters"), p + "parameters")
    inputs = _name_list(raw.get("inputs"), p + "inputs")
    dists = _name_list(raw.get("disturbances"), p + "disturbances")
    ns = _Namespace(p)
    for c in coords:
        ns.add(c, "coordinate", "coordinates")
    for c in coords:
        ns.add(f"{c}_dot", f"rate of {c}", "coordinates")
        ns.add(f"{c}_ddot", f"acceleration of {c}", "coordinates")
        ns.add(f"delta_{c}", f"virtual displacement of {c}", "coordinates")
    for name in params:
        ns.add(name, "parameter", f"parameters.{name}")
    for name in inputs:
        ns.add(name, "input", "inputs")
    for name in dists:
        ns.add(name, "disturbance", "disturbances")
    angles = _name_list(raw.get("angles"), p + "angles")
    for i, a in enumerate(angles):
        if a not in coords:
            raise ConfigError(f"{p}angles[{i}]", f"expected one of the coordinates {list(coords)}, got {a!r}")

    def parse(key: str, text, *kinds: str) -> sympy.Expr:
        allowed = ns.subset(*kinds)
        return parse_expression(text, p + key, allowed, forbidden=ns.others(allowed))

    kinetic = parse("kinetic", raw["kinetic"], "coordinate", "rate", "parameter")
    potential = parse("potential", raw["potential"], "coordinate", "parameter")
    dissipation = (parse("dissipation", raw["dissipation"], "coordinate", "rate", "parameter")
                   if raw.get("dissipation") is not None else sympy.Integer(0))
    forces = _generalized_forces(raw, coords, ns, parse, p)
    outputs = _outputs(raw.get("outputs"), coords, ns, parse, p)
    name = raw.get("name", "lagrangian")
    if not isinstance(name, str) or not name:
        raise ConfigError(p + "name", f"expected a non-empty string, got {describe(name)}")
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(p + "description", f"expected a string, got {describe(desc)}")
    return LagrangianModel(
        name=name, coordinates=coords, parameters=MappingProxyType(params), inputs=inputs,
        disturbances=dists, kinetic=kinetic, potential=potential, dissipation=dissipation,
        generalized_forces=forces, outputs=outputs, angles=angles, description=desc,
        symbols=MappingProxyType(dict(ns.symbols)))


def _generalized_forces(raw, coords, ns: _Namespace, parse, p: str) -> tuple:
    if raw.get("virtual_work") is not None and raw.get("generalized_forces") is not None:
        raise ConfigError(p + "virtual_work", "expected either virtual_work or generalized_forces, got both")
    kinds = ("coordinate", "rate", "parameter", "input", "disturbance")
    if raw.get("virtual_work") is not None:
        dw = parse("virtual_work", raw["virtual_work"], *kinds, "virtual")
        deltas = [ns.symbols[f"delta_{c}"] for c in coords]
        forces = tuple(sympy.diff(dw, d) for d in deltas)
        rest = sympy.expand(dw - sum(f * d for f, d in zip(forces, deltas)))
        if any(f.has(*deltas) for f in forces) or sympy.simplify(rest) != 0:
            raise ConfigError(p + "virtual_work", "expected an expression linear and homogeneous in the "
                                                  f"virtual displacements {[str(d) for d in deltas]}, got "
                                                  f"{describe(str(dw))}")
        return forces
    gf = raw.get("generalized_forces")
    if gf is None:
        return tuple(sympy.Integer(0) for _ in coords)
    if not isinstance(gf, Mapping):
        raise ConfigError(p + "generalized_forces", f"expected a mapping coordinate: expression, got "
                                                    f"{type(gf).__name__}")
    for key in gf:
        if key not in coords:
            raise ConfigError(f"{p}generalized_forces.{key}", f"expected one of the coordinates {list(coords)}, "
                                                             f"got {describe(key)}")
    return tuple(parse(f"generalized_forces.{c}", gf[c], *kinds) if c in gf else sympy.Integer(0)
                 for c in coords)


def _outputs(raw, coords, ns: _Namespace, parse, p: str) -> tuple:
    if raw is None:
        return tuple((c, ns.symbols[c]) for c in coords)
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError(p + "outputs", f"expected a non-empty mapping name: expression, got {describe(raw)}")
    out = []
    for name, text in raw.items():
        if not isinstance(name, str) or not name:
            raise ConfigError(p + "outputs", f"expected non-empty string names, got {describe(name)}")
        out.append((name, parse(f"outputs.{name}", text, "coordinate", "rate", "parameter")))
    return tuple(out)


def load_lagrangian(path) -> LagrangianModel:
    """Read a Lagrangian model YAML file (see the module docstring).

    Raises
    ------
    ConfigError
        Unreadable file, invalid YAML or an invalid model (field named).
    """
    import yaml

    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("<file>", f"cannot read {str(path)!r}: {exc.strerror}") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError("<file>", f"invalid YAML in {str(path)!r}: {exc}") from None
    return lagrangian_from_dict(raw)


# --------------------------------------------------------------------------- Lagrange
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

    def numeric(self, parameters: Mapping[str, float] | None = None) -> "NumericDynamics":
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


def _as_eom(obj) -> EquationsOfMotion:
    if isinstance(obj, EquationsOfMotion):
        return obj
    if isinstance(obj, LagrangianModel):
        return derive_equations(obj)
    raise ConfigError("eom", f"expected EquationsOfMotion or LagrangianModel, got {type(obj).__name__}",
                      source="argument")


# --------------------------------------------------------------------------- numerics
def _vec(value, n: int, field_name: str) -> np.ndarray:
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
    """

    eom: EquationsOfMotion
    parameter_values: Mapping[str, float]
    _f: Mapping[str, Any] = field(repr=False)

    @classmethod
    def compile(cls, eom: EquationsOfMotion, values: Mapping[str, float]) -> "NumericDynamics":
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
        return (_vec(q, n, "q"), _vec(qd, n, "qdot"), np.zeros(n) if qdd is None else qdd,
                _vec(u, self.n_inputs, "u"), _vec(w, self.n_disturbances, "w"))

    def _eval(self, name: str, args, shape) -> np.ndarray:
        fn = self._f[name]
        if fn is None:
            return np.zeros(shape)
        return np.asarray(fn(*args), dtype=np.float64).reshape(shape)

    def mass(self, q, qdot=None) -> np.ndarray:
        """``M(q)`` (n, n)."""
        n = self.n_dof
        return self._eval("mass", self._args(q, qdot), (n, n))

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
            from .errors import SimulationError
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


# --------------------------------------------------------------------------- Hamilton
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
    p = tuple(_symbol(s) for s in names)
    L = model.lagrangian
    tidy = (lambda e: sympy.factor_terms(sympy.cancel(e))) if simplify else (lambda e: e)
    # L = 1/2 q'^T A(q) q' + b(q)^T q' + L0(q)  =>  H = 1/2 (p - b)^T A^-1 (p - b) - L0
    A = sympy.hessian(L, qd)
    if any(A.has(v) for v in qd) or sympy.hessian(L, qd).det() == 0:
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


# --------------------------------------------------------------------------- linearization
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

    def to_structural_model(self, *, description: str = ""):
        """Return the :class:`~structctl_ros.core.structure.StructuralModel` ``(M, C, K)``.

        Raises
        ------
        ModelError
            If ``K`` is indefinite (equilibrium unstable, e.g. an inverted pendulum), ``C`` is
            not symmetric (gyroscopic terms) or ``K`` not symmetric (circulatory forces); then
            use ``A, B`` (or ``mass, damping, stiffness``) directly.
        """
        from .structure import StructuralModel

        try:
            return StructuralModel(mass=self.mass, stiffness=self.stiffness, damping=self.damping,
                                   dof_names=self.model.coordinates,
                                   description=description or f"{self.model.name} linearized at q0 = {self.q0.tolist()}")
        except ModelError as exc:
            raise ModelError(f"linearization of {self.model.name!r} at q0 = {self.q0.tolist()} is not a "
                             f"structural model ({exc}); an unstable equilibrium has an indefinite stiffness "
                             "and gyroscopic/circulatory terms are non-symmetric: use the A, B matrices or "
                             "mass/damping/stiffness arrays of the Linearization instead") from None

    def to_state_space(self):
        """:class:`~structctl_ros.core.statespace.StateSpaceModel` ``(A, B, E, C, 0, 0)``, physical."""
        from .statespace import StateSpaceModel

        c = self.model.coordinates
        p = self.C.shape[0]
        return StateSpaceModel(A=self.A, B=self.B, E=self.E, C=self.C, D=np.zeros((p, self.B.shape[1])),
                               F=np.zeros((p, self.E.shape[1])),
                               state_names=tuple(c) + tuple(f"{s}_dot" for s in c),
                               input_names=self.model.inputs, disturbance_names=self.model.disturbances,
                               output_names=tuple(n for n, _ in self.model.outputs))


def _frozen(arr) -> np.ndarray:
    out = np.array(arr, dtype=np.float64)
    out.setflags(write=False)
    return out


#: relative residual below which (q0, 0) is accepted as an equilibrium
EQUILIBRIUM_RTOL = 1e-8


def linearize(eom, q0, *, u0=None, w0=None, parameters: Mapping[str, float] | None = None,
              check_equilibrium: bool = True) -> Linearization:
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
    eom = _as_eom(eom)
    dyn = eom.numeric(parameters)
    n = dyn.n_dof
    q0 = _vec(q0, n, "q0")
    u0 = _vec(u0, dyn.n_inputs, "u0")
    w0 = _vec(w0, dyn.n_disturbances, "w0")
    z = np.zeros(n)
    if check_equilibrium:
        args = dyn._args(q0, z, None, u0, w0)
        forcing = dyn._eval("forcing", args, (n,))
        scale = max(1.0, float(np.max(np.abs(dyn.residual_jacobians(q0, z, z, u0, w0)["q"]))))
        if np.max(np.abs(forcing)) > EQUILIBRIUM_RTOL * scale:
            raise ModelError(f"linearize {eom.model.name!r}: q0 = {q0.tolist()} is not an equilibrium for "
                             f"u0 = {u0.tolist()} (generalized force residual {forcing.tolist()})")
    jac = dyn.residual_jacobians(q0, z, z, u0, w0)
    M, C, K = jac["qddot"], jac["qdot"], jac["q"]
    Bf, Ef = -jac["u"], -jac["w"]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -np.linalg.solve(M, K)
    A[n:, n:] = -np.linalg.solve(M, C)
    B = np.vstack((np.zeros((n, Bf.shape[1])), np.linalg.solve(M, Bf)))
    E = np.vstack((np.zeros((n, Ef.shape[1])), np.linalg.solve(M, Ef)))
    return Linearization(model=eom.model, q0=_frozen(q0), u0=_frozen(u0), w0=_frozen(w0), mass=_frozen(M),
                         damping=_frozen(C), stiffness=_frozen(K), input_matrix=_frozen(Bf),
                         disturbance_matrix=_frozen(Ef), A=_frozen(A), B=_frozen(B), E=_frozen(E),
                         C=_frozen(dyn.output_jacobian(q0, z)))


# --------------------------------------------------------------------------- equilibria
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


def classify_equilibrium(eom, q0, *, u0=None, w0=None, parameters=None, tol: float = 1e-9) -> Equilibrium:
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
    return Equilibrium(q=lin.q0, stability=cls, eigenvalues=lam, stiffness_eigenvalues=_frozen(kev),
                       linearization=lin)


def _wrap(q: np.ndarray, angle_mask: np.ndarray) -> np.ndarray:
    out = q.copy()
    out[angle_mask] = np.pi - np.mod(np.pi - q[angle_mask], 2 * np.pi)
    return out


def find_equilibria(eom, *, u0=None, w0=None, guesses: Sequence | None = None,
                    bounds: Mapping[str, tuple[float, float]] | None = None, grid_points: int = 5,
                    exact: bool = False, parameters=None, tol: float = 1e-10) -> tuple[Equilibrium, ...]:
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
    eom = _as_eom(eom)
    model = eom.model
    dyn = eom.numeric(parameters)
    n = dyn.n_dof
    u0 = _vec(u0, dyn.n_inputs, "u0")
    w0 = _vec(w0, dyn.n_disturbances, "w0")
    if not isinstance(grid_points, int) or isinstance(grid_points, bool) or grid_points < 1:
        raise ConfigError("grid_points", f"expected a positive integer, got {describe(grid_points)}",
                          source="argument")
    mask = np.array([c in model.angles for c in model.coordinates])
    z = np.zeros(n)
    starts = [np.asarray(g, dtype=float) for g in (guesses or [])]
    for i, g in enumerate(starts):
        _vec(g, n, f"guesses[{i}]")
    starts.extend(_grid(model, bounds, grid_points))
    if exact:
        starts = _exact_roots(eom, dyn, u0, w0) + starts

    def fun(q):
        return -dyn._eval("forcing", dyn._args(q, z, None, u0, w0), (n,))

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
