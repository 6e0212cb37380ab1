"""The memory a scenario needs, estimated from its validated config before anything is allocated.

``shear_building: {floors: 1e9}`` or ``simulation: {duration_s: 1e6}`` are valid configs that no
machine can build: :func:`check_memory` refuses them with one :class:`ConfigError` naming the
field that drives the need, the estimate and the memory this process may use, instead of a
``MemoryError`` (or the OOM killer) minutes later.

The estimate is the peak of building the model plus the signals and the run records, in
float64 (8 bytes):

* model, measured on beam models of 500..4000 DOFs (``n`` DOFs, ``r`` retained modes): a
  physical state space ``[q; q']`` and its exact ZOH hold ~11 ``(2n, 2n)`` matrices at the
  peak (``44 n^2``); a dense modal model ~``8 n^2`` (M, K, C and the generalized eigenproblem;
  ``14 n^2`` with ``damping: modal``, which needs every mode); a sparse beam / rod in modal
  coordinates ``~4 n (r + 50)`` (ARPACK) -- plus ``44 r^2`` for its modal state space;
* signals: ``w`` and ``v`` with their temporaries, ``2 (nw + p) + 3`` values per sample, and a
  stochastic ground-motion record of ``13`` values per sample of its own duration;
* run records of the offline closed loop: ``x``, ``x_hat`` (at most ``2 x 50`` design states),
  ``y``, ``u`` per sample.

The memory this process may use is :data:`MEMORY_FRACTION` of the smallest of the physical
memory (``os.sysconf``), the cgroup limit and the address-space / data rlimits left.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Mapping

from ..errors import ConfigError
from .schema import index
from .sections import MAX_VERIFY_MODES
from .structure import n_dof_of

try:  # POSIX only
    import resource
except ImportError:  # pragma: no cover - not on Linux
    resource = None

__all__ = ["MEMORY_FRACTION", "MemoryEstimate", "estimate_memory", "memory_limit", "check_memory",
           "format_bytes"]

#: share of the available memory one scenario may plan to use
MEMORY_FRACTION = 0.5
_BYTES = 8
#: float64 values per n^2 at the peak of building (see the module docstring)
_PHYSICAL_PER_N2 = 44
_DENSE_MODAL_PER_N2 = 8
_FULL_BASIS_PER_N2 = 14
#: values per sample of a stochastic ground-motion record (noise, filter state, envelope)
_RECORD_PER_SAMPLE = 13
#: the field whose value sets the number of DOFs, per structure type
_SIZE_FIELDS = {"lumped": "structure.mass_kg", "chain": "structure.masses_kg", "shear_building": "structure.floors",
                "beam": "structure.n_elements", "rod": "structure.n_elements",
                "lagrangian": "structure.coordinates"}
#: memory limit of the cgroup (v2, v1); "max" or a huge number when unlimited
_CGROUP_LIMITS = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")


@dataclass(frozen=True)
class MemoryEstimate:
    """Estimated peak memory of a scenario (bytes).

    Attributes
    ----------
    model_bytes : int
        Structure, damping, state space and its discretization, and the design's verification model.
    signal_bytes : int
        Disturbance ``w``, sensor noise ``v``, stochastic records and the run records.
    n_dof, n_states, n_steps : int
        DOFs, plant states, samples.
    field : str
        The config field that drives the larger part (e.g. ``structure.floors``).
    detail : str
        The figures behind the estimate, for messages.
    """

    model_bytes: int
    signal_bytes: int
    n_dof: int
    n_states: int
    n_steps: int
    field: str
    detail: str

    @property
    def total_bytes(self) -> int:
        """``model_bytes + signal_bytes``."""
        return self.model_bytes + self.signal_bytes


def estimate_memory(cfg: Mapping) -> MemoryEstimate:
    """:class:`MemoryEstimate` of a validated config (arithmetic only: nothing is allocated)."""
    s, mdl, sim = cfg["structure"], cfg["model"], cfg["simulation"]
    n = n_dof_of(s)
    sparse = s["type"] in ("beam", "rod") and bool(s.get("sparse"))
    full_basis = cfg["damping"]["type"] == "modal"
    if mdl["coordinates"] == "physical":
        r, per_n2, what = n, _PHYSICAL_PER_N2, "physical state space"
        model = per_n2 * n * n
    else:
        r = mdl["n_modes"] or n
        if full_basis:
            per_n2, what = _FULL_BASIS_PER_N2, "dense modal model with every mode (damping: modal)"
        elif sparse:
            per_n2, what = 0, "sparse modal model"
        else:
            per_n2, what = _DENSE_MODAL_PER_N2, "dense modal model"
        eig = per_n2 * n * n if per_n2 else 4 * n * (max(r, MAX_VERIFY_MODES) + 50)
        model = eig + _PHYSICAL_PER_N2 * r * r
    n_states = 2 * r
    n_steps = int(round(sim["duration_s"] * sim["rate_hz"]))
    dt_s = 1.0 / sim["rate_hz"]
    m, p, nw = len(cfg["actuators"]), len(cfg["sensors"]), len(cfg["disturbance"])
    per_sample = 2 * (nw + p) + 3 + n_states + min(n_states, 2 * MAX_VERIFY_MODES) + 1 + p + m
    signals = n_steps * per_sample
    records = []
    for i, d in enumerate(cfg["disturbance"]):
        if d["type"] == "ground_motion" and d.get("record") in ("kanai_tajimi", "clough_penzien"):
            duration = d["duration_s"] if d["duration_s"] is not None else n_steps * dt_s - d["start_s"]
            path = index("disturbance", i) if len(cfg["disturbance"]) > 1 else "disturbance"
            records.append((int(duration / dt_s) + 1, path))
    record_values = sum(k for k, _ in records) * _RECORD_PER_SAMPLE
    model_b, signal_b = _BYTES * model, _BYTES * (signals + record_values)
    detail = (f"{n} DOFs, {what}: {format_bytes(model_b)}; {n_steps} samples x {per_sample} values"
              + (f" + stochastic records of {sum(k for k, _ in records)} samples" if records else "")
              + f": {format_bytes(signal_b)}")
    if model_b >= signal_b:
        field = _SIZE_FIELDS.get(s["type"], "structure")
        if s["type"] in ("beam", "rod") and (mdl["coordinates"] == "physical" or not sparse):
            detail += "; sparse: true with model.coordinates: modal needs far less"
    elif records and record_values > signals:
        field = max(records)[1] + ".duration_s"
    else:
        field = "simulation.duration_s"
    return MemoryEstimate(model_bytes=model_b, signal_bytes=signal_b, n_dof=n, n_states=n_states,
                          n_steps=n_steps, field=field, detail=detail)


def memory_limit() -> tuple[int | None, str]:
    """``(bytes, what)``: the most memory this process can get, and what sets it (None if unknown)."""
    found: list[tuple[int, str]] = []
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        if phys > 0:
            found.append((phys, f"{format_bytes(phys)} of physical memory"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        pass
    for path in _CGROUP_LIMITS:
        try:
            with open(path, encoding="ascii") as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit():
            found.append((int(text), f"the cgroup limit of {format_bytes(int(text))}"))
    if resource is not None:
        for name, key in (("RLIMIT_AS", "VmSize"), ("RLIMIT_DATA", "VmData")):
            soft = resource.getrlimit(getattr(resource, name))[0]
            if soft != resource.RLIM_INFINITY and soft > 0:
                left = max(0, soft - _proc_status_bytes(key))
                found.append((left, f"the {format_bytes(left)} left of {name} = {format_bytes(soft)}"))
    return min(found) if found else (None, "unknown")


def check_memory(cfg: Mapping, *, limit_bytes: int | None = None) -> MemoryEstimate:
    """:func:`estimate_memory` of a validated config, refused beyond the memory it may use.

    Parameters
    ----------
    cfg : mapping
        Validated config.
    limit_bytes : int, optional
        The memory available (default :func:`memory_limit`); the scenario may plan to use
        :data:`MEMORY_FRACTION` of it.

    Raises
    ------
    ConfigError
        Naming :attr:`MemoryEstimate.field`, the estimate and the allowance.
    """
    est = estimate_memory(cfg)
    limit, what = (limit_bytes, f"{format_bytes(limit_bytes)} given") if limit_bytes is not None else memory_limit()
    if limit is None:
        return est
    allowed = int(MEMORY_FRACTION * limit)
    if est.total_bytes > allowed:
        raise ConfigError(est.field, f"the scenario needs an estimated {format_bytes(est.total_bytes)} "
                                     f"({est.detail}); expected at most {format_bytes(allowed)} "
                                     f"({MEMORY_FRACTION:g} of {what})")
    return est


def format_bytes(n: float) -> str:
    """``1536 -> '1.5 KiB'`` (binary units up to YiB)."""
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB", "ZiB"):
        if abs(value) < 1024.0:
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024.0
    return f"{value:.3g} YiB"


def _proc_status_bytes(key: str) -> int:
    """``VmSize`` / ``VmData`` of this process from ``/proc/self/status`` (0 if unavailable)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0
