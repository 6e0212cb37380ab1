"""A system given by its energies: :class:`LagrangianModel`, validated from a mapping or YAML.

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
functions, the equilibria and the linearization.
"""
from __future__ import annotations

import keyword
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Callable, Mapping

import sympy


from ..config.loading import read_yaml
from ..errors import ConfigError, describe
from .expressions import MATH_FUNCTIONS, parse_expression, real_symbol

__all__ = ["LagrangianModel", "lagrangian_from_dict", "load_lagrangian"]

_TOP_KEYS = ("name", "type", "description", "coordinates", "angles", "parameters", "inputs",
             "disturbances", "kinetic", "potential", "dissipation", "virtual_work",
             "generalized_forces", "outputs")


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
        self.symbols[name] = real_symbol(name)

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


def _generalized_forces(raw: Mapping, coords: tuple, ns: _Namespace,
                        parse: Callable[..., sympy.Expr], p: str) -> tuple:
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


def _outputs(raw, coords: tuple, ns: _Namespace, parse: Callable[..., sympy.Expr], p: str) -> tuple:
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


def load_lagrangian(path: str | Path) -> LagrangianModel:
    """Read a Lagrangian model YAML file (see the module docstring).

    Raises
    ------
    ConfigError
        Unreadable file, invalid YAML or an invalid model (field named).
    """
    raw = read_yaml(path, "<file>")   # bounded: size, aliases, nesting, duplicate keys
    return lagrangian_from_dict(raw)
