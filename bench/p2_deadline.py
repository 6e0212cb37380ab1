"""P2: deadline-miss fraction of the full real-time chain at 1 kHz and 2 kHz.

A tick whose period exceeds 1.5 nominal periods is a miss (``LoopTiming``); fraction =
misses / ticks of the plant. Ours: ``structctl run`` (plant_sim, estimator, controller and the
supervisor, separate processes: the full default chain), 60 s (smoke: 2 s at 1 kHz, the
first two variants). Variants (case suffix):

* (none): the defaults, time-shared scheduling;
* ``rt``: ``--realtime-priority 50`` (SCHED_FIFO data path; the supervisor stays time-shared);
* ``composed rt``: the same with ``--composed`` (estimator + controller in one process);
* ``no supervisor rt`` (1 kHz only): the supervisor's share.

Baseline: the bare rclpy relay chain (:mod:`bench.relay_chain`, rclpy wall timer) for the
same time, time-shared for the first variant and with every thread SCHED_FIFO 50 for the
``rt`` ones; ``ratio = relay / ours`` (None when ours has no miss); the absolute target is
a fraction < 0.1 % (the record's ``limit``, ``limit_met``). Command timeouts (safe mode) and late commands are
recorded.

Platform floor (record ``tick_loop_miss_fraction``, per rate and scheduling mode): a bare
Python loop ticking on the same absolute deadlines with no ROS and no work
(:mod:`bench.tick_floor`), run alone for the same duration. No chain can miss less. Every
``deadline_miss_fraction`` record carries the floor of its rate and scheduling mode:
``ratio_to_floor = ours / floor``, target ``floor_target`` = 1.2 (``floor_met``; a floor
of 0 misses is met only by 0 misses).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from .common import figure
from .live_chain import run_suite, scenario_file, sizes
from .relay_chain import run_chain
from .tick_floor import run_floor

NAME = "p2_deadline"
RATES_HZ = (1000, 2000)
SMOKE_RATES_HZ = (1000,)
DURATION_S = 60.0
SMOKE_DURATION_S = 2.0
TARGET_FRACTION = 1e-3
RT_PRIORITY = 50
_RT = ("--realtime-priority", str(RT_PRIORITY))
# (case suffix, extra `structctl run` arguments, SCHED_FIFO priority, rates)
VARIANTS = (("", (), 0, RATES_HZ),
            (" rt", _RT, RT_PRIORITY, RATES_HZ),
            (" composed rt", ("--composed", *_RT), RT_PRIORITY, RATES_HZ),
            (" no supervisor rt", ("--no-supervisor", *_RT), RT_PRIORITY, (1000,)))
SMOKE_VARIANTS = 2
BASELINE = "bare rclpy relay chain (bench/relay_chain.py, rclpy wall timer), same duration and scheduling"
FLOOR = "bare tick loop (tick_floor.py)"
FLOOR_TARGET = 1.2  # ours / floor


def _fraction(stats: dict) -> float | None:
    ticks = stats.get("period_s_count")
    misses = stats.get("deadline_misses")
    if not ticks or misses is None:
        return None
    return misses / ticks


def run(smoke: bool) -> list[dict]:
    duration = SMOKE_DURATION_S if smoke else DURATION_S
    variants = VARIANTS[:SMOKE_VARIANTS] if smoke else VARIANTS
    out = []
    with tempfile.TemporaryDirectory(prefix="bench_p2_") as tmp:
        tmp = Path(tmp)
        for rate in (SMOKE_RATES_HZ if smoke else RATES_HZ):
            config = scenario_file(tmp, rate_hz=rate, duration_s=duration + 1.0, name=f"two_mass_{rate}hz")
            relays: dict[int, dict] = {}
            floors: dict[int, dict] = {}
            for prio in sorted({v[2] for v in variants}):
                floors[prio] = run_floor(rate, duration, realtime_priority=prio)
                out.append(floor_record(rate, duration, prio, floors[prio]))
            for i, (label, extra, prio, rates) in enumerate(variants):
                if rate not in rates:
                    continue
                if prio not in relays:
                    relays[prio] = run_chain(rate, duration, sizes(config), timeout_s=duration * 3 + 120,
                                             realtime_priority=prio)
                ours = run_suite(config, tmp / f"run_{rate}_{i}", duration_s=duration, extra=extra)
                out.append(record(rate, duration, label, ours, relays[prio], prio, floor=floors[prio]))
    return out


def record(rate: float, duration: float, label: str, ours: dict, relay: dict, priority: int, *,
           floor: dict | None = None) -> dict:
    """One ``deadline_miss_fraction`` record; ``floor``: :func:`bench.tick_floor.run_floor`'s
    result for the same rate, duration and scheduling (None: no floor measured)."""
    plant = ours["plant"]
    frac, base = _fraction(plant), _fraction(relay)
    floor_kw = {} if floor is None else {"floor": FLOOR, "floor_value": _fraction(floor),
                                         "floor_target": FLOOR_TARGET,
                                         "floor_deadline_misses": floor.get("deadline_misses"),
                                         "floor_ticks": floor.get("period_s_count"),
                                         "floor_scheduling_error": floor.get("scheduling_error")}
    return figure("deadline_miss_fraction", f"{rate} Hz, {duration:g} s{label}", frac, "1", base,
                  baseline=BASELINE, higher_is_better=True, limit=TARGET_FRACTION, **floor_kw,
                  rate_hz=rate, duration_s=duration, realtime_priority=priority,
                  variant=label.strip() or "time-shared", ticks=plant.get("period_s_count"),
                  deadline_misses=plant.get("deadline_misses"),
                  baseline_deadline_misses=relay.get("deadline_misses"),
                  period_s_mean=plant.get("period_s_mean"), period_s_max=plant.get("period_s_max"),
                  baseline_period_s_max=relay.get("period_s_max"),
                  latency_s_p50=plant.get("latency_s_p50"), latency_s_p99=plant.get("latency_s_p99"),
                  command_timeouts=plant.get("command_timeouts"),
                  late_commands=plant.get("late_commands"),
                  healthy=ours["summary"].get("healthy"),
                  scheduling_error=plant.get("scheduling_error"),
                  baseline_scheduling_error=relay.get("scheduling_error"),
                  baseline_status="ok" if base is not None else "failed")


def floor_record(rate: float, duration: float, priority: int, floor: dict) -> dict:
    """The platform floor (:mod:`bench.tick_floor`): a bare tick loop's miss fraction."""
    label = f" SCHED_FIFO {priority}" if priority else ""
    return figure("tick_loop_miss_fraction", f"{rate} Hz, {duration:g} s{label}, bare loop, no ROS",
                  _fraction(floor), "1", None, baseline="none: this is the platform floor the chains are read against",
                  limit=TARGET_FRACTION, rate_hz=rate, duration_s=duration, realtime_priority=priority,
                  ticks=floor.get("period_s_count"), deadline_misses=floor.get("deadline_misses"),
                  period_s_max=floor.get("period_s_max"), period_s_p999=floor.get("period_s_p999"),
                  scheduling_error=floor.get("scheduling_error"), baseline_status="none")
