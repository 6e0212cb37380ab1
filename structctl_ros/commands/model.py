"""``structctl model CONFIG [--modes N] [--json]``: modal summary of a scenario.

Prints natural frequencies (rad/s and Hz), modal damping ratios and the per-mode
controllability / observability measures of the configured actuators / sensors
(:func:`structctl_ros.core.analysis.modal_controllability` /
:func:`~structctl_ros.core.analysis.modal_observability`, normalized to the largest).
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from ..core.errors import ConfigError

__all__ = ["add_parser", "run", "model_summary"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``model`` subcommand."""
    p = subparsers.add_parser("model", help="natural frequencies, damping, modal controllability/observability",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("config", help="scenario YAML file")
    p.add_argument("--modes", type=int, default=None, metavar="N",
                   help="number of modes to report (default: all, at most 50 for large models)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return p


def model_summary(scenario, *, n_modes: int | None = None) -> dict:
    """Modal summary of ``scenario`` as a JSON-ready dict.

    Keys: ``name``, ``n_dof``, ``n_modes``, ``frequencies_rad_s``, ``frequencies_hz``,
    ``damping_ratios``, ``controllability``, ``observability`` (normalized, per mode),
    ``controllability_raw``, ``observability_raw``, ``actuators``, ``sensors``,
    ``config_sha256``.
    """
    from ..core import analysis, modal, statespace

    model = scenario.structure
    n = model.n_dof
    default = n if n <= 50 else 50
    r = default if n_modes is None else n_modes
    if isinstance(r, bool) or not 1 <= r <= n:
        raise ConfigError("--modes", f"{r} is outside 1..{n}", source="argument")
    basis = modal.modal_analysis(model, n_modes=r)
    ss = statespace.modal_state_space(model, basis, scenario.actuators, scenario.sensors)
    ctrb = analysis.modal_controllability(ss)
    obsv = analysis.modal_observability(ss)
    return {
        "name": scenario.name,
        "n_dof": int(n),
        "n_modes": int(r),
        "frequencies_rad_s": basis.frequencies_rad_s.tolist(),
        "frequencies_hz": basis.frequencies_hz.tolist(),
        "damping_ratios": np.asarray(basis.damping_ratios, dtype=float).tolist(),
        "controllability": ctrb.normalized.tolist(),
        "observability": obsv.normalized.tolist(),
        "controllability_raw": ctrb.values.tolist(),
        "observability_raw": obsv.values.tolist(),
        "actuators": [a.name for a in scenario.actuators],
        "sensors": [s.name for s in scenario.sensors],
        "config_sha256": scenario.config_sha256,
    }


def _table(summary: dict) -> str:
    lines = [f"{summary['name']}: {summary['n_dof']} DOFs, {summary['n_modes']} modes; "
             f"actuators {', '.join(summary['actuators']) or '-'}; sensors {', '.join(summary['sensors']) or '-'}",
             f"{'mode':>4} {'omega [rad/s]':>14} {'f [Hz]':>11} {'zeta':>8} {'ctrb':>7} {'obsv':>7}"]
    rows = zip(summary["frequencies_rad_s"], summary["frequencies_hz"], summary["damping_ratios"],
               summary["controllability"], summary["observability"])
    for i, (w, f, z, c, o) in enumerate(rows, start=1):
        lines.append(f"{i:>4} {w:>14.6g} {f:>11.6g} {z:>8.4f} {c:>7.3f} {o:>7.3f}")
    lines.append("ctrb/obsv: per-mode measure normalized to the largest (0 = mode not reached)")
    return "\n".join(lines)


def run(args) -> int:
    """Run ``structctl model``; ConfigError/StructCtlError propagate to the dispatcher (exit 2)."""
    from ..core.config import load_scenario

    summary = model_summary(load_scenario(args.config), n_modes=args.modes)
    print(json.dumps(summary, indent=2) if args.json else _table(summary))
    return 0
