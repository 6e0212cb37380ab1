"""Evaluation criteria of the ASCE seismic benchmark problems (Ohtori et al. 2004 ordering).

Ohtori, Christenson, Spencer & Dyke (2004), "Benchmark control problems for seismically
excited nonlinear buildings", J. Eng. Mech. 130(4) -- the successor of Spencer, Dyke &
Deoskar (1998). Every response criterion is the controlled response divided by the same
measure of the *uncontrolled* response to the same record, so an uncontrolled run scores
exactly 1. With ``d_i`` the drift of story ``i`` (height ``h_i``), ``x_i`` / ``xdot_i`` the
floor displacement / velocity relative to the ground, ``a_i`` the absolute floor acceleration,
``F_b = sum_i m_i a_i`` the base shear, ``W = g sum_i m_i`` the seismic weight and
``||s|| = sqrt(1/t_f int_0^t_f s^2 dt)`` (trapezoidal rule)::

    J1  peak interstory drift    max_{t,i} |d_i|/h_i           / same, uncontrolled
    J2  peak floor acceleration  max_{t,i} |a_i|               / same, uncontrolled
    J3  peak base shear          max_t |F_b|                   / same, uncontrolled
    J4  RMS interstory drift     max_i ||d_i||/h_i             / same, uncontrolled
    J5  RMS floor acceleration   max_i ||a_i||                 / same, uncontrolled
    J6  RMS base shear           ||F_b||                       / same, uncontrolled
    J11 peak control force       max_{t,l} |f_l| / W
    J12 peak device stroke       max_{t,l} |y_l| / max_{t,i} |x_i| (uncontrolled)
    J13 peak control power       max_t sum_l P_l / (xdot_max W), xdot_max = max_{t,i} |xdot_i| (uncontrolled)
    J14 total control power      (1/t_f) int sum_l P_l dt / (xdot_max W)
    J15 number of devices, J16 number of sensors

plus ``peak_floor_displacement`` ``max_{t,i} |x_i|`` normalized the same way (the J1 of
Spencer et al. 1998). ``P_l = |f_l ydot_l|`` (mechanical power of an actuator) unless the
device power is given explicitly (e.g. the electrical power of a semi-active device).
J7-J10 (ductility, dissipated energy, plastic connections) need a nonlinear structure and
J17 (controller order) the controller, so they are not computed here. Over a record set the
benchmark score is the worst case, :func:`worst_case`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from ..ground_motion import STANDARD_GRAVITY_M_S2
from ..model.structure import StructuralModel

__all__ = ["ResponseHistory", "Criteria", "CRITERIA_NAMES", "evaluate", "worst_case", "absolute_acceleration"]

#: result column names, in order (keys of :meth:`Criteria.as_dict`)
CRITERIA_NAMES = ("J1_peak_interstory_drift", "J2_peak_floor_acceleration", "J3_peak_base_shear",
                  "J4_rms_interstory_drift", "J5_rms_floor_acceleration", "J6_rms_base_shear",
                  "J11_peak_control_force", "J12_peak_device_stroke", "J13_peak_control_power",
                  "J14_total_control_power", "J15_n_devices", "J16_n_sensors", "peak_floor_displacement")

#: response criteria: raw measure of :func:`_measures` that each one normalizes
_RESPONSE = {"J1_peak_interstory_drift": "peak_drift_ratio", "J2_peak_floor_acceleration": "peak_acceleration_m_s2",
             "J3_peak_base_shear": "peak_base_shear_n", "J4_rms_interstory_drift": "rms_drift_ratio",
             "J5_rms_floor_acceleration": "rms_acceleration_m_s2", "J6_rms_base_shear": "rms_base_shear_n",
             "peak_floor_displacement": "peak_displacement_m"}
_DEVICE_KEYS = ("device_force_n", "device_stroke_m", "device_velocity_m_s", "device_power_w")


def _array(value, where: str, shape: tuple) -> np.ndarray:
    """Finite float array of ``shape`` (``None`` entries: any size); (N,) accepted for (N, 1)."""
    arr = np.array(value, dtype=np.float64)
    if arr.ndim == 1 and len(shape) == 2 and shape[1] in (None, 1):
        arr = arr[:, None]
    if arr.ndim != len(shape) or any(e is not None and e != s for e, s in zip(shape, arr.shape)):
        raise ConfigError(where, f"expected shape {shape} (None = any size), got {arr.shape}", source="argument")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(where, "expected finite values, found NaN or inf", source="argument")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ResponseHistory:
    """Sampled response of a building to one ground motion (controlled or not).

    Attributes
    ----------
    time_s : (N,) increasing sample times
    displacement_m : (N, n) floor displacements relative to the ground, floor 1 first
    absolute_acceleration_m_s2 : (N, n) absolute floor accelerations (:func:`absolute_acceleration`)
    story_heights_m : (n,) ``h_i``, story 1 joins the ground to floor 1
    floor_masses_kg : (n,) ``m_i``
    ground_acceleration_m_s2 : (N,) the excitation (kept with the response it produced)
    velocity_m_s : (N, n), optional
        Floor velocities relative to the ground (normalizers of J13/J14); central
        differences of ``displacement_m`` (``numpy.gradient``) if omitted.
    device_force_n, device_stroke_m, device_velocity_m_s, device_power_w : (N, p), optional
        Per-device force ``f_l``, stroke ``y_l``, stroke rate ``ydot_l`` and power ``P_l``
        (default ``|f_l ydot_l|``). All given ones must have the same ``p``.
    n_sensors : int
        Sensors the controller needs (J16).
    name : str
        Record / run label.
    """

    time_s: np.ndarray
    displacement_m: np.ndarray
    absolute_acceleration_m_s2: np.ndarray
    story_heights_m: np.ndarray
    floor_masses_kg: np.ndarray
    ground_acceleration_m_s2: np.ndarray
    velocity_m_s: np.ndarray | None = None
    device_force_n: np.ndarray | None = None
    device_stroke_m: np.ndarray | None = None
    device_velocity_m_s: np.ndarray | None = None
    device_power_w: np.ndarray | None = None
    n_sensors: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        t = _array(self.time_s, "response.time_s", (None,))
        if t.size < 2 or np.any(np.diff(t) <= 0):
            raise ConfigError("response.time_s", f"expected >= 2 strictly increasing times, got {t.size} values",
                              source="argument")
        n_t = t.size
        h = _array(self.story_heights_m, "response.story_heights_m", (None,))
        n = h.size
        m = _array(self.floor_masses_kg, "response.floor_masses_kg", (n,))
        for key, arr in (("story_heights_m", h), ("floor_masses_kg", m)):
            if np.any(arr <= 0):
                raise ConfigError(f"response.{key}", f"expected positive values, got {arr.tolist()}",
                                  source="argument")
        values = {"time_s": t, "story_heights_m": h, "floor_masses_kg": m}
        for key in ("displacement_m", "absolute_acceleration_m_s2", "velocity_m_s"):
            if key != "velocity_m_s" or self.velocity_m_s is not None:
                values[key] = _array(getattr(self, key), f"response.{key}", (n_t, n))
        values["ground_acceleration_m_s2"] = _array(self.ground_acceleration_m_s2,
                                                    "response.ground_acceleration_m_s2", (n_t,))
        width = None
        for key in _DEVICE_KEYS:
            if getattr(self, key) is not None:
                values[key] = _array(getattr(self, key), f"response.{key}", (n_t, width))
                width = values[key].shape[1]
        if isinstance(self.n_sensors, bool) or not isinstance(self.n_sensors, (int, np.integer)) \
                or self.n_sensors < 0:
            raise ConfigError("response.n_sensors", f"expected a non-negative integer, got {self.n_sensors!r}",
                              source="argument")
        for key, value in values.items():
            object.__setattr__(self, key, value)
        object.__setattr__(self, "n_sensors", int(self.n_sensors))

    @property
    def n_devices(self) -> int:
        """Number of devices ``p`` (width of the device arrays; 0 if none given)."""
        for key in _DEVICE_KEYS:
            if getattr(self, key) is not None:
                return int(getattr(self, key).shape[1])
        return 0

    @property
    def drift_m(self) -> np.ndarray:
        """(N, n) interstory drifts ``d_i = x_i - x_(i-1)``, ``x_0 = 0``."""
        return np.diff(self.displacement_m, axis=1, prepend=0.0)

    @property
    def base_shear_n(self) -> np.ndarray:
        """(N,) base shear ``F_b = sum_i m_i a_i``."""
        return self.absolute_acceleration_m_s2 @ self.floor_masses_kg

    @property
    def seismic_weight_n(self) -> float:
        """``W = g sum_i m_i``."""
        return float(STANDARD_GRAVITY_M_S2 * np.sum(self.floor_masses_kg))


def _rms(signal: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``sqrt(1/t_f int s^2 dt)`` along axis 0 (trapezoidal rule)."""
    return np.sqrt(np.trapezoid(signal ** 2, t, axis=0) / (t[-1] - t[0]))


def _measures(h: ResponseHistory) -> dict[str, float]:
    """Un-normalized measures of one history."""
    t = h.time_s
    drift_ratio = h.drift_m / h.story_heights_m
    base = h.base_shear_n
    vel = h.velocity_m_s if h.velocity_m_s is not None else np.gradient(h.displacement_m, t, axis=0)
    power = h.device_power_w
    if power is None and h.device_force_n is not None and h.device_velocity_m_s is not None:
        power = np.abs(h.device_force_n * h.device_velocity_m_s)
    total = np.sum(power, axis=1) if power is not None else np.zeros_like(t)

    def peak(arr):
        return float(np.max(np.abs(arr))) if arr is not None else 0.0

    return {"peak_drift_ratio": peak(drift_ratio), "peak_acceleration_m_s2": peak(h.absolute_acceleration_m_s2),
            "peak_base_shear_n": peak(base), "rms_drift_ratio": float(np.max(_rms(drift_ratio, t))),
            "rms_acceleration_m_s2": float(np.max(_rms(h.absolute_acceleration_m_s2, t))),
            "rms_base_shear_n": float(_rms(base, t)), "peak_displacement_m": peak(h.displacement_m),
            "peak_velocity_m_s": peak(vel), "peak_force_n": peak(h.device_force_n),
            "peak_stroke_m": peak(h.device_stroke_m), "peak_power_w": float(np.max(total)),
            "mean_power_w": float(np.trapezoid(total, t) / (t[-1] - t[0])),
            "seismic_weight_n": h.seismic_weight_n}


@dataclass(frozen=True, eq=False)
class Criteria:
    """Benchmark criteria of one controlled run (or the worst case over a record set).

    Attributes
    ----------
    j1_peak_interstory_drift ... j16_n_sensors, peak_floor_displacement
        See the module docstring; response criteria are 1 for the uncontrolled structure.
    record : str
        Record name, or the names joined by ``","`` for a worst case.
    raw : Mapping[str, float]
        Un-normalized measures of the controlled run (SI units in the key names).
    reference : Mapping[str, float]
        The same measures of the uncontrolled run (the normalizers).
    """

    j1_peak_interstory_drift: float
    j2_peak_floor_acceleration: float
    j3_peak_base_shear: float
    j4_rms_interstory_drift: float
    j5_rms_floor_acceleration: float
    j6_rms_base_shear: float
    j11_peak_control_force: float
    j12_peak_device_stroke: float
    j13_peak_control_power: float
    j14_total_control_power: float
    j15_n_devices: int
    j16_n_sensors: int
    peak_floor_displacement: float
    record: str = ""
    raw: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    reference: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))

    def as_dict(self) -> dict[str, float]:
        """Criteria as ``{CRITERIA_NAMES[k]: value}`` (ordered), e.g. for a results table."""
        return {name: getattr(self, f.name) for name, f in zip(CRITERIA_NAMES, fields(self))}


def _ratio(value: float, reference: float, what: str) -> float:
    if not reference > 0.0:
        raise ConfigError(f"uncontrolled.{what}", f"expected a positive normalizer, got {reference!r} "
                                                  "(uncontrolled response identically zero?)", source="argument")
    return value / reference


def evaluate(controlled: ResponseHistory, uncontrolled: ResponseHistory) -> Criteria:
    """Benchmark criteria of ``controlled`` normalized by ``uncontrolled`` (same record).

    Parameters
    ----------
    controlled, uncontrolled : ResponseHistory
        Same building (story heights and masses); the uncontrolled run needs no devices.

    Returns
    -------
    Criteria

    Raises
    ------
    ConfigError
        Different buildings, or a zero uncontrolled normalizer.
    """
    for key in ("story_heights_m", "floor_masses_kg"):
        a, b = getattr(controlled, key), getattr(uncontrolled, key)
        if a.shape != b.shape or not np.allclose(a, b, rtol=1e-12, atol=0.0):
            raise ConfigError(f"uncontrolled.{key}", f"expected the controlled building's {a.tolist()}, "
                                                     f"got {b.tolist()}", source="argument")
    raw, ref = _measures(controlled), _measures(uncontrolled)
    values = {name: _ratio(raw[key], ref[key], key) for name, key in _RESPONSE.items()}
    weight = raw["seismic_weight_n"]
    power_scale = _ratio(1.0, ref["peak_velocity_m_s"], "peak_velocity_m_s") / weight
    values.update({"J11_peak_control_force": raw["peak_force_n"] / weight,
                   "J12_peak_device_stroke": _ratio(raw["peak_stroke_m"], ref["peak_displacement_m"],
                                                    "peak_displacement_m"),
                   "J13_peak_control_power": raw["peak_power_w"] * power_scale,
                   "J14_total_control_power": raw["mean_power_w"] * power_scale,
                   "J15_n_devices": controlled.n_devices, "J16_n_sensors": controlled.n_sensors})
    return Criteria(*(values[name] for name in CRITERIA_NAMES), record=controlled.name or uncontrolled.name,
                    raw=MappingProxyType(raw), reference=MappingProxyType(ref))


def worst_case(results: Sequence[Criteria]) -> Criteria:
    """Benchmark score over a record set: the maximum of every criterion over ``results``.

    ``raw`` and ``reference`` are those of the record with the worst J1.
    """
    if len(results) == 0:
        raise ConfigError("results", "expected at least one Criteria, got none", source="argument")
    names = [f.name for f in fields(Criteria)][:len(CRITERIA_NAMES)]
    worst = {name: max(getattr(r, name) for r in results) for name in names}
    pivot = max(results, key=lambda r: r.j1_peak_interstory_drift)
    return Criteria(**worst, record=",".join(r.record for r in results), raw=pivot.raw, reference=pivot.reference)


def absolute_acceleration(model: StructuralModel, displacement_m, velocity_m_s, *,
                          control_force_n=None) -> np.ndarray:
    """Absolute floor accelerations of a model in coordinates relative to the ground.

    With ``M q'' + C q' + K q = -M r a_g + f`` and a rigid-body influence ``r``
    (``K r = 0``, ``C r = 0``, as for a shear building), the absolute acceleration is
    ``a_abs = q'' + r a_g = -M^-1 (C q' + K q - f)``: it needs no ground acceleration.

    Parameters
    ----------
    model : StructuralModel, n DOFs
    displacement_m, velocity_m_s : (N, n) or (n,) ``q``, ``q'`` relative to the ground
    control_force_n : same shape, optional
        Generalized control force ``f`` (for devices ``f = Gamma u``: pass ``u @ Gamma.T``).

    Returns
    -------
    ndarray, same shape as ``displacement_m`` (m/s^2)
    """
    mass, damping, stiffness = model.dense()
    q = np.asarray(displacement_m, dtype=np.float64)
    qd = np.asarray(velocity_m_s, dtype=np.float64)
    f = np.zeros_like(q) if control_force_n is None else np.asarray(control_force_n, dtype=np.float64)
    for name, arr in (("velocity_m_s", qd), ("control_force_n", f)):
        if arr.shape != q.shape or q.shape[-1] != model.n_dof:
            raise ConfigError(name, f"expected shape {q.shape} with {model.n_dof} DOFs last (like "
                                    f"displacement_m), got {arr.shape}", source="argument")
    rhs = f - qd @ damping.T - q @ stiffness.T
    return np.linalg.solve(mass, rhs.T).T if q.ndim == 2 else np.linalg.solve(mass, rhs)
