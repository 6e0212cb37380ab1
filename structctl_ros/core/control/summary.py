"""JSON-ready summary of a design: laws, gains, closed-loop poles with frequency and damping,
residuals, spillover, verdict (``structctl design --json``, the run report)."""
from __future__ import annotations

import math

import numpy as np

from .results import pole_frequency_damping

__all__ = ["design_summary", "poles_table"]


def _finite_or_none(x: float):
    return float(x) if math.isfinite(x) else None


def poles_table(poles: np.ndarray) -> list[dict]:
    """Poles sorted by magnitude, each with its frequency (rad/s, Hz) and damping ratio."""
    poles = np.asarray(poles, dtype=complex)
    order = np.lexsort((poles.imag, np.abs(poles)))
    wn, zeta = pole_frequency_damping(poles)
    return [{"real": float(poles[i].real), "imag": float(poles[i].imag),
             "frequency_rad_s": float(wn[i]), "frequency_hz": float(wn[i] / (2 * math.pi)),
             "damping_ratio": _finite_or_none(float(zeta[i]))} for i in order]


def design_summary(design, design_file, *, classical: dict | None = None) -> dict:
    """JSON-ready summary of ``design`` (the keys documented in the module docstring)."""
    poles = np.asarray(design.closed_loop_poles, dtype=complex)
    least = poles[int(np.argmax(poles.real))] if poles.size else complex("nan")
    return {
        "method": design.method,
        "laws": {k: design.law_signals[k] for k in design.gains},
        "default_law": design.default_law,
        "estimator": design.estimator_kind,
        "controlled_modes": [int(i) + 1 for i in design.modes],
        "gains": {k: np.asarray(g, dtype=float).tolist() for k, g in design.gains.items()},
        "gain_norms": {k: float(np.linalg.norm(g, 2)) for k, g in design.gains.items()},
        "closed_loop_poles": poles_table(poles),
        "residuals": {k: float(v) for k, v in design.residuals.items()},
        "spillover": {k: float(v) for k, v in design.spillover.items()},
        "verdict": design.stability,
        "least_stable_real": float(least.real),
        "least_stable_pole": {"real": float(least.real), "imag": float(abs(least.imag))},
        "verification": (design.metadata or {}).get("verification", ""),
        "classical": classical,
        "config_sha256": design.config_sha256,
        "design_file": str(design_file),
    }
