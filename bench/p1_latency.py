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

Platform floor of the composed cases (two DDS hops: plant -> estimator + controller ->
plant): the two-hop ping-pong of :mod:`bench.pingpong_floor` with the scenario's message
sizes (``p`` sensor positions out, ``m`` actuator efforts back), the same QoS and the same
scheduling mode, run right after the case for the same duration, its statistics over the
same steady state. ``ratio_to_floor = ours / floor``; targets ``floor_target``: 1.5 at p50
and 2 at p99 (``floor_met``), none at the max. The separate-process cases are three hops
and carry no floor (``floor`` None). The smoke run covers both kinds at 1 kHz.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from .common import figure
from .live_chain import run_suite, scenario_file, sizes, steady_latency
from .pingpong_floor import run_pingpong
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
FLOOR = "two-hop DDS ping-pong (pingpong_floor.py)"
FLOOR_TARGETS = {"p50": 1.5, "p99": 2.0}  # ours / floor
# (case suffix, extra `structctl run` arguments, SCHED_FIFO priority of both chains)
MODES = (("", (), 0), (" rt", ("--realtime-priority", str(RT_PRIORITY)), RT_PRIORITY))


def measure_floor(rate_hz: float, duration_s: float, config: Path, *, priority: int) -> dict:
    """The two-hop ping-pong floor of a composed case (``{"floor_error": ...}`` if it failed)."""
    p, m, _ = sizes(config)
    try:
        return run_pingpong(rate_hz, duration_s, (p, m), realtime_priority=priority)
    except RuntimeError as exc:
        return {"floor_error": str(exc)[-500:]}


def measure(rate_hz: float, duration_s: float, tmp: Path, *, label: str, extra: tuple[str, ...],
            priority: int) -> tuple[dict, dict, dict, dict | None]:
    """(our plant stats, relay plant stats, our run summary, floor stats or None) of one
    case; the latency figures are the steady-state ones (after ``WARMUP_S``), for all
    chains alike. Only composed cases (``--composed`` in ``extra``) have a floor."""
    name = f"two_mass_{rate_hz:g}hz{label.replace(' ', '_')}"
    config = scenario_file(tmp, rate_hz=rate_hz, duration_s=duration_s + 1.0, name=name)
    run_dir = tmp / f"run_{name}"
    ours = run_suite(config, run_dir, duration_s=duration_s, extra=("--no-supervisor", *extra))
    relay = run_chain(rate_hz, duration_s, sizes(config), realtime_priority=priority)
    floor = (measure_floor(rate_hz, duration_s, config, priority=priority)
             if "--composed" in extra else None)
    plant = dict(ours["plant"])
    plant["latency_s_max_with_warmup"] = plant.get("latency_s_max")
    relay = dict(relay) | {"latency_s_max_with_warmup": relay.get("latency_s_max")}
    if (run_dir / "trace.npz").exists():
        plant |= steady_latency(run_dir, rate_hz)
    relay |= relay.get("steady", {})
    return plant, relay, ours["summary"], floor


def _floor_details(floor: dict | None) -> dict:
    if floor is None:
        return {"floor_status": "none: three DDS hops (the two-hop floor bounds the composed chain)"}
    return {"floor_status": "failed" if "floor_error" in floor else "ok", "floor_error": floor.get("floor_error"),
            "floor_answered": floor.get("answered"), "floor_samples": floor.get("samples"),
            "floor_max_with_warmup": floor.get("latency_s_max_with_warmup"),
            "floor_scheduling_error": floor.get("scheduling_error")}


def records(rate_hz: float, ours: dict, relay: dict, summary: dict, *, label: str = "",
            priority: int = 0, floor: dict | None = None) -> list[dict]:
    """The p50, p99 and max records of one case; ``floor``: the ping-pong's statistics
    (:func:`bench.pingpong_floor.run_pingpong`), None for a case without a floor."""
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
                   "baseline_status": "ok" if base is not None else "failed",
                   "composed": "composed" in label, **_floor_details(floor)}
        limit = TARGET_P99_S if stat == "p99" and rate_hz == TARGET_P99_RATE_HZ else None
        floor_kw = {} if floor is None else {"floor": FLOOR, "floor_value": floor.get(key),
                                             "floor_target": FLOOR_TARGETS.get(stat)}
        out.append(figure(f"latency_{stat}", f"{rate_hz:g} Hz{label}", value, "s", base, baseline=BASELINE,
                          target=TARGET_RATIO, limit=limit, **floor_kw, **details))
    return out


def run(smoke: bool) -> list[dict]:
    rates, duration = (SMOKE_RATES_HZ, SMOKE_DURATION_S) if smoke else (RATES_HZ, DURATION_S)
    cases = [(rate, label, extra, prio) for rate in rates for label, extra, prio in MODES]
    cases += [(COMPOSED_RATE_HZ, " composed" + label, ("--composed", *extra), prio)
              for label, extra, prio in MODES]
    out: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench_p1_") as tmp:
        for rate, label, extra, prio in cases:
            ours, relay, summary, floor = measure(rate, duration, Path(tmp), label=label, extra=extra,
                                                  priority=prio)
            out += records(rate, ours, relay, summary, label=label, priority=prio, floor=floor)
    return out
