"""The design artifact: everything the runtime needs, with its diagnostics.

:func:`design_from_model` designs the controller(s) and estimator on the reduced modal
model of the controlled modes of a modal :class:`~structctl_ros.core.statespace.StateSpaceModel`
and verifies the closed loop (controller + estimator) on the full modal model it is
given (all of its modes: pass as many modes as the verification should include).
:func:`save_design` / :func:`load_design` store it as human-readable JSON; floats are
written with ``repr`` precision so a round trip is exact.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ... import __version__
from ..discretize import zoh_matrices
from ..errors import ConfigError, DesignError
from .kalman import discrete_kalman, kalman_bucy
from .lqr import modal_lqr
from .modal_control import imsc
from .output_feedback import output_feedback
from .pole_placement import place
from .results import pole_frequency_damping
from .spillover import controlled_indices, sampled_spillover_analysis, spillover_analysis
from . import _checks as chk

__all__ = ["Design", "design_from_model", "save_design", "load_design", "FORMAT", "FORMAT_VERSION"]

FORMAT = "structctl_ros.design"
FORMAT_VERSION = 1
METHODS = ("lqr", "imsc", "output_feedback", "pole_placement")
ESTIMATORS = ("kalman_bucy", "discrete_kalman", "none")
_EST_KEYS = {"kalman_bucy": ("A", "B", "C", "D", "L", "P"),
             "discrete_kalman": ("Ad", "Bd", "C", "D", "K", "P"), "none": ()}


@dataclass(frozen=True, eq=False)
class Design:
    """A complete, verified control design.

    Attributes
    ----------
    method : {"lqr", "imsc", "output_feedback", "pole_placement"}, the primary law
    gains : dict law name -> (m, ns_design) state gain or (m, p) output gain
    law_signals : dict law name -> "state" | "output"
    default_law : str, key of ``gains``
    estimator_kind : {"kalman_bucy", "discrete_kalman", "none"}
    estimator : dict of matrices; kalman_bucy: A, B, C, D, L, P (continuous reduced model);
        discrete_kalman: Ad, Bd, C, D, K (current-estimator gain), P (a-priori covariance)
    modes : (r,) int, controlled modes (indices into the model's modal basis)
    design_to_model : (ns_model, ns_design) ``x_model ~ T x_design``
    model_coordinates : "modal" (the model state ``[eta; eta']`` of all its N modes)
    process_noise : (ns_design, ns_design) ``G Qw G^T``; measurement_noise : (p, p) ``Rv``
    dt_s : float, sample time of the runtime
    closed_loop_poles : (k,) complex, full model + controller + estimator (s-plane; for the
        discrete estimator ``log(z) / dt_s`` of the sampled loop)
    residuals : dict name -> float (relative Riccati residuals, force residual...)
    stability : "stable" | "unstable"
    spillover : dict name -> float (control, observation, least_stable_real)
    input_names, output_names, state_names : tuple of str (state names of the design state)
    input_limits : (m,) or None, symmetric actuator limits for the runtime saturation
    metadata : dict str -> str (created_utc, version, description, verification, ...)
    config_sha256 : str, hash of the configuration this design was made from ("" if none)
    """

    method: str
    gains: Mapping[str, np.ndarray]
    law_signals: Mapping[str, str]
    default_law: str
    estimator_kind: str
    estimator: Mapping[str, np.ndarray]
    modes: np.ndarray
    design_to_model: np.ndarray
    model_coordinates: str
    process_noise: np.ndarray
    measurement_noise: np.ndarray
    dt_s: float
    closed_loop_poles: np.ndarray
    residuals: Mapping[str, float]
    stability: str
    spillover: Mapping[str, float]
    input_names: tuple = ()
    output_names: tuple = ()
    state_names: tuple = ()
    input_limits: np.ndarray | None = None
    metadata: Mapping[str, str] = None
    config_sha256: str = ""

    @property
    def n_design_states(self) -> int:
        return int(self.design_to_model.shape[1])

    @property
    def closed_loop_frequencies_rad_s(self) -> np.ndarray:
        return pole_frequency_damping(self.closed_loop_poles)[0]

    @property
    def closed_loop_damping_ratios(self) -> np.ndarray:
        return pole_frequency_damping(self.closed_loop_poles)[1]


# --------------------------------------------------------------------------- design

def _modal_noise(r: int, Qw) -> tuple[np.ndarray, np.ndarray]:
    G = np.vstack([np.zeros((r, r)), np.eye(r)])
    return G, chk.weight("process_noise", Qw, r)


def design_from_model(plant, *, controlled_modes: Sequence[int], dt_s: float, method: str = "lqr",
                      extra_laws: Sequence[str] = (), state_weight=None, control_weight=1.0,
                      poles=None, output_gain=None, estimator: str = "kalman_bucy",
                      process_noise=1.0, measurement_noise=1.0, input_limits=None,
                      allow_unstable: bool = False, stability_tol: float = 0.0,
                      config_sha256: str = "", description: str = "") -> Design:
    """Design on the controlled modes of a modal state-space model and verify on all of it.

    Parameters
    ----------
    plant : StateSpaceModel with ``coordinates == "modal"``: A (2N, 2N), B (2N, m),
        C (p, 2N), D (p, m), state ``[eta; eta']``; the verification model (all N modes)
    controlled_modes : r mode indices (0-based) the controller and estimator model
    dt_s : runtime sample time (s)
    method : primary law, one of "lqr", "imsc", "output_feedback", "pole_placement"
    extra_laws : further laws to compute for run-time switching (same names)
    state_weight : (2r, 2r) PSD weight on the scaled state ``[omega eta_c; eta_c']`` (lqr;
        default identity = twice the modal energy)
    control_weight : R (m, m) for lqr; scalar / (r,) modal weights for imsc
    poles : (2r,) requested closed-loop poles (pole_placement)
    output_gain : (m, p) G for ``u = -G y`` (output_feedback; PSD required when square)
    estimator : "kalman_bucy", "discrete_kalman" or "none" (output feedback only)
    process_noise : Qw, scalar / (r,) / (r, r) intensity of white modal forces on the
        controlled modes (``G = [0; I_r]``)
    measurement_noise : Rv (p, p) continuous intensity (``Rd = Rv / dt_s`` when discrete)
    input_limits : (m,) or scalar, symmetric actuator limits, optional
    allow_unstable : return an "unstable" design instead of raising DesignError
    stability_tol : full closed loop must satisfy ``Re(lambda) < -stability_tol``
    config_sha256, description : provenance

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        Invalid arguments, a failed sub-design, or an unstable full closed loop (unless
        ``allow_unstable``); the message lists the offending eigenvalues.
    """
    if getattr(plant, "coordinates", None) != "modal":
        raise DesignError(f"plant.coordinates: expected 'modal' (use modal_state_space), got "
                          f"{getattr(plant, 'coordinates', None)!r}")
    laws = list(dict.fromkeys([method, *extra_laws]))
    for name in laws:
        if name not in METHODS:
            raise DesignError(f"method: expected one of {METHODS}, got {name!r}")
    if estimator not in ESTIMATORS:
        raise DesignError(f"estimator: expected one of {ESTIMATORS}, got {estimator!r}")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise DesignError(f"dt_s: expected a positive sample time, got {dt_s!r}")
    A, B, C, D = plant.A, plant.B, plant.C, plant.D
    N = A.shape[0] // 2
    m, p = B.shape[1], C.shape[0]
    idx_c, _, _ = controlled_indices(N, controlled_modes)
    modes = np.asarray(controlled_modes, dtype=int).ravel()
    r = modes.size
    Ac, Bc, Cc = A[np.ix_(idx_c, idx_c)], B[idx_c], C[:, idx_c]
    omega = np.sqrt(np.maximum(-np.diag(A[N:, :N]), 0.0))
    modal_damp = -A[N:, N:]
    residuals: dict[str, float] = {}
    gains: dict[str, np.ndarray] = {}
    signals: dict[str, str] = {}
    for name in laws:
        if name == "lqr":
            res = modal_lqr(omega, B[N:], control_weight, modes=modes, damping_ratios=modal_damp,
                            Q=state_weight)
            gains[name], residuals["lqr_care"] = res.K_modal, res.reduced.residual
        elif name == "imsc":
            zeta = np.diag(modal_damp) / np.where(omega > 0, 2 * omega, 1.0)
            res = imsc(omega, B[N:], control_weight, modes=modes, damping_ratios=zeta)
            gains[name], residuals["imsc_force"] = res.actuator_gain, res.force_residual
        elif name == "pole_placement":
            if poles is None:
                raise DesignError(f"poles: expected {2 * r} requested poles for pole_placement, got None")
            res = place(Ac, Bc, poles)
            gains[name], residuals["pole_error"] = res.K, res.relative_error
        else:
            if output_gain is None:
                raise DesignError(f"output_gain: expected an ({m}, {p}) gain for output_feedback, got None")
            gains[name] = output_feedback(A, B, C, output_gain, D=D).G
        signals[name] = "output" if name == "output_feedback" else "state"

    Gn, Qw = _modal_noise(r, process_noise)
    Rv = chk.weight("measurement_noise", measurement_noise, p)
    GQG = Gn @ Qw @ Gn.T
    est: dict[str, np.ndarray] = {}
    if estimator == "kalman_bucy":
        kb = kalman_bucy(Ac, Cc, Qw, Rv, G=Gn)
        est = {"A": Ac, "B": Bc, "C": Cc, "D": np.array(D), "L": kb.L, "P": kb.P}
        residuals["filter_care"] = kb.residual
    elif estimator == "discrete_kalman":
        dk = discrete_kalman(Ac, Bc, Cc, Qw, Rv, dt_s, D=D, G=Gn)
        est = {"Ad": dk.Ad, "Bd": dk.Bd, "C": Cc, "D": np.array(D), "K": dk.K, "P": dk.P_prior}
        residuals["filter_dare"] = dk.residual
    elif method != "output_feedback":
        raise DesignError(f"estimator: expected 'kalman_bucy' or 'discrete_kalman' for the "
                          f"state-feedback method {method!r}, got 'none'")

    # ---- full-model verification of the primary law with its estimator
    if method == "output_feedback":
        of = output_feedback(A, B, C, gains[method], D=D)
        poles_s = of.closed_loop_poles
        bad = poles_s[poles_s.real >= -stability_tol]
        spill = {"control": 0.0, "observation": 0.0, "least_stable_real": float(np.max(poles_s.real))}
        verification = f"output feedback on the full {N}-mode model"
    elif estimator == "kalman_bucy":
        sp = spillover_analysis(A, B, C, gains[method], est["L"], modes, stability_tol=stability_tol)
        poles_s, bad = sp.closed_loop_poles, sp.unstable_poles
        spill = {"control": sp.control_spillover, "observation": sp.observation_spillover,
                 "least_stable_real": sp.least_stable_pole.real}
        verification = f"continuous controller + Kalman-Bucy observer on the full {N}-mode model"
    else:
        Ad, Bd = zoh_matrices(A, B, dt_s)
        sp = sampled_spillover_analysis(Ad, Bd, C, gains[method], est["K"], modes,
                                        stability_tol=1.0 - math.exp(-stability_tol * dt_s))
        poles_s = np.log(sp.closed_loop_poles.astype(complex)) / dt_s
        bad = np.log(sp.unstable_poles.astype(complex)) / dt_s
        spill = {"control": sp.control_spillover, "observation": sp.observation_spillover,
                 "least_stable_real": float(np.max(poles_s.real))}
        verification = f"sampled controller + discrete Kalman filter on the full {N}-mode model (log z / dt)"
    stability = "stable" if bad.size == 0 else "unstable"
    if bad.size and not allow_unstable:
        raise DesignError(
            f"full-model closed loop ({verification}): expected asymptotically stable, got "
            f"{bad.size} pole(s) with Re >= {-stability_tol:g}: {chk.format_eigs(bad)}")

    T = np.zeros((2 * N, 2 * r))
    T[idx_c, np.arange(2 * r)] = 1.0
    names = tuple(plant.state_names[i] for i in idx_c)
    return Design(
        method=method, gains=gains, law_signals=signals, default_law=method,
        estimator_kind=estimator, estimator=est, modes=modes, design_to_model=T,
        model_coordinates="modal", process_noise=GQG, measurement_noise=Rv, dt_s=float(dt_s),
        closed_loop_poles=np.asarray(poles_s, dtype=complex), residuals=residuals,
        stability=stability, spillover=spill, input_names=tuple(plant.input_names),
        output_names=tuple(plant.output_names), state_names=names,
        input_limits=None if input_limits is None else np.broadcast_to(
            np.asarray(input_limits, dtype=float), (m,)).copy(),
        metadata={"created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                  "version": __version__, "description": description,
                  "verification": verification, "full_model_modes": str(N)},
        config_sha256=config_sha256)


# --------------------------------------------------------------------------- JSON

def _lst(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def _nan_to_none(values) -> list:
    return [None if not math.isfinite(v) else v for v in np.asarray(values, dtype=float).tolist()]


def _to_json(d: Design) -> dict:
    wn, zeta = pole_frequency_damping(d.closed_loop_poles)
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "method": d.method, "default_law": d.default_law,
        "laws": {k: {"signal": d.law_signals[k], "gain": _lst(g)} for k, g in d.gains.items()},
        "estimator": {"kind": d.estimator_kind, "matrices": {k: _lst(v) for k, v in d.estimator.items()}},
        "reduction": {"modes": [int(i) for i in d.modes], "model_coordinates": d.model_coordinates,
                      "design_to_model": _lst(d.design_to_model)},
        "noise": {"process": _lst(d.process_noise), "measurement": _lst(d.measurement_noise)},
        "dt_s": float(d.dt_s),
        "closed_loop": {"stability": d.stability,
                        "poles_real": _lst(d.closed_loop_poles.real),
                        "poles_imag": _lst(d.closed_loop_poles.imag),
                        "frequencies_rad_s": _nan_to_none(wn), "damping_ratios": _nan_to_none(zeta)},
        "residuals": {k: float(v) for k, v in d.residuals.items()},
        "spillover": {k: float(v) for k, v in d.spillover.items()},
        "names": {"inputs": list(d.input_names), "outputs": list(d.output_names),
                  "states": list(d.state_names)},
        "input_limits": None if d.input_limits is None else _lst(d.input_limits),
        "metadata": dict(d.metadata or {}),
        "config_sha256": d.config_sha256,
    }


def save_design(design: Design, path) -> Path:
    """Write ``design`` as indented JSON to ``path`` (atomic replace). Returns the path."""
    path = Path(path)
    text = json.dumps(_to_json(design), indent=1, allow_nan=False)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


class _Reader:
    """Typed access to the parsed JSON with ConfigError(source="design") naming the field."""

    def __init__(self, data) -> None:
        self.data = data

    @staticmethod
    def fail(field: str, problem: str):
        raise ConfigError(field, problem, source="design")

    def get(self, field: str, kind=None):
        node = self.data
        for part in field.split("."):
            if not isinstance(node, dict) or part not in node:
                self.fail(field, "expected this field, got nothing (missing)")
            node = node[part]
        if kind is not None and not isinstance(node, kind) or isinstance(node, bool) and kind is not bool:
            self.fail(field, f"expected {getattr(kind, '__name__', kind)}, got {type(node).__name__}")
        return node

    def matrix(self, field: str, node=None, *, rows=None, cols=None) -> np.ndarray:
        node = self.get(field) if node is None else node
        try:
            arr = np.array(node, dtype=float)
        except (TypeError, ValueError):
            self.fail(field, "expected a matrix (list of lists of numbers), got non-numeric entries")
        if arr.ndim != 2 and not (arr.ndim == 1 and arr.size == 0):
            self.fail(field, f"expected a matrix (list of lists), got {arr.ndim} dimension(s)")
        arr = arr.reshape(len(node), -1) if arr.ndim == 1 else arr
        if not np.all(np.isfinite(arr)):
            self.fail(field, "expected finite numbers, got non-finite entries")
        if rows is not None and arr.shape[0] != rows or cols is not None and arr.shape[1] != cols:
            self.fail(field, f"expected shape ({rows}, {cols}), got {arr.shape}")
        return arr

    def vector(self, field: str, *, n=None) -> np.ndarray:
        node = self.get(field, list)
        try:
            arr = np.array(node, dtype=float)
        except (TypeError, ValueError):
            self.fail(field, "expected a list of numbers, got non-numeric entries")
        if arr.ndim != 1 or (n is not None and arr.size != n) or not np.all(np.isfinite(arr)):
            self.fail(field, f"expected a list of {n if n is not None else 'k'} finite numbers, got {arr.shape}")
        return arr

    def choice(self, field: str, allowed) -> str:
        value = self.get(field, str)
        if value not in allowed:
            self.fail(field, f"expected one of {tuple(allowed)}, got {value!r}")
        return value


def load_design(path) -> Design:
    """Read and validate a design written by :func:`save_design`.

    Raises
    ------
    ConfigError
        ``source="design"``, naming the offending field, e.g.
        ``design 'laws.lqr.gain': expected shape (1, 4), got (1, 3)``.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigError("<file>", f"expected valid JSON, got a parse error at line {exc.lineno}: "
                          f"{exc.msg}", source="design") from exc
    except OSError as exc:
        raise ConfigError("<file>", f"expected a readable file {str(path)!r}, got {exc}", source="design") from exc
    rd = _Reader(data)
    if not isinstance(data, dict):
        rd.fail("<root>", f"expected a JSON object, got {type(data).__name__}")
    if rd.get("format", str) != FORMAT:
        rd.fail("format", f"expected {FORMAT!r}, got {data['format']!r}")
    if rd.get("format_version", int) != FORMAT_VERSION:
        rd.fail("format_version", f"expected {FORMAT_VERSION}, got {data['format_version']!r}")
    method = rd.choice("method", METHODS)
    modes = rd.get("reduction.modes", list)
    if not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in modes):
        rd.fail("reduction.modes", f"expected non-negative integers, got {modes!r}")
    T = rd.matrix("reduction.design_to_model")
    nsd = T.shape[1]
    if nsd != 2 * len(modes):
        rd.fail("reduction.design_to_model", f"expected {2 * len(modes)} columns (2 per mode), got {nsd}")
    coords = rd.choice("reduction.model_coordinates", ("modal", "physical"))
    names = {k: rd.get(f"names.{k}", list) for k in ("inputs", "outputs", "states")}
    for k, v in names.items():
        if not all(isinstance(s, str) for s in v):
            rd.fail(f"names.{k}", "expected a list of strings")
    m, p = len(names["inputs"]), len(names["outputs"])
    if len(names["states"]) != nsd:
        rd.fail("names.states", f"expected {nsd} names, got {len(names['states'])}")
    laws = rd.get("laws", dict)
    if not laws:
        rd.fail("laws", "expected at least one law, got none")
    gains, signals = {}, {}
    for name in laws:
        sig = rd.choice(f"laws.{name}.signal", ("state", "output"))
        gains[name] = rd.matrix(f"laws.{name}.gain", rows=m, cols=nsd if sig == "state" else p)
        signals[name] = sig
    default = rd.get("default_law", str)
    if default not in gains:
        rd.fail("default_law", f"expected one of {sorted(gains)}, got {default!r}")
    kind = rd.choice("estimator.kind", ESTIMATORS)
    mats = rd.get("estimator.matrices", dict)
    shapes = {"A": (nsd, nsd), "B": (nsd, m), "Ad": (nsd, nsd), "Bd": (nsd, m), "C": (p, nsd),
              "D": (p, m), "L": (nsd, p), "K": (nsd, p), "P": (nsd, nsd)}
    est = {}
    for key in _EST_KEYS[kind]:
        r_, c_ = shapes[key]
        est[key] = rd.matrix(f"estimator.matrices.{key}", rows=r_, cols=c_)
    extra = set(mats) - set(_EST_KEYS[kind])
    if extra:
        rd.fail("estimator.matrices", f"expected keys {_EST_KEYS[kind]} for {kind!r}, got extra {sorted(extra)}")
    dt = rd.get("dt_s", (int, float))
    if not (math.isfinite(dt) and dt > 0):
        rd.fail("dt_s", f"expected a positive sample time, got {dt!r}")
    pr = rd.vector("closed_loop.poles_real")
    pi = rd.vector("closed_loop.poles_imag", n=pr.size)
    stability = rd.choice("closed_loop.stability", ("stable", "unstable"))
    res = {k: float(v) for k, v in rd.get("residuals", dict).items()
           if isinstance(v, (int, float)) or rd.fail(f"residuals.{k}", "expected a number")}
    spill = {k: float(v) for k, v in rd.get("spillover", dict).items()
             if isinstance(v, (int, float)) or rd.fail(f"spillover.{k}", "expected a number")}
    limits = data.get("input_limits")
    if limits is not None:
        limits = rd.vector("input_limits", n=m)
        if np.any(limits <= 0):
            rd.fail("input_limits", f"expected positive limits, got {limits.tolist()}")
    meta = rd.get("metadata", dict)
    sha = rd.get("config_sha256", str)
    if sha and (len(sha) != 64 or any(ch not in "0123456789abcdef" for ch in sha)):
        rd.fail("config_sha256", f"expected 64 lowercase hex digits or '', got {sha!r}")
    return Design(
        method=method, gains=gains, law_signals=signals, default_law=default, estimator_kind=kind,
        estimator=est, modes=np.array(modes, dtype=int), design_to_model=T, model_coordinates=coords,
        process_noise=rd.matrix("noise.process", rows=nsd, cols=nsd),
        measurement_noise=rd.matrix("noise.measurement", rows=p, cols=p), dt_s=float(dt),
        closed_loop_poles=pr + 1j * pi, residuals=res, stability=stability, spillover=spill,
        input_names=tuple(names["inputs"]), output_names=tuple(names["outputs"]),
        state_names=tuple(names["states"]), input_limits=limits,
        metadata={str(k): str(v) for k, v in meta.items()}, config_sha256=sha)
