"""P5: lockstep real-time factor of the live suite for 20-, 200- and 2000-state plants.

Plant: the ``config/cantilever_beam_20.yaml`` cantilever with ``r`` elements in modal
coordinates truncated to ``r = 10, 100, 1000`` modes (2r states), 2 % modal damping, tip
force, tip displacement sensor, 1 kHz; LQR on modes 1-2 with a Kalman-Bucy estimator
(4 design states). Configs are generated into a temporary directory.

Ours: ``structctl run --lockstep --no-supervisor`` (plant_sim, estimator, controller in
separate processes); ``rtf`` = simulated time / wall time between the plant's first and
last sample publication (``trace.npz`` ``publish_wall_ns``). Baseline: the bare rclpy
relay chain in lockstep (:mod:`bench.relay_chain` ``--lockstep``, same message sizes).
``ratio = baseline / ours`` of the wall time per sample (= ours_rtf / relay_rtf). The
offline core simulation's RTF (``simulate_closed_loop``, same steps) is recorded beside.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from .common import figure
from .live_chain import REPO, run_suite, scenario_file, sizes
from .relay_chain import run_chain

NAME = "p5_lockstep_rtf"
BEAM = REPO / "config" / "cantilever_beam_20.yaml"
MODES = (10, 100, 1000)
DURATION_S = 3.0
SMOKE_MODES = (10,)
SMOKE_DURATION_S = 1.0
BASELINE = "bare rclpy relay chain in lockstep (bench/relay_chain.py --lockstep), same message sizes"


def beam_config(directory: Path, r: int, duration_s: float) -> Path:
    st = dict(yaml.safe_load(BEAM.read_text())["structure"], n_elements=max(20, r))
    return scenario_file(directory, base=BEAM, duration_s=duration_s + 1.0, name=f"beam_{2 * r}_states",
                         structure=st, damping={"type": "modal", "ratio": 0.02},
                         model={"coordinates": "modal", "n_modes": r})


def offline_rtf(config: Path, design_path: Path, n_steps: int) -> float:
    from structctl_ros.core.closed_loop import simulate_closed_loop
    from structctl_ros.core.config import load_scenario
    from structctl_ros.core.control.design import load_design

    sc, design = load_scenario(config), load_design(design_path)
    t0 = time.perf_counter()
    simulate_closed_loop(sc, design, n_steps=n_steps)
    return n_steps * sc.dt_s / (time.perf_counter() - t0)


def live_rtf(run_dir: Path) -> float | None:
    from structctl_ros.commands.run import load_trace

    trace = load_trace(run_dir)
    wall, dt = trace["publish_wall_ns"].astype(np.int64), float(trace["dt_s"])
    span = (wall[-1] - wall[0]) * 1e-9
    return (wall.size - 1) * dt / span if wall.size > 1 and span > 0 else None


def run(smoke: bool) -> list[dict]:
    from structctl_ros.core.control.design import load_design

    modes, duration = (SMOKE_MODES, SMOKE_DURATION_S) if smoke else (MODES, DURATION_S)
    out = []
    with tempfile.TemporaryDirectory(prefix="bench_p5_") as tmp:
        tmp = Path(tmp)
        for r in modes:
            config = beam_config(tmp, r, duration)
            run_dir = tmp / f"run_{r}"
            ours = run_suite(config, run_dir, duration_s=duration, lockstep=True,
                             extra=("--no-supervisor",), timeout_s=1800)
            rtf = live_rtf(run_dir) if ours["summary"].get("response") else None
            p, m, _ = sizes(config)
            design_states = len(load_design(run_dir / "design.json").state_names)
            relay = run_chain(1000.0, duration, (p, m, design_states), lockstep=True, timeout_s=600)
            n_steps = int(round(duration * 1000))
            # figure: wall time per sample (s); ratio = relay / ours
            per = None if not rtf else 1e-3 / rtf
            base = None if not relay.get("rtf") else 1e-3 / relay["rtf"]
            out.append(figure("lockstep_wall_per_sample", f"{2 * r} states, {n_steps} samples", per, "s",
                              base, baseline=BASELINE, rtf=rtf, baseline_rtf=relay.get("rtf"),
                              offline_rtf=offline_rtf(config, run_dir / "design.json", n_steps),
                              n_states=2 * r, healthy=ours["summary"].get("healthy"),
                              lockstep_timeouts=ours["plant"].get("lockstep_timeouts"),
                              latency_s_p50=ours["plant"].get("latency_s_p50"),
                              baseline_latency_s_p50=relay.get("latency_s_p50"),
                              baseline_status="ok" if base is not None else "failed"))
    return out
