"""P1: closed-loop latency (sensor stamp -> command received at the plant), real time.

The live suite (``structctl run --no-supervisor``: plant_sim, estimator, controller as
separate processes -- the relay chain's topology; the supervisor's cost is in P2 --
two-mass chain, Kalman + LQR) at 100, 500, 1000 and 2000 Hz versus the bare
rclpy relay chain of :mod:`bench.relay_chain` (same topology, JointState messages of the
same sizes, same reliable KEEP_LAST 100 QoS, no numerics) run right after it. Figures:
latency p50, p99 and max per rate; ``ratio = relay / ours`` (>= 1/1.2 meets the target
"ours <= 1.2 x relay"); ``p99_below_1ms`` records the absolute p99 < 1 ms target. The
plant's latency percentiles cover the last 8192 samples, the max the whole run.
Composition (full mode, 1 kHz): estimator + controller in one process
(``nodes.composed``) against the same relay chain, case ``1000 Hz composed``.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from .common import figure
from .live_chain import run_composed, run_suite, scenario_file, sizes
from .relay_chain import run_chain

NAME = "p1_latency"
RATES_HZ = (100, 500, 1000, 2000)
DURATION_S = 5.0
SMOKE_RATES_HZ = (1000,)
SMOKE_DURATION_S = 1.0
COMPOSED_RATE_HZ = 1000
TARGET_RATIO = 1 / 1.2
BASELINE = "bare rclpy relay chain (bench/relay_chain.py), same topology, messages and QoS"


def measure(rate_hz: float, duration_s: float, tmp: Path) -> tuple[dict, dict, dict]:
    """(our plant stats, relay plant stats, our run summary) at ``rate_hz``."""
    config = scenario_file(tmp, rate_hz=rate_hz, duration_s=duration_s + 1.0, name=f"two_mass_{rate_hz:g}hz")
    ours = run_suite(config, tmp / f"run_{rate_hz:g}", duration_s=duration_s, extra=("--no-supervisor",))
    relay = run_chain(rate_hz, duration_s, sizes(config))
    return ours["plant"], relay, ours["summary"]


def records(rate_hz: float, ours: dict, relay: dict, summary: dict, *, label: str = "") -> list[dict]:
    out = []
    for stat in ("p50", "p99", "max"):
        key = f"latency_s_{stat}"
        value, base = ours.get(key), relay.get(key)
        details = {"rate_hz": rate_hz, "samples": ours.get("samples"),
                   "command_timeouts": ours.get("command_timeouts"),
                   "late_commands": ours.get("late_commands"), "healthy": summary.get("healthy"),
                   "deadline_misses": ours.get("deadline_misses"),
                   "baseline_deadline_misses": relay.get("deadline_misses"),
                   "baseline_status": "ok" if base is not None else "failed"}
        if stat == "p99":
            details["p99_below_1ms"] = None if value is None else bool(value < 1e-3)
        out.append(figure(f"latency_{stat}", f"{rate_hz:g} Hz{label}", value, "s", base, baseline=BASELINE,
                          target=TARGET_RATIO, **details))
    return out


def run(smoke: bool) -> list[dict]:
    rates, duration = (SMOKE_RATES_HZ, SMOKE_DURATION_S) if smoke else (RATES_HZ, DURATION_S)
    out: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench_p1_") as tmp:
        for rate in rates:
            out += records(rate, *measure(rate, duration, Path(tmp)))
        if not smoke:
            out += composed(COMPOSED_RATE_HZ, duration, Path(tmp))
    return out


def composed(rate_hz: float, duration_s: float, tmp: Path) -> list[dict]:
    """Latency records of plant_sim + ``nodes.composed`` (estimator and controller in one process)."""
    config = scenario_file(tmp, rate_hz=rate_hz, duration_s=duration_s + 1.0, name="two_mass_composed")
    ours = run_composed(config, tmp / "run_composed", duration_s=duration_s)
    relay = run_chain(rate_hz, duration_s, sizes(config))
    return records(rate_hz, ours["plant"], relay, {"healthy": ours["done"]}, label=" composed")
