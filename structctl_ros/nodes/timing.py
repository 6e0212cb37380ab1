"""Timing statistics of node loops on preallocated ring buffers (no allocation per sample)."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .stamps import NS_PER_S


class RingStats:
    """Preallocated ring buffer of the last ``capacity`` samples plus all-time count/max."""

    def __init__(self, capacity: int = 8192) -> None:
        self._buf = np.zeros(int(capacity))
        self._i = 0
        self.count = 0
        self.max_all = -math.inf

    def add(self, value: float) -> None:
        self._buf[self._i] = value
        self._i = (self._i + 1) % self._buf.size
        self.count += 1
        if value > self.max_all:
            self.max_all = value

    def window(self) -> np.ndarray:
        return self._buf[: min(self.count, self._buf.size)]

    def summary(self, prefix: str, *, scale: float = 1.0) -> dict[str, float]:
        """mean/std/p50/p99 over the window, max over the whole run (NaN when empty)."""
        w = self.window()
        if w.size == 0:
            nan = float("nan")
            return {f"{prefix}_{k}": nan for k in ("mean", "std", "p50", "p99", "max")} | {
                f"{prefix}_count": 0}
        p50, p99 = np.percentile(w, [50.0, 99.0])
        return {f"{prefix}_mean": float(w.mean()) * scale, f"{prefix}_std": float(w.std()) * scale,
                f"{prefix}_p50": float(p50) * scale, f"{prefix}_p99": float(p99) * scale,
                f"{prefix}_max": float(self.max_all) * scale, f"{prefix}_count": int(self.count)}


class LoopTiming:
    """Period, deadline, latency and compute-time statistics of one node loop.

    Parameters
    ----------
    period_s : float
        Nominal loop period (0 if the loop is event driven).
    deadline_factor : float
        A tick whose period exceeds ``deadline_factor * period_s`` is a deadline miss.
    """

    def __init__(self, period_s: float, *, capacity: int = 8192, deadline_factor: float = 1.5) -> None:
        self.period_s = float(period_s)
        self.deadline_factor = float(deadline_factor)
        self.period = RingStats(capacity)
        self.latency = RingStats(capacity)
        self.compute = RingStats(capacity)
        self.deadline_misses = 0
        self._last_tick_ns: int | None = None

    def tick(self, now_ns: int) -> None:
        if self._last_tick_ns is not None:
            dt = (now_ns - self._last_tick_ns) / NS_PER_S
            self.period.add(dt)
            if self.period_s > 0 and dt > self.deadline_factor * self.period_s:
                self.deadline_misses += 1
        self._last_tick_ns = now_ns

    def as_dict(self) -> dict[str, float]:
        out: dict[str, Any] = {}
        out |= self.period.summary("period_s")
        out |= self.latency.summary("latency_s")
        out |= self.compute.summary("compute_s")
        out["deadline_misses"] = self.deadline_misses
        out["nominal_period_s"] = self.period_s
        return out


class PeriodicSchedule:
    """Absolute deadlines ``start_ns + j period_ns`` of a periodic tick, with a slip rule.

    A tick that runs late is run at once and the next deadline stays on the grid (no sample
    skipped): a short lateness is caught up. A tick more than ``slip_after_ns`` late (the host
    did not run the loop: a stall, not jitter) re-anchors the grid at that tick instead, so
    the ticks after it keep their whole period rather than following each other back to back;
    ``slips`` counts those and ``slipped_ns`` sums the wall time the grid moved.

    Parameters
    ----------
    period_ns : int
        Tick period (> 0).
    start_ns : int
        Deadline of the first tick (``time.monotonic_ns`` clock).
    slip_after_ns : int
        Lateness beyond which the grid re-anchors; 0 = never (always catch up).
    """

    def __init__(self, period_ns: int, start_ns: int, *, slip_after_ns: int = 0) -> None:
        self.period_ns = int(period_ns)
        self.next_ns = int(start_ns)
        self.slip_after_ns = int(slip_after_ns)
        self.slips = 0
        self.slipped_ns = 0

    def advance(self, now_ns: int) -> int:
        """The tick due at :attr:`next_ns` runs at ``now_ns``: set the next deadline and
        return this tick's lateness (ns, >= 0)."""
        late = max(0, int(now_ns) - self.next_ns)
        if self.slip_after_ns and late > self.slip_after_ns:
            self.slips += 1
            self.slipped_ns += late
            self.next_ns = int(now_ns) + self.period_ns
        else:
            self.next_ns += self.period_ns
        return late
