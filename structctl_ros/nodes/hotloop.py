"""The hot loop: a node's data subscriptions and periodic tick, served outside the rclpy executor."""
from __future__ import annotations

import os
import sys
import threading
import time
import traceback
from typing import Any, Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from .stamps import NS_PER_S
from .timing import PeriodicSchedule

GIL_SWITCH_INTERVAL_S = 2e-4  # longest wait of the hot thread for the GIL


def middleware_threads() -> list[int]:
    """Native ids of this process's threads that Python did not start (the DDS
    middleware's), from ``/proc/self/task``; empty where that does not exist."""
    ours = {t.native_id for t in threading.enumerate()}
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []
    return [t for t in tids if t not in ours]


def helper_node_name(node_name: str) -> str:
    """Name of the hidden companion node that holds ``node_name``'s data subscriptions."""
    return f"_{node_name}_rt"


class HotLoop:
    """A dedicated thread serving a node's data subscriptions and an optional periodic tick.

    rclpy's executor rebuilds a wait set over *every* entity of the node (lifecycle and
    parameter services, timers, ...) and dispatches through coroutines for each message
    (several hundred microseconds per callback here). The hot loop waits on a wait set
    holding only the data subscriptions (created on a hidden companion node ``_<name>_rt`` in the
    same namespace that no executor spins), takes each message and calls its callback
    directly; services, parameters and slow timers stay on the executor thread.

    A periodic tick (``set_periodic``) runs on absolute deadlines ``t0 + j period``: the
    wait set waits until ``spin_margin_ns`` before the deadline, then the thread spins on
    ``time.monotonic_ns`` to it. A late tick is run at once (no sample is skipped); one later
    than ``slip_after_s`` re-anchors the deadlines (:class:`~.timing.PeriodicSchedule`).

    Every callback and tick runs under :attr:`lock` (re-entrant); executor-side callbacks
    that touch the same state take it too.

    ``backlog_done``: when set, the messages the subscriptions queued while the loop was
    stopped (the node configured but not yet active, or deactivated) are delivered first, at
    :meth:`start`, with :attr:`in_backlog` true, and then ``backlog_done()`` is called: a
    controller (re)activated while the plant runs checks and counts every queued sample but
    answers only the newest it accepted, not a reliable queue of samples the plant has long
    passed (each such command would arrive hundreds of milliseconds late).
    """

    def __init__(self, node, *, spin_margin_ns: int = 50_000, wait_cap_ns: int = 50_000_000) -> None:
        self.node = node
        self.lock = threading.RLock()
        # hidden (leading '_') and deaf to the process's ROS arguments: launch's ``__node:=`` and a
        # user's remaps are meant for the node, so topics are resolved through the node (subscribe)
        self.helper = Node(helper_node_name(node.get_name()), namespace=node.get_namespace(),
                           context=node.context, start_parameter_services=False, enable_rosout=False,
                           use_global_arguments=False)
        self._guard = self.helper.create_guard_condition(lambda: None)
        self._subs: list[tuple[Any, Callable[[Any], None]]] = []
        self._with_info: set[int] = set()
        self._thread: Any = None
        self._running = False
        self.spin_margin_ns = int(spin_margin_ns)
        self.wait_cap_ns = int(wait_cap_ns)
        self.schedule = PeriodicSchedule(1, 0)
        self._tick: Callable[[], None] | None = None
        self.realtime_priority = 0
        self.cpu_affinity: set[int] = set()
        self.priority_error: str | None = None
        self.callback_errors = 0
        self.backlog_done: Callable[[], None] | None = None
        self.in_backlog = False

    # ---- entities ------------------------------------------------------------------
    def subscribe(self, msg_type, topic: str, callback, qos, *, raw: bool = False, with_info: bool = False):
        """Subscribe on the helper to ``topic`` as the node resolves it (namespace, remaps).

        ``with_info``: ``callback(msg, info)`` with the message info (``info['publisher_gid']``:
        who wrote it), else ``callback(msg)``."""
        resolved = self.node.resolve_topic_name(topic)
        sub = self.helper.create_subscription(msg_type, resolved, callback, qos, raw=raw)
        if with_info:
            self._with_info.add(id(sub))
        self._subs.append((sub, callback))
        return sub

    def owns(self, entity) -> bool:
        return any(entity is sub for sub, _ in self._subs)

    def unsubscribe(self, sub) -> None:
        self._subs = [(s, cb) for s, cb in self._subs if s is not sub]
        self._with_info.discard(id(sub))
        self.helper.destroy_subscription(sub)

    # ---- periodic tick -------------------------------------------------------------
    def set_periodic(self, period_s: float, tick: Callable[[], None], *, start_ns: int | None = None,
                     slip_after_s: float = 0.0) -> None:
        """Call ``tick()`` at ``start_ns + j period_s`` (default: now) on the loop thread; a
        tick more than ``slip_after_s`` late re-anchors those deadlines (0 = never)."""
        with self.lock:
            self.schedule = PeriodicSchedule(int(round(period_s * NS_PER_S)),
                                             time.monotonic_ns() if start_ns is None else int(start_ns),
                                             slip_after_ns=int(round(slip_after_s * NS_PER_S)))
            self._tick = tick
        self._guard.trigger()

    def clear_periodic(self) -> None:
        with self.lock:
            self._tick = None

    # ---- thread --------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        # the executor thread must hand the GIL to this one within 200 us, not 5 ms
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL_S))
        self._running = True
        self._thread = threading.Thread(target=self._run, name=f"{self.node.get_name()}_hot", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        thread, self._thread = self._thread, None
        self._running = False
        self.clear_periodic()
        if thread is not None:
            try:
                self._guard.trigger()
            except Exception:  # noqa: BLE001 - context already shut down
                pass
            thread.join(timeout=5.0)

    def destroy(self) -> None:
        self.stop()
        try:
            self.helper.destroy_node()
        except Exception:  # noqa: BLE001
            pass

    def _set_priority(self) -> None:
        """Opt-in scheduling of this thread (``os.sched_*`` with pid 0 act on the caller)."""
        self.priority_error = None
        errors = []
        if self.cpu_affinity:
            try:
                os.sched_setaffinity(0, self.cpu_affinity)
            except (OSError, AttributeError, ValueError) as exc:
                errors.append(f"affinity {sorted(self.cpu_affinity)}: {exc}")
        if self.realtime_priority > 0:
            try:
                param = os.sched_param(int(self.realtime_priority))
                os.sched_setscheduler(0, os.SCHED_FIFO, param)
                # the middleware's threads (DDS receive/listener) hand every message to this
                # thread: they get the same policy, else a time-shared thread sits in the data path
                for tid in middleware_threads():
                    os.sched_setscheduler(tid, os.SCHED_FIFO, param)
                # the executor thread shares the GIL with this one: preempted by a
                # time-shared process while holding it, it would stall this thread (priority
                # inversion); it runs FIFO too, below the data path
                os.sched_setscheduler(threading.main_thread().native_id, os.SCHED_FIFO,
                                      os.sched_param(max(1, int(self.realtime_priority) - 1)))
            except (OSError, AttributeError) as exc:
                errors.append(f"SCHED_FIFO {self.realtime_priority}: {exc}")
        if errors:
            self.priority_error = "; ".join(errors)
            self.node.get_logger().warning("hot loop scheduling not applied: " + self.priority_error)

    def _run(self) -> None:
        self._set_priority()
        subs = list(self._subs)
        ctx = self.node.context
        try:
            with ctx.handle:
                if self.backlog_done is not None:
                    self._deliver_backlog(subs)
                wait_set = _rclpy.WaitSet(len(subs), 1, 0, 0, 0, 0, ctx.handle)
                while self._running and ctx.ok():
                    self._wait(wait_set, subs)
        except Exception:  # noqa: BLE001 - context torn down under us: stop quietly
            if self._running and ctx.ok():
                self.node.get_logger().error("hot loop: " + traceback.format_exc())

    def _wait(self, wait_set, subs) -> None:
        tick = self._tick
        timeout = self.wait_cap_ns
        if tick is not None:
            timeout = min(timeout, self.schedule.next_ns - self.spin_margin_ns - time.monotonic_ns())
        if timeout > 0:
            wait_set.clear_entities()
            for sub, _ in subs:
                wait_set.add_subscription(sub.handle)
            wait_set.add_guard_condition(self._guard.handle)
            wait_set.wait(timeout)
            ready = wait_set.get_ready_entities("subscription")
            if ready:
                # drain the subscriptions the wait set found ready, in their order (the
                # plant's ``applied`` before its ``sensors``); one that became ready meanwhile
                # makes the next wait return at once. Trying every subscription until none
                # has a message would cost a ``take`` (~10 us) per subscription and wake-up
                # for nothing.
                for sub, callback in subs:
                    if sub.handle.pointer in ready:
                        while self._take(sub, callback):
                            pass
        if tick is not None and self._tick is tick:
            now = time.monotonic_ns()
            schedule = self.schedule
            if now >= schedule.next_ns - self.spin_margin_ns:
                while now < schedule.next_ns:
                    now = time.monotonic_ns()
                schedule.advance(now)
                with self.lock:
                    if self._tick is tick:
                        self._call(tick)

    def _deliver_backlog(self, subs) -> None:
        """Every queued message with :attr:`in_backlog` set, then ``backlog_done()``."""
        with self.lock:
            self.in_backlog = True
            try:
                for sub, callback in subs:
                    while self._take(sub, callback):
                        pass
            finally:
                self.in_backlog = False
            self._call(self.backlog_done)

    def _take(self, sub, callback) -> bool:
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
        if taken is None:
            return False
        with self.lock:
            if id(sub) in self._with_info:
                self._call(callback, taken[0], taken[1])
            else:
                self._call(callback, taken[0])
        return True

    def _call(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - one bad callback must not stop the loop
            if not (self._running and self.node.context.ok()):
                return  # a publish raced with the shutdown (Ctrl-C): a clean stop, not an error
            self.callback_errors += 1
            self.node.get_logger().error(traceback.format_exc())
