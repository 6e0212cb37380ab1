"""P7: evaluation-study throughput (simulations per second) in process and on Dask.

Study: ``config/study_two_mass.yaml`` (two-mass chain at 1 kHz, El Centro + two Kanai-Tajimi
records, 10 s per run) with ``DESIGNS`` LQR control weights and ``SCALES``; every run is one
:func:`~structctl_ros.core.sim.closed_loop.simulate_closed_loop`, plus one uncontrolled
reference per ``(record, scale)``. Smoke: two designs, one scale, 0.5 s runs.

Baseline: a plain Python loop over ``simulate_closed_loop`` (the prepared record scenarios
and designs, each record scaled, the uncontrolled runs and every design; nothing else:
no criteria, no table). Ours: :func:`~structctl_ros.suite.study.run_study` end to end into a
fresh directory -- preparation (records, designs), backend start and stop, the runs with
their criteria, atomic row appends, the final table and the report -- with ``workers = 0``
(in process), 1 and N = ``os.cpu_count()`` (``LocalCluster`` processes). Figure: wall time
per simulation (``ratio = baseline / ours``, a speed-up), with simulations per second and
the runner's own breakdown (``timings_s``) beside it. The peak displacements of the table
are compared with the plain loop's (``max_peak_rel_diff``: the runner simulates the same).
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np

from .common import figure, time_once

NAME = "p7_evaluate"
REPO = Path(__file__).resolve().parents[1]
STUDY = REPO / "config" / "study_two_mass.yaml"
DESIGNS = (1e-3, 1e-2, 1e-1, 1.0)
SCALES = (0.5, 1.0, 1.5)
SMOKE_DESIGNS, SMOKE_SCALES, SMOKE_DURATION_S = (1e-3, 1e-1), (1.0,), 0.5
BASELINE = "plain Python loop over simulate_closed_loop (same scenarios and designs; no criteria, no table)"


def study(smoke: bool):
    """The benchmark study (see the module docstring)."""
    from structctl_ros.suite.study import DesignSpec, load_study

    base = load_study(STUDY)
    weights = SMOKE_DESIGNS if smoke else DESIGNS
    designs = tuple(DesignSpec(name=f"lqr_r{w:g}", controller={"control_weight": w}) for w in weights)
    return dataclasses.replace(base, designs=designs, scales=SMOKE_SCALES if smoke else SCALES,
                               duration_s=SMOKE_DURATION_S if smoke else base.duration_s)


def plain_loop(prepared) -> dict:
    """Every simulation of the study, one after the other; ``{(design, record, scale): max_i peak |q_i|}``."""
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop
    from structctl_ros.suite.runs import scaled_scenario

    peaks = {}
    for record, scenario in prepared.scenarios.items():
        for scale in prepared.study.scales:
            run = scaled_scenario(scenario, scale)
            simulate_closed_loop(run, None)
            for spec in prepared.study.designs:
                result = simulate_closed_loop(run, prepared.designs[spec.name])
                peaks[(spec.name, record, scale)] = float(np.max(result.peak_abs))
    return peaks


def run(smoke: bool) -> list[dict]:
    """P7 records: in process, 1 worker and N workers, each against the plain loop."""
    from structctl_ros.suite.study import prepare_study, run_study

    st = study(smoke)
    prepared = prepare_study(st)
    n_refs = len(prepared.scenarios) * len(st.scales)
    n_sims = len(prepared.runs) + n_refs
    base_s, peaks = time_once(lambda: plain_loop(prepared))
    records = []
    n_cpu = os.cpu_count() or 1
    for workers in dict.fromkeys((0, 1, n_cpu)):
        with tempfile.TemporaryDirectory(prefix="p7_") as tmp:
            ours_s, result = time_once(lambda: run_study(st, out_dir=tmp, workers=workers, progress=False))
        diff = max(abs(r["peak_displacement_m"] - peaks[(r["design"], r["record"], r["scale"])])
                   / peaks[(r["design"], r["record"], r["scale"])] for r in result.rows)
        case = "in process (workers=0)" if workers == 0 else f"LocalCluster {workers} worker" + \
            ("s" if workers > 1 else "")
        records.append(figure(
            "study_time_per_simulation", f"{case}, {len(prepared.runs)} runs + {n_refs} references, "
            f"{prepared.scenarios[next(iter(prepared.scenarios))].n_steps} steps",
            ours_s / n_sims, "s/simulation", base_s / n_sims, baseline=BASELINE,
            baseline_status="ok", workers=workers, cpu_count=n_cpu, n_simulations=n_sims,
            simulations_per_s=n_sims / ours_s, baseline_simulations_per_s=n_sims / base_s,
            wall_s=ours_s, baseline_wall_s=base_s, timings_s=dict(result.timings_s),
            max_peak_rel_diff=diff))
    return records


if __name__ == "__main__":
    import sys

    from .run_all import main
    sys.exit(main(["--only", "P7", *sys.argv[1:]]))
