"""P1: closed-loop latency (sensor stamp -> command received at the plant), real time.

The live suite (``structctl run --no-supervisor``: plant_sim, estimator, controller as
separate processes -- the relay chain's topology; the supervisor's cost is in P2 --
two-mass chain, Kalman + LQR) at 100, 500, 1000 and 2000 Hz versus the bare
rclpy relay chain of :mod:`bench.relay_chain` (same topology, JointState messages of the
same sizes, same reliable KEEP_LAST 100 QoS, no numerics) run right after it.

Each rate runs twice: time-shared (the defaults) and real-time scheduled (case suffix
``rt``: ours with ``--realtime-priority 50``, the relay with every thread SCHED_FIFO 50).
At 1 kHz the composed variant (``--composed``: estimator and controller in one process,
the estimate handed over by a direct call -- two DDS hops instead of three) runs in both
modes too (``composed``, ``composed rt``) against the same relay chain.

Figures: latency p50, p99 and max per case over the steady state (both chains leave out
their first ``bench.common.WARMUP_S`` = 0.5 s; the max with the warm-up is beside, and the
unanswered samples are counted); ``ratio = relay / ours`` (>= 1/1.2 meets the
target "ours <= 1.2 x relay"); the absolute target p99 < 1 ms at 1 kHz is the record's ``limit`` (``limit_met``).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from .common import figure
from .live_chain import run_suite, scenario_file, sizes, steady_latency
from .relay_chain import run_chain

NAME = "p1_latency"
RATES_HZ = (100, 500, 1000, 2000)
DURATION_S = 10.0
SMOKE_RATES_HZ = (1000,)
SMOKE_DURATION_S = 1.0
COMPOSED_RATE_HZ = 1000
RT_PRIORITY = 50
TARGET_RATIO = 1 / 1.2
TARGET_P99_S = 1e-3  # absolute target (``limit``) of the p99 at TARGET_P99_RATE_HZ
TARGET_P99_RATE_HZ = 1000
BASELINE = "bare rclpy relay chain (bench/relay_chain.py), same topology, messages, QoS and scheduling"
# (case suffix, extra `structctl run` arguments, SCHED_FIFO priority of both chains)
MODES = (("", (), 0), (" rt", ("--realtime-priority", str(RT_PRIORITY)), RT_PRIORITY))


def measure(rate_hz: float, duration_s: float, tmp: Path, *, label: str, extra: tuple[str, ...],
            priority: int) -> tuple[dict, dict, dict]:
    """(our plant stats, relay plant stats, our run summary) of one case; the latency
    figures are the steady-state ones (after ``WARMUP_S``), for both chains alike."""
    name = f"two_mass_{rate_hz:g}hz{label.replace(' ', '_')}"
    config = scenario_file(tmp, rate_hz=rate_hz, duration_s=duration_s + 1.0, name=name)
    run_dir = tmp / f"run_{name}"
    ours = run_suite(config, run_dir, duration_s=duration_s, extra=("--no-supervisor", *extra))
    relay = run_chain(rate_hz, duration_s, sizes(config), realtime_priority=priority)
    plant = dict(ours["plant"])
    plant["latency_s_max_with_warmup"] = plant.get("latency_s_max")
    relay = dict(relay) | {"latency_s_max_with_warmup": relay.get("latency_s_max")}
    if (run_dir / "trace.npz").exists():
        plant |= steady_latency(run_dir, rate_hz)
    relay |= relay.get("steady", {})
    return plant, relay, ours["summary"]


def records(rate_hz: float, ours: dict, relay: dict, summary: dict, *, label: str = "",
            priority: int = 0) -> list[dict]:
    out = []
    for stat in ("p50", "p99", "max"):
        key = f"latency_s_{stat}"
        value, base = ours.get(key), relay.get(key)
        details = {"rate_hz": rate_hz, "realtime_priority": priority, "samples": ours.get("samples"),
                   "command_timeouts": ours.get("command_timeouts"),
                   "late_commands": ours.get("late_commands"), "healthy": summary.get("healthy"),
                   "deadline_misses": ours.get("deadline_misses"),
                   "baseline_deadline_misses": relay.get("deadline_misses"),
                   "answered": ours.get("answered"), "baseline_answered": relay.get("answered"),
                   "warmup_samples": ours.get("warmup_samples"),
                   "max_with_warmup": ours.get("latency_s_max_with_warmup"),
                   "baseline_max_with_warmup": relay.get("latency_s_max_with_warmup"),
                   "scheduling_error": ours.get("scheduling_error"),
                   "baseline_scheduling_error": relay.get("scheduling_error"),
                   "baseline_status": "ok" if base is not None else "failed"}
        limit = TARGET_P99_S if stat == "p99" and rate_hz == TARGET_P99_RATE_HZ else None
        out.append(figure(f"latency_{stat}", f"{rate_hz:g} Hz{label}", value, "s", base, baseline=BASELINE,
                          target=TARGET_RATIO, limit=limit, **details))
    return out


def run(smoke: bool) -> list[dict]:
    rates, duration = (SMOKE_RATES_HZ, SMOKE_DURATION_S) if smoke else (RATES_HZ, DURATION_S)
    cases = [(rate, label, extra, prio) for rate in rates for label, extra, prio in MODES]
    if not smoke:
        cases += [(COMPOSED_RATE_HZ, " composed" + label, ("--composed", *extra), prio)
                  for label, extra, prio in MODES]
    out: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench_p1_") as tmp:
        for rate, label, extra, prio in cases:
            ours, relay, summary = measure(rate, duration, Path(tmp), label=label, extra=extra, priority=prio)
            out += records(rate, ours, relay, summary, label=label, priority=prio)
    return out
