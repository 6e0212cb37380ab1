"""Scenario: everything one run needs, built from a validated config.

Building order: structure -> damping -> actuators / sensors -> state space
(physical or modal) -> exact ZOH discretization -> precomputed disturbance
``w`` (n_steps, nw) and sensor noise ``v`` (n_steps, p).

Disturbance columns (E, F): ground-motion entries first (``E = [0; -r]`` through
:func:`~structctl_ros.core.io.uniform_ground_input`, in m/s^2), then force entries in
config order (point forces in N built as :class:`~structctl_ros.core.io.Actuator`
influence vectors and passed as ``disturbances=`` to the state-space builders, so
``E = [0; M^-1 d]``). ``w_k`` is held (ZOH) over ``[t_k, t_{k+1})``, ``t_k = k dt_s``.

Random streams (all reproducible per ``simulation.seed``):

* sensor noise: ``numpy.random.default_rng(seed)``, ``v = std * standard_normal((n_steps, p))``;
* disturbance entry ``i`` (noise forces, stochastic ground motion): ``default_rng([seed, 1 + i])``,
  so adding a sensor or a disturbance does not change the other streams.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from .config import validate_config
from .errors import ConfigError, SimulationError, StructCtlError
from .simulate import DiscretePlant
from .schema import index, join

__all__ = ["Scenario", "LagrangianSystem", "DeviationPlant", "build", "build_structure", "apply_damping",
           "config_sha256", "disturbance_signals", "ground_acceleration", "lagrangian_system"]


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything a run needs (see ``docs/ARCHITECTURE.md``).

    Attributes
    ----------
    name : str
    config : dict
        Validated config, defaults filled in.
    config_sha256 : str
        SHA-256 of the canonical JSON of ``config`` (sorted keys, no spaces).
    structure : StructuralModel
        With the configured damping matrix.
    actuators : tuple of Actuator, length m
    sensors : tuple of Sensor, length p
    continuous : StateSpaceModel
        In the configured coordinates (physical ``[q; q']`` or modal ``[eta; eta']``).
    discrete : DiscreteStateSpace
        Exact ZOH of ``continuous`` at ``dt_s``.
    dt_s : float
        ``1 / simulation.rate_hz``.
    n_steps : int
        ``round(duration_s / dt_s)``.
    disturbance : (n_steps, nw) ndarray
        ``w_k`` per plant sample, columns in ``discrete.disturbance_names`` order.
    sensor_noise : (n_steps, p) ndarray
        ``v_k`` added to ``y_k``.
    sensor_noise_std : (p,) ndarray
    saturation_n : (m,) ndarray
        Per-actuator ``|u|`` limit in N (``inf`` = none).
    seed : int
    controller_config, estimator_config : dict
        The ``controller`` / ``estimator`` sections, for ``control.design_from_model``.
    source_path : str or None
        The YAML file the scenario came from (extension to the contract).
    lagrangian : LagrangianSystem or None
        For ``structure.type: lagrangian``: the derived equations, the nonlinear dynamics
        and the linearization the state space is (extension to the contract).
    initial_state : (ns,) ndarray or None
        ``x_0`` of :meth:`make_plant` in the plant's state coordinates (deviation from the
        equilibrium for lagrangian models); None = zeros.
    """

    name: str
    config: dict
    config_sha256: str
    structure: object
    actuators: tuple
    sensors: tuple
    continuous: object
    discrete: object
    dt_s: float
    n_steps: int
    disturbance: np.ndarray
    sensor_noise: np.ndarray
    sensor_noise_std: np.ndarray
    saturation_n: np.ndarray
    seed: int
    controller_config: dict
    estimator_config: dict
    source_path: str | None = None
    lagrangian: "LagrangianSystem | None" = None
    initial_state: np.ndarray | None = None

    def make_plant(self, *, x0=None):
        """The plant stepper of this scenario (interface of ``DiscretePlant``).

        Linear models and ``simulation.plant: linear``: ``DiscretePlant(self.discrete)``.
        Lagrangian models with ``simulation.plant: nonlinear``: a :class:`DeviationPlant`
        around a :class:`~structctl_ros.core.nonlinear.NonlinearPlant` at ``dt_s`` (method
        ``simulation.integrator``), so that both plants take the design's deviations
        ``du = u - u0`` and return ``y - y0``. ``reset()`` without ``x0`` returns to ``x0``
        (default: :attr:`initial_state`).
        """
        from .simulate import DiscretePlant

        x_init = self.initial_state if x0 is None else np.asarray(x0, dtype=np.float64)
        sys = self.lagrangian
        if sys is None or self.config["simulation"]["plant"] == "linear":
            if x_init is None:
                return DiscretePlant(self.discrete)
            return _InitialStatePlant(self.discrete, x0=x_init)
        from .nonlinear import NonlinearPlant

        sim = self.config["simulation"]
        inner = NonlinearPlant(sys.dynamics, dt_s=self.dt_s, method=sim["integrator"], outputs=sys.outputs,
                               x0=sys.x_eq + (0.0 if x_init is None else x_init), substeps=sim["substeps"])
        return DeviationPlant(inner, x_eq=sys.x_eq, u0=sys.u0, w0=sys.w0, y0=sys.y0, x0=x_init)

    @property
    def t_s(self) -> np.ndarray:
        """(n_steps,) sample times ``k dt_s``."""
        return np.arange(self.n_steps) * self.dt_s

    @property
    def basis(self):
        """The retained :class:`ModalBasis` for modal models, else None."""
        return self.continuous.basis


def config_sha256(cfg: Mapping) -> str:
    """SHA-256 hex digest of the canonical JSON (sorted keys, compact) of ``cfg``."""
    text = json.dumps(cfg, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


@contextlib.contextmanager
def _field(path: str) -> Iterator[None]:
    """Re-raise errors of a builder as a ConfigError naming the config field ``path``."""
    try:
        yield
    except ConfigError as exc:
        if exc.source == "config":
            raise
        sub = exc.field.split("'.")[-1] if "'." in exc.field else exc.field
        raise ConfigError(join(path, sub) if sub else path, exc.problem) from None
    except StructCtlError as exc:
        raise ConfigError(path, str(exc)) from None


def _expand(value, n: int) -> np.ndarray:
    return np.full(n, float(value)) if np.isscalar(value) else np.asarray(value, dtype=float)


def build_structure(s: Mapping):
    """StructuralModel of a validated ``structure`` section (its own damping, if any)."""
    from . import fem, lumped

    kind = s["type"]
    with _field("structure"):
        if kind == "lumped":
            return lumped.lumped_model(s["mass_kg"], s["stiffness_n_m"], s["damping_n_s_m"], s["dof_names"],
                                       description="explicit lumped model")
        if kind == "chain":
            return lumped.spring_mass_chain(s["masses_kg"], s["stiffnesses_n_m"], dampers_n_s_m=s["dampers_n_s_m"],
                                            fixed_left=s["fixed_left"], fixed_right=s["fixed_right"])
        if kind == "shear_building":
            n = s["floors"]
            c = None if s["damping_n_s_m"] is None else _expand(s["damping_n_s_m"], n)
            return lumped.shear_building(_expand(s["mass_kg"], n), _expand(s["stiffness_n_m"], n),
                                         story_damping_n_s_m=c)
        common = dict(length_m=s["length_m"], n_elements=s["n_elements"], rho_A_kg_m=s["rho_A_kg_m"],
                      left=s["left"], right=s["right"], mass_matrix=s["mass_matrix"], sparse=s["sparse"],
                      point_masses=[(p["x_m"], p["mass_kg"]) for p in s["point_masses"]],
                      springs=[(p["x_m"], p["stiffness_n_m"]) for p in s["springs"]])
        if kind == "beam":
            return fem.beam_model(EI_n_m2=s["EI_n_m2"], **common)
        return fem.rod_model(EA_n=s["EA_n"], **common)
    raise AssertionError(kind)  # pragma: no cover - the schema admits no other type


def apply_damping(model, d: Mapping):
    """Return ``model`` with the damping of a validated ``damping`` section."""
    kind = d["type"]
    if kind in ("explicit", "none"):
        return model
    from . import damping, modal

    with _field("damping"):
        if kind == "rayleigh":
            return damping.rayleigh_damping(model, alpha=d["alpha"], beta=d["beta"])
        i, j = d["modes"] if kind == "rayleigh_ratios" else (1, 1)
        basis = modal.modal_analysis(model, n_modes=max(i, j) if kind == "rayleigh_ratios" else None)
        if kind == "rayleigh_ratios":
            wi, wj = basis.frequencies_rad_s[i - 1], basis.frequencies_rad_s[j - 1]
            alpha, beta = damping.rayleigh_coefficients_for(float(wi), float(wj), d["zeta"], d["zeta"])
            return damping.rayleigh_damping(model, alpha=alpha, beta=beta)
        ratios = d["ratios"] if d["ratios"] is not None else [d["ratio"]] * model.n_dof
        return damping.modal_damping(model, ratios, basis=basis)


def _actuators(model, cfg: Mapping) -> tuple:
    from . import io

    actuators = []
    for i, a in enumerate(cfg["actuators"]):
        with _field(index("actuators", i)):
            actuators.append(io.actuator_at_dof(model, a["name"], a["dof"]) if a["dof"] is not None
                             else io.actuator_at_point(model, a["name"], a["x_m"]))
    return tuple(actuators)


def _sensors(model, cfg: Mapping) -> tuple:
    from . import io

    sensors = []
    for i, s in enumerate(cfg["sensors"]):
        with _field(index("sensors", i)):
            sensors.append(io.sensor_at_dof(model, s["name"], s["dof"], s["kind"], absolute=s["absolute"])
                           if s["dof"] is not None else
                           io.sensor_at_point(model, s["name"], s["x_m"], s["kind"], absolute=s["absolute"]))
    return tuple(sensors)


def _disturbance_inputs(model, entries):
    """(ground inputs, force disturbances, entries in E-column order)."""
    from . import io

    ground, forces, g_entries, f_entries = [], [], [], []
    for i, d in enumerate(entries):
        path = index("disturbance", i)
        with _field(path):
            if d["type"] == "ground_motion":
                ground.append(io.uniform_ground_input(model, name=d["name"]))
                g_entries.append((i, d))
            else:
                forces.append(io.actuator_at_dof(model, d["name"], d["dof"]) if d["dof"] is not None
                              else io.actuator_at_point(model, d["name"], d["x_m"]))
                f_entries.append((i, d))
    return ground, forces, g_entries + f_entries


def ground_acceleration(d: Mapping, *, dt_s: float, n_steps: int, rng: np.random.Generator,
                        base_dir: Path | None, path: str) -> np.ndarray:
    """(n_record,) ground acceleration (m/s^2) of a ground-motion entry at ``dt_s``, scaled."""
    from . import ground_motion as gm_mod

    rec = d["record"]
    with _field(path):
        if rec in ("kanai_tajimi", "clough_penzien"):
            gm = _stochastic(gm_mod, d, dt_s=dt_s, n_steps=n_steps, rng=rng)
        elif rec.lower().endswith(".at2"):
            p = Path(rec)
            if not p.is_absolute() and base_dir is not None:
                p = base_dir / p
            gm = gm_mod.read_at2(p)
        else:
            gm = gm_mod.builtin(rec)
        gm = gm_mod.resample(gm, dt_s)
        if d["pga_m_s2"] is not None:
            gm = gm_mod.scale_to_pga(gm, d["pga_m_s2"])
        acc = np.asarray(gm.acceleration_m_s2, dtype=float)
    scale = 1.0 if d["scale"] is None else d["scale"]
    return scale * acc


def _stochastic(gm_mod, d: Mapping, *, dt_s: float, n_steps: int, rng: np.random.Generator):
    keys = ("S0_m2_s3", "omega_g_rad_s", "zeta_g") + (("omega_f_rad_s", "zeta_f")
                                                      if d["record"] == "clough_penzien" else ())
    kwargs = {k: d[k] for k in keys if d[k] is not None}
    if d["envelope"] == "amin_ang":
        kwargs["envelope"] = gm_mod.amin_ang_envelope
    duration = d["duration_s"] if d["duration_s"] is not None else n_steps * dt_s - d["start_s"]
    fn = getattr(gm_mod, d["record"])
    return fn(duration_s=duration, dt_s=dt_s, seed=int(rng.integers(0, 2 ** 63 - 1)), **kwargs)


def disturbance_signals(entries, *, dt_s: float, n_steps: int, seed: int,
                        base_dir: Path | None = None) -> np.ndarray:
    """(n_steps, len(entries)) ``w_k`` of ``(config index, entry)`` pairs, in the given order.

    Before ``start_s`` every signal is 0; a ground-motion record shorter than the run
    is followed by zeros.
    """
    w = np.zeros((n_steps, len(entries)))
    t = np.arange(n_steps) * dt_s
    for col, (i, d) in enumerate(entries):
        rng = np.random.default_rng([seed, 1 + i])
        k0 = min(n_steps, int(round(d["start_s"] / dt_s)))
        tau = t[k0:] - k0 * dt_s
        kind = d["type"]
        if kind == "ground_motion":
            acc = ground_acceleration(d, dt_s=dt_s, n_steps=n_steps, rng=rng, base_dir=base_dir,
                                      path=index("disturbance", i))
            n = min(acc.size, n_steps - k0)
            w[k0:k0 + n, col] = acc[:n]
        elif kind == "step":
            w[k0:, col] = d["amplitude_n"]
        elif kind == "impulse":
            width = 1 if d["width_s"] is None else max(1, int(round(d["width_s"] / dt_s)))
            w[k0:k0 + width, col] = d["amplitude_n"]
        elif kind == "harmonic":
            w[k0:, col] = d["amplitude_n"] * np.sin(2.0 * np.pi * d["frequency_hz"] * tau + d["phase_rad"])
        elif kind == "noise":
            w[k0:, col] = d["std_n"] * rng.standard_normal(n_steps - k0)
    return w


def build(cfg: Mapping, *, source_path=None) -> Scenario:
    """Build a :class:`Scenario` from a config dict (validated again here, idempotently)."""
    from . import discretize, modal, statespace

    base_dir = Path(source_path).resolve().parent if source_path is not None else None
    cfg = validate_config(cfg, base_dir=base_dir)
    sim = cfg["simulation"]
    dt_s = 1.0 / sim["rate_hz"]
    n_steps = int(round(sim["duration_s"] * sim["rate_hz"]))
    seed = sim["seed"]
    lagrangian = None
    if cfg["structure"]["type"] == "lagrangian":
        lagrangian = lagrangian_system(cfg)
        structure, actuators, forces = lagrangian.structure, lagrangian.actuators, lagrangian.disturbances
        sensors = _sensors(structure, cfg)
        ground = []
        ordered = [(i, d) for i, d in enumerate(cfg["disturbance"])]
        lagrangian = lagrangian.with_sensors(sensors)
    else:
        structure = apply_damping(build_structure(cfg["structure"]), cfg["damping"])
        actuators, sensors = _actuators(structure, cfg), _sensors(structure, cfg)
        ground, forces, ordered = _disturbance_inputs(structure, cfg["disturbance"])
    with _field("model"):
        if cfg["model"]["coordinates"] == "modal":
            basis = modal.modal_analysis(structure, n_modes=cfg["model"]["n_modes"])
            ss = statespace.modal_state_space(structure, basis, actuators, sensors, ground=ground,
                                              disturbances=forces)
        else:
            ss = statespace.physical_state_space(structure, actuators, sensors, ground=ground,
                                                 disturbances=forces)
        dss = discretize.discretize_zoh(ss, dt_s)
    w = disturbance_signals(ordered, dt_s=dt_s, n_steps=n_steps, seed=seed, base_dir=base_dir)
    std = np.array([s["noise_std"] for s in cfg["sensors"]], dtype=float)
    v = np.random.default_rng(seed).standard_normal((n_steps, std.size)) * std
    if lagrangian is None:
        sat = np.array([np.inf if a["limit_n"] is None else a["limit_n"] for a in cfg["actuators"]], dtype=float)
        x_init = _initial_state(sim, structure.n_dof, None)
    else:
        # the model's own disturbances (columns first, zero signal) precede the config's forces
        w = np.hstack((np.zeros((n_steps, len(lagrangian.model_disturbances))), w))
        limits = cfg["structure"]["input_limits_n"]
        sat = np.array([limits.get(a.name, np.inf) for a in actuators], dtype=float)
        x_init = _initial_state(sim, structure.n_dof, lagrangian.q0)
    for arr in (w, v, std, sat) + (() if x_init is None else (x_init,)):
        arr.setflags(write=False)
    return Scenario(
        name=cfg["name"], config=cfg, config_sha256=config_sha256(cfg), structure=structure,
        actuators=actuators, sensors=sensors, continuous=ss, discrete=dss, dt_s=dt_s, n_steps=n_steps,
        disturbance=w, sensor_noise=v, sensor_noise_std=std, saturation_n=sat, seed=seed,
        controller_config=dict(cfg["controller"]), estimator_config=dict(cfg["estimator"]),
        source_path=None if source_path is None else str(source_path),
        lagrangian=lagrangian, initial_state=x_init,
    )


def _initial_state(sim: Mapping, n: int, q0) -> np.ndarray | None:
    """``[q_init - q0; qdot_init]`` from ``simulation.initial_q`` / ``initial_qdot`` (None if neither)."""
    q, qd = sim.get("initial_q"), sim.get("initial_qdot")
    if q is None and qd is None:
        return None
    q = np.zeros(n) if q is None else np.asarray(q, dtype=float) - (0.0 if q0 is None else q0)
    qd = np.zeros(n) if qd is None else np.asarray(qd, dtype=float)
    return np.concatenate((q, qd))


class _InitialStatePlant(DiscretePlant):
    """A DiscretePlant whose ``reset()`` without ``x0`` returns to the configured initial state."""

    def __init__(self, model, *, x0) -> None:
        self._initial = np.array(x0, dtype=np.float64)
        super().__init__(model, x0=self._initial)

    def reset(self, x0=None) -> None:
        super().reset(self._initial if x0 is None else x0)


# --------------------------------------------------------------------------- lagrangian structures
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
        import dataclasses

        coords = self.model.coordinates
        names, y0 = [], []
        for sen in sensors:
            j = int(np.argmax(np.abs(sen.output)))
            names.append(coords[j] if sen.kind == "displacement" else f"{coords[j]}_dot")
            y0.append(float(sen.output @ self.q0) if sen.kind == "displacement" else 0.0)
        return dataclasses.replace(self, outputs=tuple(names), y0=_readonly_array(y0))


def _readonly_array(values) -> np.ndarray:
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
    import dataclasses
    from types import MappingProxyType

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
    from . import io
    from .config import lagrangian_model_keys
    from .lagrange import derive_equations, find_equilibria, lagrangian_from_dict, linearize

    with _field("structure"):
        base = lagrangian_from_dict(lagrangian_model_keys(s), field_prefix="structure.")
        model = _with_forces(base, entries)
        eom = derive_equations(model)
        dyn = eom.numeric()
    n, m, nw = model.n_dof, len(model.inputs), len(model.disturbances)
    about = s["linearize_about"]
    u0 = np.zeros(m) if about["u"] is None else np.asarray(about["u"], dtype=float)
    w0 = np.zeros(nw)
    with _field("structure.linearize_about"):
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
        disturbances=dists, model_disturbances=base.disturbances, q0=_readonly_array(q0),
        u0=_readonly_array(u0), w0=_readonly_array(w0), x_eq=_readonly_array(np.concatenate((q0, np.zeros(n)))))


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


# --------------------------------------------------------------------------- design inputs
#: largest verification model built by default (modes of the full structure)
MAX_VERIFY_MODES = 50


def _mode_list(value, field: str, n: int) -> list[int]:
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(field, f"expected a non-empty list of 1-based mode numbers, got {value!r}")
    out = []
    for i, mode in enumerate(value):
        if isinstance(mode, bool) or not isinstance(mode, int) or not 1 <= mode <= n:
            raise ConfigError(index(field, i), f"{mode!r} is outside 1..{n}")
        out.append(mode - 1)
    if len(set(out)) != len(out):
        raise ConfigError(field, f"expected distinct mode numbers, got {value!r}")
    return out


def _count(value, field: str, n: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= n:
        raise ConfigError(field, f"{value!r} is outside 1..{n}")
    return value


def design_arguments(scenario: Scenario, **overrides) -> tuple[object, dict]:
    """``(plant, kwargs)`` for ``control.design.design_from_model(plant, **kwargs)``.

    ``plant`` is the modal verification model (``controller.verify_modes`` modes; default:
    the scenario's retained modes for modal models, else all DOFs up to
    ``MAX_VERIFY_MODES``). Config keys map to keyword arguments: ``modes`` (1-based) or
    ``n_modes`` (the lowest ones; default all verification modes) -> ``controlled_modes``;
    ``estimator.method`` -> ``estimator``; ``measurement_noise`` defaults to
    ``diag(noise_std^2 dt_s)`` (so that the sampled variance is ``noise_std^2``; channels
    with zero noise get ``1e-6`` of the largest); ``input_limits`` are the finite
    ``actuators[i].limit_n``; everything else passes through unchanged. ``overrides``
    replace keyword arguments (before the noise normalization).

    Raises
    ------
    ConfigError
        ``controller.method: none`` or out-of-range mode numbers.
    """
    from . import modal, statespace

    ctrl, est = dict(scenario.controller_config), dict(scenario.estimator_config)
    if ctrl["method"] == "none":
        raise ConfigError("controller.method", "'none' has no design; choose one of lqr, imsc, "
                                               "pole_placement, output_feedback")
    model = scenario.structure
    if "verify_modes" in ctrl:
        n_verify = _count(ctrl.pop("verify_modes"), "controller.verify_modes", model.n_dof)
    elif scenario.continuous.coordinates == "modal":
        n_verify = scenario.continuous.n_states // 2
    else:
        n_verify = min(model.n_dof, MAX_VERIFY_MODES)
    with _field("controller"):
        basis = modal.modal_analysis(model, n_modes=n_verify)
        plant = statespace.modal_state_space(model, basis, scenario.actuators, scenario.sensors)
    if "modes" in ctrl:
        if "n_modes" in ctrl:
            raise ConfigError("controller.n_modes", "give at most one of modes, n_modes")
        controlled = _mode_list(ctrl.pop("modes"), "controller.modes", n_verify)
    else:
        controlled = list(range(_count(ctrl.pop("n_modes", n_verify), "controller.n_modes", n_verify)))
    std = np.asarray(scenario.sensor_noise_std, dtype=float)
    floor = 1e-6 * (float(std.max()) if std.size and std.max() > 0 else 1.0)
    kwargs = {
        "controlled_modes": controlled,
        "dt_s": scenario.dt_s,
        "method": ctrl.pop("method"),
        "estimator": est.pop("method"),
        "measurement_noise": np.diag(np.maximum(std, floor) ** 2 * scenario.dt_s) if std.size else 1.0,
        "config_sha256": scenario.config_sha256,
        "description": scenario.name,
    }
    sat = np.asarray(scenario.saturation_n, dtype=float)
    if sat.size and np.all(np.isfinite(sat)):
        kwargs["input_limits"] = sat.copy()
    kwargs.update(ctrl)
    kwargs.update(est)
    kwargs.update(overrides)
    _normalize_noise(kwargs)
    return plant, kwargs


def _normalize_noise(kwargs: dict) -> None:
    """Scale ``process_noise`` and ``measurement_noise`` jointly so that ``max|Rv| = 1``.

    The steady-state Kalman gain is invariant under ``(Qw, Rv) -> (a Qw, a Rv)``
    (``P -> a P``); the scaling keeps physically small intensities (e.g. ``1e-11 m^2 s``)
    clear of the absolute definiteness tolerance of the Riccati checks.
    """
    try:
        rv = np.asarray(kwargs["measurement_noise"], dtype=float)
        qw = np.asarray(kwargs.get("process_noise", 1.0), dtype=float)
    except (TypeError, ValueError):
        return  # let design_from_model report the malformed value
    top = float(np.max(np.abs(rv))) if rv.size else 0.0
    if not np.isfinite(top) or top <= 0.0:
        return
    kwargs["measurement_noise"] = rv / top
    kwargs["process_noise"] = qw / top
