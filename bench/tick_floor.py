"""The platform's floor for deadline misses: a bare periodic loop, no ROS, no work.

One Python thread ticks on absolute deadlines at ``rate_hz`` exactly as the plant's hot loop
does (sleep until ``spin_margin`` before the deadline, spin to it), optionally SCHED_FIFO,
and counts the periods longer than 1.5 nominal periods. Whatever it misses, no node on this
machine can avoid: it is the floor P2's chains are read against (on a virtual machine the
host's preemption of the vCPU shows up here).

``python -m bench.tick_floor --rate R --duration D [--realtime-priority P]`` prints a JSON
object; :func:`run_floor` runs it in a subprocess and returns it.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the plant's hot loop defaults (nodes.hotloop.HotLoop spin_margin_ns, nodes.timing.LoopTiming deadline_factor),
# repeated here so that this process imports no ROS at all
SPIN_MARGIN_NS = 50_000
DEADLINE_FACTOR = 1.5


def tick_loop(rate_hz: float, duration_s: float, priority: int = 0, *,
              deadline_factor: float = DEADLINE_FACTOR) -> dict:
    import numpy as np

    error = None
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        except OSError as exc:
            error = f"SCHED_FIFO {priority}: {exc}"
    period_ns = int(round(1e9 / rate_hz))
    n = int(round(duration_s * rate_hz)) + 1
    ticks = np.zeros(n, dtype=np.int64)
    deadline = time.monotonic_ns() + period_ns
    for i in range(n):
        remaining = deadline - SPIN_MARGIN_NS - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)
        while time.monotonic_ns() < deadline:
            pass
        ticks[i] = time.monotonic_ns()
        deadline += period_ns
    period = np.diff(ticks) / 1e9
    out = {"rate_hz": rate_hz, "duration_s": duration_s, "realtime_priority": priority,
           "period_s_count": int(period.size),
           "deadline_misses": int(np.sum(period > deadline_factor / rate_hz)),
           "period_s_max": float(period.max()), "period_s_p999": float(np.percentile(period, 99.9))}
    if error:
        out["scheduling_error"] = error
    return out


def run_floor(rate_hz: float, duration_s: float, *, realtime_priority: int = 0) -> dict:
    cmd = [sys.executable, "-m", "bench.tick_floor", "--rate", str(rate_hz), "--duration", str(duration_s),
           "--realtime-priority", str(int(realtime_priority))]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=duration_s * 2 + 60)
    if proc.returncode != 0:
        raise RuntimeError(f"tick_floor failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.tick_floor")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--realtime-priority", type=int, default=0)
    args = ap.parse_args(argv)
    print(json.dumps(tick_loop(args.rate, args.duration, args.realtime_priority)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
