"""The design artifact: JSON save / load of a :class:`~structctl_ros.core.control.design.Design`,
and the check that a design belongs to a scenario.

:func:`save_design` / :func:`load_design` store a design as human-readable JSON; floats
are written with ``repr`` precision so a round trip is exact. The method and estimator
names and the matrices each estimator stores come from :mod:`.registry`.
:func:`check_compatible` is the one check that a design was made for a scenario (config
hash, sample time, channel names); ``structctl run`` calls it before any process starts,
the nodes (``nodes.common.load_design_param``) at configure.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from . import registry
from .design import Design
from .results import pole_frequency_damping

__all__ = ["FORMAT", "FORMAT_VERSION", "save_design", "load_design", "check_compatible"]

FORMAT = "structctl_ros.design"
FORMAT_VERSION = 1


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
        arr = arr.reshape(len(node), 0) if arr.ndim == 1 else arr   # [] or [[], ...]: no columns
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
    method = rd.choice("method", registry.law_names())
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
        sig = rd.choice(f"laws.{name}.signal", (registry.STATE, registry.OUTPUT))
        gains[name] = rd.matrix(f"laws.{name}.gain", rows=m, cols=nsd if sig == registry.STATE else p)
        signals[name] = sig
    default = rd.get("default_law", str)
    if default not in gains:
        rd.fail("default_law", f"expected one of {sorted(gains)}, got {default!r}")
    kind = rd.choice("estimator.kind", registry.estimator_names())
    keys = registry.estimator(kind).artifact_keys
    mats = rd.get("estimator.matrices", dict)
    shapes = {"A": (nsd, nsd), "B": (nsd, m), "Ad": (nsd, nsd), "Bd": (nsd, m), "C": (p, nsd),
              "D": (p, m), "L": (nsd, p), "K": (nsd, p), "P": (nsd, nsd)}
    est = {}
    for key in keys:
        r_, c_ = shapes[key]
        est[key] = rd.matrix(f"estimator.matrices.{key}", rows=r_, cols=c_)
    extra = set(mats) - set(keys)
    if extra:
        rd.fail("estimator.matrices", f"expected keys {keys} for {kind!r}, got extra {sorted(extra)}")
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


# --------------------------------------------------------------------------- compatibility

#: relative tolerance on the sample time of a design against its scenario
DT_RTOL = 1e-12


def _modal_state_names(modes) -> tuple[str, ...]:
    """State names of the controlled modes in the modal coordinates of
    ``statespace.modal_state_space`` (``eta<i>`` then ``etad<i>``, i 1-based)."""
    return tuple(f"eta{i + 1}" for i in modes) + tuple(f"etad{i + 1}" for i in modes)


def _incompatibility(design: Design, scenario) -> tuple[str, str] | None:
    """``(field, problem)`` of the first way ``design`` does not fit ``scenario``, or None."""
    sha = design.config_sha256
    if sha and sha != scenario.config_sha256:
        return ("config_sha256", f"expected a design of this config (sha256 "
                f"{scenario.config_sha256[:12]}...), got one that was made for config sha256 "
                f"{sha[:12]}... (re-run `structctl design` for this config)")
    dt = float(design.dt_s)
    if abs(dt - scenario.dt_s) > DT_RTOL * scenario.dt_s:
        return "dt_s", f"expected the config's sample time {scenario.dt_s:g} s, got {dt:g} s"
    for field, what, have, names in (
            ("names.inputs", "actuators", design.input_names, [a.name for a in scenario.actuators]),
            ("names.outputs", "sensors", design.output_names, [s.name for s in scenario.sensors])):
        if have and list(have) != names:
            return field, f"expected the config's {what} {names}, got {list(have)}"
    modes = [int(i) for i in design.modes]
    n_dof = scenario.structure.n_dof
    if any(i >= n_dof for i in modes):
        return "reduction.modes", (f"expected mode indices below the structure's {n_dof} DOFs, "
                                   f"got {modes}")
    if design.model_coordinates == "modal" and design.state_names:
        want = _modal_state_names(modes)
        if tuple(design.state_names) != want:
            return "names.states", (f"expected the modal states of modes {[i + 1 for i in modes]} "
                                    f"{list(want)}, got {list(design.state_names)}")
    return None


def check_compatible(design: Design, scenario, *, report_as: str | None = None, source: str = "design",
                     label: str = "design") -> None:
    """Check that ``design`` was made for ``scenario`` (a :class:`~structctl_ros.core.scenario.Scenario`).

    Checked, in order: ``config_sha256`` (when the design has one), ``dt_s`` (relative
    1e-12), the actuator / sensor channel names (``input_names`` / ``output_names``, when
    the design has them), the controlled mode indices and, for modal designs, the state
    names of those modes (the names of the ``estimate`` channels). Fields are named by
    their path in the artifact JSON.

    Parameters
    ----------
    design : Design
    scenario : Scenario
    report_as : str, optional
        Report a mismatch as this field (a CLI option, a node parameter) instead of the
        design field; the design field then leads the problem text.
    source : str
        ``ConfigError.source`` of the report (``"design"``, ``"argument"``, ``"parameter"``).
    label : str
        What the design is called in a ``report_as`` message (e.g. ``"design 'd.json'"``).

    Raises
    ------
    ConfigError
        Naming the field (``config_sha256``, ``dt_s``, ``names.inputs``, ``names.outputs``,
        ``reduction.modes``, ``names.states``), the expected and the actual value.
    """
    found = _incompatibility(design, scenario)
    if found is None:
        return
    field, problem = found
    if report_as is None:
        raise ConfigError(field, problem, source=source)
    raise ConfigError(report_as, f"{label} {field}: {problem}", source=source)
