"""Run the live structctl node suite (``structctl run``) for the live benchmarks P1, P2, P5.

:func:`scenario_file` writes a copy of a scenario YAML with another sample rate /
duration (or an explicit structure) to a temporary directory; :func:`run_suite` runs
``python -m structctl_ros.cli run`` on a fresh ROS domain and returns the summary plus
the plant's final statistics; :func:`steady_latency` the per-sample latency statistics
after the warm-up; :func:`sizes` gives the message sizes ``(p, m, ns)`` of a
scenario for the relay-chain baseline (:mod:`bench.relay_chain`).
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
TWO_MASS = REPO / "config" / "two_mass.yaml"


def scenario_file(directory: Path, *, base: Path = TWO_MASS, rate_hz: float | None = None,
                  duration_s: float | None = None, name: str = "bench", **sections) -> Path:
    """A copy of ``base`` with ``simulation.rate_hz`` / ``duration_s`` and sections replaced."""
    cfg = yaml.safe_load(Path(base).read_text())
    if rate_hz is not None:
        cfg["simulation"]["rate_hz"] = float(rate_hz)
    if duration_s is not None:
        cfg["simulation"]["duration_s"] = float(duration_s)
    cfg.update(sections)
    cfg["name"] = name
    path = Path(directory) / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def sizes(config: Path, design_states: int | None = None) -> tuple[int, int, int]:
    """``(p sensors, m actuators, ns estimate states)`` of a scenario."""
    from structctl_ros.core.scenario import load_scenario

    sc = load_scenario(config)
    return len(sc.sensors), len(sc.actuators), int(design_states or sc.discrete.n_states)


def _env() -> dict[str, str]:
    from .common import ros_env

    return ros_env(salt=17)


def run_suite(config: Path, run_dir: Path, *, duration_s: float, lockstep: bool = False,
              extra: tuple[str, ...] = (), timeout_s: float = 600.0) -> dict:
    """``structctl run`` -> ``{"summary", "plant", "wall_s", "exit_code"}``."""
    cmd = [sys.executable, "-m", "structctl_ros.cli", "run", str(config), "--duration", str(duration_s),
           "--run-dir", str(run_dir), "--json", *extra] + (["--lockstep"] if lockstep else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=timeout_s)
    wall = time.perf_counter() - t0
    if not proc.stdout.strip():
        raise RuntimeError(f"structctl run printed no summary (exit {proc.returncode}): {proc.stderr[-2000:]}")
    summary = json.loads(proc.stdout)
    plant_json = Path(run_dir) / "plant_sim.json"
    plant = json.loads(plant_json.read_text())["stats"] if plant_json.exists() else {}
    return {"summary": summary, "plant": plant, "wall_s": wall, "exit_code": proc.returncode}


def steady_latency(run_dir: Path, rate_hz: float) -> dict:
    """:func:`bench.common.latency_stats` of a real-time run from its ``trace.npz``
    (per-sample ``command_wall_ns - publish_wall_ns``)."""
    import numpy as np

    from .common import WARMUP_S, latency_stats

    with np.load(Path(run_dir) / "trace.npz") as trace:
        n = int(trace["n_done"])
        pub = trace["publish_wall_ns"][:n].astype(np.int64)
        cmd = trace["command_wall_ns"][:n].astype(np.int64)
    latency = np.where(cmd > 0, (cmd - pub) / 1e9, np.nan)
    return latency_stats(latency, warmup_samples=int(round(WARMUP_S * rate_hz)))
