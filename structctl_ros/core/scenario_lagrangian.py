"""``structure.type: lagrangian``: the derived equations, nonlinear dynamics and linearization
of a scenario, and the deviation plant its linear design drives."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

import numpy as np

from .model import channels as io
from .config import config_sha256, lagrangian_model_keys
from .errors import SimulationError
from .scenario_build import config_field

__all__ = ["LagrangianSystem", "lagrangian_system", "DeviationPlant", "readonly_array"]


@dataclass(frozen=True, eq=False)
class LagrangianSystem:
    """A ``type: lagrangian`` structure: equations, nonlinear dynamics and linearization.

    Force disturbances of the config (``disturbance[i].dof``) are added to the model as
    generalized forces on that coordinate (after the model's own ``disturbances``), so the
    nonlinear plant and the linearization take the same ``w``.

    Attributes
    ----------
    model : LagrangianModel (with the config's force disturbances)
    eom : EquationsOfMotion
    dynamics : NumericDynamics
    linearization : Linearization about ``(q0, q' = 0, u0, w0)``
    structure : StructuralModel ``(M, C, K)`` of the linearization
    actuators : tuple of Actuator, one per model input (influence ``-dR/du``)
    disturbances : tuple of Actuator, one per disturbance column (influence ``-dR/dw``)
    model_disturbances : tuple of str, the model's own disturbances (zero signal)
    q0, u0, w0, x_eq : the operating point (``x_eq = [q0; 0]``)
    outputs : tuple of str, sensor selection for ``NonlinearPlant`` (``q`` or ``q_dot``)
    y0 : (p,) sensor readings at the equilibrium
    """

    model: object
    eom: object
    dynamics: object
    linearization: object
    structure: object
    actuators: tuple
    disturbances: tuple
    model_disturbances: tuple
    q0: np.ndarray
    u0: np.ndarray
    w0: np.ndarray
    x_eq: np.ndarray
    outputs: tuple = ()
    y0: np.ndarray = None

    def with_sensors(self, sensors) -> "LagrangianSystem":
        """Copy with ``outputs`` / ``y0`` of ``sensors`` (unit displacement or velocity rows)."""
        coords = self.model.coordinates
        names, y0 = [], []
        for sen in sensors:
            j = int(np.argmax(np.abs(sen.output)))
            names.append(coords[j] if sen.kind == "displacement" else f"{coords[j]}_dot")
            y0.append(float(sen.output @ self.q0) if sen.kind == "displacement" else 0.0)
        return dataclasses.replace(self, outputs=tuple(names), y0=readonly_array(y0))


def readonly_array(values) -> np.ndarray:
    """A read-only float64 copy of ``values``."""
    out = np.array(values, dtype=np.float64)
    out.setflags(write=False)
    return out


#: derived systems by config content (deriving the equations takes about a second)
_SYSTEMS: dict[str, LagrangianSystem] = {}


def lagrangian_system(cfg: Mapping) -> LagrangianSystem:
    """The :class:`LagrangianSystem` of a validated config with a lagrangian structure (cached)."""
    key = config_sha256({"structure": cfg["structure"], "disturbance": cfg["disturbance"]})
    if key not in _SYSTEMS:
        if len(_SYSTEMS) > 16:
            _SYSTEMS.clear()
        _SYSTEMS[key] = _derive_system(cfg["structure"], cfg["disturbance"])
    return _SYSTEMS[key]


def _with_forces(model, entries):
    """``model`` plus one disturbance symbol per force entry, added to ``Q`` of its coordinate."""
    # imported here: sympy costs ~0.35 s, needed by lagrangian structures only
    import sympy

    if not entries:
        return model
    symbols, forces, extra = dict(model.symbols), list(model.generalized_forces), []
    for d in entries:
        name = d["name"]
        while name in symbols:
            name += "_"
        symbols[name] = sympy.Symbol(name, real=True)
        forces[d["dof"]] = forces[d["dof"]] + symbols[name]
        extra.append(name)
    return dataclasses.replace(model, disturbances=model.disturbances + tuple(extra),
                               generalized_forces=tuple(forces), symbols=MappingProxyType(symbols))


def _derive_system(s: Mapping, entries) -> LagrangianSystem:
    # imported here: core.lagrange loads sympy (~0.5 s, more than the rest of the scenario stack)
    from .lagrange import derive_equations, find_equilibria, lagrangian_from_dict, linearize

    with config_field("structure"):
        base = lagrangian_from_dict(lagrangian_model_keys(s), field_prefix="structure.")
        model = _with_forces(base, entries)
        eom = derive_equations(model)
        dyn = eom.numeric()
    n, m, nw = model.n_dof, len(model.inputs), len(model.disturbances)
    about = s["linearize_about"]
    u0 = np.zeros(m) if about["u"] is None else np.asarray(about["u"], dtype=float)
    w0 = np.zeros(nw)
    with config_field("structure.linearize_about"):
        if about["q"] is not None:
            q0 = np.asarray(about["q"], dtype=float)
        else:
            stable = [e.q for e in find_equilibria(eom, u0=u0) if e.stable]
            q0 = min(stable, key=lambda q: float(np.linalg.norm(q))) if stable else np.zeros(n)
        lin = linearize(eom, q0, u0=u0, w0=w0)
        structure = lin.to_structural_model()
    actuators = tuple(io.Actuator(name, lin.input_matrix[:, j]) for j, name in enumerate(model.inputs))
    names = base.disturbances + tuple(d["name"] for d in entries)
    dists = tuple(io.Actuator(name, lin.disturbance_matrix[:, j]) for j, name in enumerate(names))
    return LagrangianSystem(
        model=model, eom=eom, dynamics=dyn, linearization=lin, structure=structure, actuators=actuators,
        disturbances=dists, model_disturbances=base.disturbances, q0=readonly_array(q0),
        u0=readonly_array(u0), w0=readonly_array(w0), x_eq=readonly_array(np.concatenate((q0, np.zeros(n)))))


class DeviationPlant:
    """A plant in absolute coordinates seen in deviations from an operating point.

    ``output(du_held, dw) = inner.output(u0 + du_held, w0 + dw) - y0``,
    ``step(du, dw) = inner.step(u0 + du, w0 + dw)``, ``state = inner.state - x_eq``: the
    linear design (made on the linearization) acts on deviations, the nonlinear plant on
    absolute values. ``reset()`` without ``x0`` returns to the deviation ``x0`` given here.
    """

    def __init__(self, inner, *, x_eq, u0, w0, y0, x0=None) -> None:
        self.inner = inner
        self._x_eq, self._u0, self._w0, self._y0 = (np.array(a, dtype=np.float64) for a in (x_eq, u0, w0, y0))
        self._x0 = None if x0 is None else np.array(x0, dtype=np.float64)
        self._u, self._w = np.zeros_like(self._u0), np.zeros_like(self._w0)
        self._dx = np.zeros_like(self._x_eq)
        self._dx_view = self._dx.view()
        self._dx_view.flags.writeable = False
        self.reset()

    dt_s = property(lambda self: self.inner.dt_s)
    k = property(lambda self: self.inner.k)
    method = property(lambda self: self.inner.method)

    @property
    def state(self) -> np.ndarray:
        """(ns,) ``x_k - x_eq`` (read-only)."""
        np.subtract(self.inner.state, self._x_eq, out=self._dx)
        return self._dx_view

    def reset(self, x0=None) -> None:
        """Deviation ``x_0`` (default: the one given at construction, else 0)."""
        dx = self._x0 if x0 is None else np.asarray(x0, dtype=np.float64)
        self.inner.reset(self._x_eq if dx is None else self._x_eq + dx)

    def _shift(self, value, offset: np.ndarray, buf: np.ndarray, name: str) -> np.ndarray:
        if value is None:
            return offset
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != offset.shape:
            raise SimulationError(f"plant {name}: expected shape {offset.shape}, got {arr.shape}")
        return np.add(offset, arr, out=buf)

    def output(self, u_held=None, w=None) -> np.ndarray:
        """``y_k - y0`` (p,)."""
        y = self.inner.output(self._shift(u_held, self._u0, self._u, "u_held"), self._shift(w, self._w0, self._w, "w"))
        return y - self._y0

    def step(self, u=None, w=None) -> None:
        """Advance one sample with ``u0 + u``, ``w0 + w`` held."""
        self.inner.step(self._shift(u, self._u0, self._u, "u"), self._shift(w, self._w0, self._w, "w"))

    def energy(self) -> float:
        """``T + V`` of the absolute state (J)."""
        return self.inner.energy()
