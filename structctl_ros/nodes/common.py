"""Shared machinery of the structctl_ros lifecycle nodes.

Contents: QoS profiles, message <-> array conversion with validation and drop
counters, timing statistics on preallocated ring buffers, the per-node
``/diagnostics`` publisher, the lifecycle base class :class:`StructNode` and the
process entry point :func:`main`.

QoS profiles
------------
``SENSOR_QOS`` (``sensors``, ``applied``, ``command``, ``command_array``, ``estimate``, ``truth``)
    RELIABLE, KEEP_LAST, depth ``qos_depth`` (default 100, at least 10), VOLATILE.
    Reliable because every sample matters: the recorder must store every sample of
    the run (a best-effort sample dropped by DDS under load is simply gone), and in
    lockstep the plant waits for the command answering ``y_k`` before it steps --
    a single lost ``sensors``, ``estimate`` or ``command`` message would stall the
    chain until ``lockstep_timeout_s`` and force a zero command. The depth of 100
    (0.1 s at 1 kHz) lets a briefly descheduled subscriber catch up instead of
    having reliable history overwritten. Volatile: a late-joining node must not act
    on stale samples. ``qos_reliability: best_effort`` is accepted for real-time
    experiments with hardware-like lossy links (never use it with lockstep).
``DIAGNOSTICS_QOS`` (``/diagnostics``)
    RELIABLE, KEEP_LAST depth 10, VOLATILE (the usual ``diagnostic_aggregator`` profile).
``CLOCK_QOS`` (``/clock``, lockstep only)
    RELIABLE, KEEP_LAST depth 10, VOLATILE: every simulated time step is delivered.
``LATCHED_QOS`` (``plant_done``, ``structctl/ready``)
    RELIABLE, KEEP_LAST depth 1, TRANSIENT_LOCAL: a late subscriber still learns that
    the plant is done / a node is ready.

Sampling and stamps
-------------------
Stamps carry the *sample time* ``t_k = k dt`` of the scenario (from 0), in both
real-time and lockstep modes. A command carries the stamp of the measurement it
answers, so the plant measures the sensor-to-command latency as wall time of the
command's arrival minus wall time at which that sample was published.
"""
from __future__ import annotations

import argparse
import array
import gc
import json
import math
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from structctl_ros.core.errors import ConfigError, StructCtlError

from . import cdr

#: relative: a suite under a namespace reports on ``<ns>/diagnostics`` (the root: ``/diagnostics``)
DIAGNOSTICS_TOPIC = "diagnostics"
DROP_REASONS = ("non_finite", "wrong_length", "unknown_name", "stale_stamp", "future_stamp", "malformed")
NS_PER_S = 1_000_000_000
GIL_SWITCH_INTERVAL_S = 2e-4  # HotLoop: longest wait of the hot thread for the GIL


# --------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------
def sensor_qos(depth: int = 100, reliability: str = "reliable"):
    """QoS of the data topics (see the module docstring)."""
    rel = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
    if reliability not in rel:
        raise ConfigError("qos_reliability", f"expected 'reliable' or 'best_effort', got {reliability!r}",
                          source="parameter")
    if int(depth) < 10:
        raise ConfigError("qos_depth", f"expected >= 10, got {depth}", source="parameter")
    return QoSProfile(reliability=rel[reliability], history=HistoryPolicy.KEEP_LAST,
                      depth=int(depth), durability=DurabilityPolicy.VOLATILE)


def diagnostics_qos():
    """QoS of ``/diagnostics``: reliable, keep_last 10, volatile."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=10, durability=DurabilityPolicy.VOLATILE)


def clock_qos():
    """QoS of ``/clock`` in lockstep: reliable, keep_last 10, volatile."""
    return diagnostics_qos()


def latched_qos(depth: int = 1):
    """QoS of ``plant_done`` / ``structctl/ready``: reliable, keep_last, transient_local.

    Publishers keep their one latest message (depth 1). A subscriber that hears several
    publishers on one latched topic (the plant on ``structctl/ready``) needs a deeper queue:
    with depth 1 the latched messages of nodes that became ready together overwrite each
    other before the callback takes them."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=depth, durability=DurabilityPolicy.TRANSIENT_LOCAL)


# --------------------------------------------------------------------------------------
# stamps
# --------------------------------------------------------------------------------------
def steady_clock():
    """The clock of every internal timer (readiness, start, watchdog, diagnostics period).

    Steady wall time, not the node's ROS clock: with ``use_sim_time`` the ROS clock stands
    still until ``/clock`` arrives, and ``/clock`` only exists once the plant runs, so timers
    on it would never bring the suite up. Stamps of published messages follow the node clock.
    """
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def set_stamp(stamp, ns: int) -> None:
    """Write integer nanoseconds ``ns`` (>= 0) into a builtin_interfaces/Time."""
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)


def sample_stamp_ns(k: int, dt_s: float) -> int:
    """Stamp of sample ``k``: ``round(k dt_s 1e9)`` nanoseconds (exact key for matching)."""
    return int(round(k * dt_s * NS_PER_S))


# --------------------------------------------------------------------------------------
# message <-> array
# --------------------------------------------------------------------------------------
class DropCounter:
    """Counts dropped messages per reason (:data:`DROP_REASONS`)."""

    def __init__(self) -> None:
        self.counts = {reason: 0 for reason in DROP_REASONS}

    def drop(self, reason: str) -> None:
        self.counts[reason] += 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self, prefix: str = "dropped_") -> dict[str, int]:
        out = {f"{prefix}{k}": v for k, v in self.counts.items()}
        out[f"{prefix}total"] = self.total
        return out


class ChannelDecoder:
    """Validate a JointState-like message and extract one field as an array.

    Parameters
    ----------
    names : sequence of str
        Expected channel names, in the order of the returned array.
    field : {"position", "velocity", "effort"}
        Message field holding the values.
    counter : DropCounter
        Shared drop counter of the node.

    Notes
    -----
    The message names must be the expected list in order (fast path), or a
    permutation of it (values are re-ordered by name); an empty name list is
    accepted as positional. A name that is not expected -> ``unknown_name``; a value
    count different from the expected count (or from the name count) ->
    ``wrong_length``; any NaN/inf -> ``non_finite``; a stamp not newer than the last
    accepted one -> ``stale_stamp``; a stamp later than ``now_ns`` (when given; else
    ``reference.limit_ns()`` of a shared :class:`StampReference`) -> ``future_stamp``.
    An accepted stamp advances the ``reference``.

    ``msg`` is a JointState or its serialized form (``bytes`` from a ``raw=True``
    subscription: the hot data path). Serialized messages are read in place
    (:mod:`.cdr`); their name list is compared as bytes with the expected one, and
    only decoded when it differs. Bytes that are not a readable JointState ->
    ``malformed``. After a ``non_finite`` drop, :attr:`rejected_values` holds the
    offending values.
    """

    def __init__(self, names: Sequence[str], *, field: str, counter: DropCounter,
                 reference: "StampReference | None" = None) -> None:
        self.names = tuple(str(n) for n in names)
        self.field = field
        self.counter = counter
        self.reference = reference
        self._index = {n: i for i, n in enumerate(self.names)}
        self._perm_cache: dict[tuple[str, ...], np.ndarray] = {}
        self.last_stamp_ns: int | None = None
        self.accepted = 0
        self.rejected_values: np.ndarray | None = None
        self._names_section = cdr.JointStateTemplate(self.names, field=field).names_section

    def reset(self) -> None:
        self.last_stamp_ns = None

    def _permutation(self, msg_names: tuple[str, ...]) -> np.ndarray | None:
        perm = self._perm_cache.get(msg_names)
        if perm is None:
            if any(n not in self._index for n in msg_names):
                return None
            if len(set(msg_names)) != len(msg_names):
                return None
            perm = np.array([self._index[n] for n in msg_names], dtype=np.intp)
            if len(self._perm_cache) < 16:
                self._perm_cache[msg_names] = perm
        return perm

    def _fields(self, msg) -> tuple[int, int, "tuple[str, ...] | None", Any] | None:
        """``(stamp_ns, value count, names or None when they are the expected ones,
        value source)`` of a message or its serialized form; None: malformed."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            parsed = cdr.parse_joint_state(msg)
            if parsed is None:
                try:
                    msg = deserialize_message(bytes(msg), JointState)
                except Exception:  # noqa: BLE001 - not a JointState at all
                    return None
            else:
                names = None if parsed.names_bytes() == self._names_section else parsed.names()
                return parsed.stamp_ns, parsed.count(self.field), names, parsed
        names = tuple(msg.name)
        return (stamp_to_ns(msg.header.stamp), len(getattr(msg, self.field)),
                None if names == self.names else names, msg)

    def _values(self, source) -> np.ndarray:
        if isinstance(source, cdr.ParsedJointState):
            return source.values(self.field)
        return np.array(getattr(source, self.field), dtype=np.float64)

    def decode(self, msg, *, now_ns: int | None = None) -> tuple[int, np.ndarray] | None:
        """Return ``(stamp_ns, values)`` (a fresh float64 array) or None (counted)."""
        fields = self._fields(msg)
        if fields is None:
            self.counter.drop("malformed")
            return None
        stamp, count, msg_names, source = fields
        n_expected = len(self.names)
        if count != n_expected:
            self.counter.drop("wrong_length")
            return None
        values = self._values(source)
        if msg_names is not None and len(msg_names):
            key = msg_names
            if len(key) != n_expected:
                self.counter.drop("wrong_length")
                return None
            perm = self._permutation(key)
            if perm is None:
                self.counter.drop("unknown_name")
                return None
            ordered = np.empty_like(values)
            ordered[perm] = values
            values = ordered
        if not np.all(np.isfinite(values)):
            self.rejected_values = values
            self.counter.drop("non_finite")
            return None
        if self.last_stamp_ns is not None and stamp <= self.last_stamp_ns:
            self.counter.drop("stale_stamp")
            return None
        if now_ns is None and self.reference is not None:
            now_ns = self.reference.limit_ns()
        if now_ns is not None and stamp > now_ns:
            self.counter.drop("future_stamp")
            return None
        self.last_stamp_ns = stamp
        self.accepted += 1
        if self.reference is not None:
            self.reference.accept(stamp)
        return stamp, values


class StampReference:
    """Time reference of one node's inputs: the latest stamp a message may carry.

    Stamps are sample times ``k dt`` from 0. The reference is the newest of: the last
    stamp accepted on any of the node's inputs, and the plant's ``/clock`` (lockstep,
    :meth:`observe_clock`). A stamp is acceptable up to ``reference + max_jump_periods
    dt``; in real time (``wall_advance``) the bound also grows with the wall time since the
    last acceptance (so a gap of lost samples never locks the node out). Before anything
    was accepted or seen (the first message after activation) the bound is
    ``max_first_ns``; no stamp is ever beyond ``max_first_ns`` (a sample of the run).

    Without it one far-future stamp would be accepted and every real sample after it
    dropped as stale: the loop would stop for good.
    """

    def __init__(self, dt_s: float, *, max_jump_periods: int, max_first_ns: int,
                 wall_advance: bool) -> None:
        if int(max_jump_periods) < 1:
            raise ConfigError("max_stamp_jump_periods", f"expected >= 1, got {max_jump_periods}",
                              source="parameter")
        if int(max_first_ns) < 0:
            raise ConfigError("max_first_stamp_s", f"expected >= 0, got {max_first_ns / NS_PER_S}",
                              source="parameter")
        self.jump_ns = int(round(int(max_jump_periods) * dt_s * NS_PER_S))
        self.max_first_ns = int(max_first_ns)
        self.wall_advance = bool(wall_advance)
        self.reset()

    def reset(self) -> None:
        self.ref_ns: int | None = None
        self._ref_wall_ns = 0

    def observe_clock(self, ns: int) -> None:
        """The plant's ``/clock`` (its current sample stamp)."""
        if ns <= self.max_first_ns and (self.ref_ns is None or ns > self.ref_ns):
            self.ref_ns, self._ref_wall_ns = int(ns), time.monotonic_ns()

    def accept(self, ns: int) -> None:
        if self.ref_ns is None or ns > self.ref_ns:
            self.ref_ns, self._ref_wall_ns = int(ns), time.monotonic_ns()

    def limit_ns(self) -> int:
        if self.ref_ns is None:
            return self.max_first_ns
        limit = self.ref_ns + self.jump_ns
        if self.wall_advance:
            limit += time.monotonic_ns() - self._ref_wall_ns
        return min(limit, self.max_first_ns)


def stamp_of(msg) -> int:
    """``header.stamp`` in nanoseconds of a JointState or its serialized form (-1: unreadable)."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        parsed = cdr.parse_joint_state(msg)
        return -1 if parsed is None else parsed.stamp_ns
    return stamp_to_ns(msg.header.stamp)


class JointStateEncoder:
    """Serialized JointState (``bytes`` for ``Publisher.publish``) with fixed names and one
    value field (:class:`.cdr.JointStateTemplate`); :meth:`message` gives the same as a
    message object."""

    def __init__(self, names: Sequence[str], *, field: str) -> None:
        self.template = cdr.JointStateTemplate(names, field=field)
        self.names = self.template.names
        self.field = field

    def encode(self, stamp_ns: int, values: np.ndarray) -> bytes:
        """Serialized message, shape of ``values``: ``(len(names),)``."""
        return self.template.encode(stamp_ns, values)

    def message(self, stamp_ns: int, values: np.ndarray) -> JointState:
        msg = JointState()
        msg.name = list(self.names)
        set_stamp(msg.header.stamp, stamp_ns)
        setattr(msg, self.field, array.array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes()))
        return msg


# --------------------------------------------------------------------------------------
# timing statistics
# --------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (fixes the type) and description."""

    name: str
    default: Any
    description: str


COMMON_PARAMETERS = (
    ParamSpec("config_file", "", "scenario YAML (structctl_ros config)"),
    ParamSpec("design_file", "", "design artifact JSON (structctl design)"),
    ParamSpec("rate_hz", 0.0, "sample rate; 0 = from the config; must equal the config's rate"),
    ParamSpec("lockstep", False, "deterministic lockstep with the plant (/clock = sample time)"),
    ParamSpec("run_dir", "", "directory for <node>.json final statistics (empty = none)"),
    ParamSpec("qos_depth", 100, "KEEP_LAST depth of the data topics (>= 10)"),
    ParamSpec("qos_reliability", "reliable", "data topics: reliable | best_effort"),
    ParamSpec("diagnostics_period_s", 1.0, "period of the /diagnostics status"),
    ParamSpec("min_output_subscribers", 1, "readiness: readers the node's output topic needs before "
                                           "it reports ready (e.g. 2 with a recorder)"),
    ParamSpec("sensors_topic", "sensors", "JointState: sensor readings (position)"),
    ParamSpec("applied_topic", "applied", "JointState: force applied over the interval ending at stamp"),
    ParamSpec("command_topic", "command", "JointState: actuator command (effort)"),
    ParamSpec("estimate_topic", "estimate", "JointState: state estimate (position)"),
    ParamSpec("ready_topic", "structctl/ready", "latched std_msgs/String: name of a node ready to run"),
    ParamSpec("done_topic", "plant_done", "latched std_msgs/Bool: the plant finished the run"),
    ParamSpec("realtime_priority", int(os.environ.get("STRUCTCTL_REALTIME_PRIORITY", "0") or 0),
              "opt-in SCHED_FIFO priority (1..99) of the hot loop thread and of the DDS threads; 0 = off "
              "(default from env STRUCTCTL_REALTIME_PRIORITY)"),
    ParamSpec("cpu_affinity", os.environ.get("STRUCTCTL_CPU_AFFINITY", ""),
              "opt-in CPU list of the hot loop thread, e.g. '1' or '0,1'; empty = any "
              "(default from env STRUCTCTL_CPU_AFFINITY)"),
    ParamSpec("spin_margin_us", 50, "periodic tick: busy-wait this long before each deadline"),
)


# parameters of nodes that check input stamps against a StampReference
STAMP_PARAMETERS = (
    ParamSpec("max_stamp_jump_periods", 50, "input stamps may lead the newest accepted stamp (or "
                                            "/clock) by at most this many samples (else future_stamp)"),
    ParamSpec("max_first_stamp_s", 0.0, "latest stamp accepted first after activation (no /clock "
                                        "seen yet) and ever; 0 = the config's duration"),
)


def _param_type_name(value: Any) -> str:
    return {bool: "bool", int: "int", float: "double", str: "string"}.get(type(value), type(value).__name__)


def format_usage(node_name: str, description: str, params: Iterable[ParamSpec]) -> str:
    """The ``--help`` text of a node (no ROS needed)."""
    lines = [
        f"usage: python -m structctl_ros.nodes.{node_name} [--autostart] [--ros-args ...]",
        "",
        description,
        "",
        "options:",
        "  -h, --help     show this help and exit (does not start ROS)",
        "  --autostart    configure and activate the node itself (no lifecycle manager)",
        "  --ros-args     ROS arguments, e.g. --params-file FILE, -p name:=value, -r from:=to",
        "",
        "parameters (ros__parameters):",
    ]
    for spec in params:
        lines.append(f"  {spec.name} ({_param_type_name(spec.default)}, default {spec.default!r})")
        lines.append(f"      {spec.description}")
    return "\n".join(lines)


def require_file(field: str, path: str, what: str) -> Path:
    """Path of an existing file given by parameter ``field``, else ConfigError."""
    if not path:
        raise ConfigError(field, f"is empty; expected the path of {what}", source="parameter")
    p = Path(path)
    if not p.is_file():
        raise ConfigError(field, f"file '{path}' does not exist (expected {what})", source="parameter")
    return p


def check_rate(rate_hz: float, dt_s: float) -> float:
    """Validate parameter ``rate_hz`` against the scenario sample time; returns the rate."""
    config_rate = 1.0 / dt_s
    if not math.isfinite(rate_hz) or rate_hz < 0:
        raise ConfigError("rate_hz", f"expected 0 (= config) or a positive rate, got {rate_hz}",
                          source="parameter")
    if rate_hz == 0.0:
        return config_rate
    if abs(rate_hz - config_rate) > 1e-9 * config_rate:
        raise ConfigError("rate_hz", f"{rate_hz} Hz does not match the sample rate {config_rate:g} Hz "
                          "of the config (the discrete plant and the design are built for it)",
                          source="parameter")
    return config_rate


def load_scenario_param(config_file: str):
    """Scenario of parameter ``config_file`` (ConfigError if missing or invalid)."""
    from structctl_ros.core.scenario import load_scenario

    return load_scenario(require_file("config_file", config_file, "a scenario YAML"))


def load_design_param(design_file: str, scenario):
    """Design of parameter ``design_file``, checked against ``scenario``.

    Raises
    ------
    ConfigError
        Missing file, or a design that does not fit ``scenario``
        (``core.control.artifact.check_compatible``: config hash, sample time, channels).
    """
    from structctl_ros.core.control.artifact import check_compatible, load_design

    design = load_design(require_file("design_file", design_file, "a design artifact JSON"))
    check_compatible(design, scenario, report_as="design_file", source="parameter",
                     label=f"design '{design_file}'")
    return design


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON via a temporary file + rename (readers never see a partial file)."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=True))
    os.replace(tmp, path)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


# --------------------------------------------------------------------------------------
# hot loop: data subscriptions and the periodic tick outside the rclpy executor
# --------------------------------------------------------------------------------------
def middleware_threads() -> list[int]:
    """Native ids of this process's threads that Python did not start (the DDS
    middleware's), from ``/proc/self/task``; empty where that does not exist."""
    import threading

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
    ``time.monotonic_ns`` to it. A late tick is run at once (no sample is skipped).

    Every callback and tick runs under :attr:`lock` (re-entrant); executor-side callbacks
    that touch the same state take it too.
    """

    def __init__(self, node, *, spin_margin_ns: int = 50_000, wait_cap_ns: int = 50_000_000) -> None:
        import threading

        from rclpy.node import Node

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
        self._period_ns = 0
        self._next_ns = 0
        self._tick: Callable[[], None] | None = None
        self.realtime_priority = 0
        self.cpu_affinity: set[int] = set()
        self.priority_error: str | None = None
        self.callback_errors = 0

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
    def set_periodic(self, period_s: float, tick: Callable[[], None], *, start_ns: int | None = None) -> None:
        """Call ``tick()`` at ``start_ns + j period_s`` (default: now) on the loop thread."""
        with self.lock:
            self._period_ns = int(round(period_s * NS_PER_S))
            self._next_ns = time.monotonic_ns() if start_ns is None else int(start_ns)
            self._tick = tick
        self._guard.trigger()

    def clear_periodic(self) -> None:
        with self.lock:
            self._tick = None

    # ---- thread --------------------------------------------------------------------
    def start(self) -> None:
        import threading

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
                import threading

                os.sched_setscheduler(threading.main_thread().native_id, os.SCHED_FIFO,
                                      os.sched_param(max(1, int(self.realtime_priority) - 1)))
            except (OSError, AttributeError) as exc:
                errors.append(f"SCHED_FIFO {self.realtime_priority}: {exc}")
        if errors:
            self.priority_error = "; ".join(errors)
            self.node.get_logger().warning("hot loop scheduling not applied: " + self.priority_error)

    def _run(self) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self._set_priority()
        subs = list(self._subs)
        ctx = self.node.context
        try:
            with ctx.handle:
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
            timeout = min(timeout, self._next_ns - self.spin_margin_ns - time.monotonic_ns())
        if timeout > 0:
            wait_set.clear_entities()
            for sub, _ in subs:
                wait_set.add_subscription(sub.handle)
            wait_set.add_guard_condition(self._guard.handle)
            wait_set.wait(timeout)
            if wait_set.get_ready_entities("subscription"):
                # drain every subscription: a message that arrived meanwhile (the plant's
                # ``sensors`` right after ``applied``) is served without another wait
                taken = True
                while taken:
                    taken = False
                    for sub, callback in subs:
                        taken = self._take(sub, callback) or taken
        if tick is not None and self._tick is tick:
            now = time.monotonic_ns()
            if now >= self._next_ns - self.spin_margin_ns:
                while now < self._next_ns:
                    now = time.monotonic_ns()
                self._next_ns += self._period_ns
                with self.lock:
                    if self._tick is tick:
                        self._call(tick)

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


# --------------------------------------------------------------------------------------
# lifecycle base node
# --------------------------------------------------------------------------------------
class StructNode(LifecycleNode):
    """Lifecycle node base: parameters, diagnostics, entity bookkeeping, final stats.

    Subclasses set ``NODE_NAME``, ``DESCRIPTION``, ``PARAMETERS`` and implement
    ``configure_node`` (raise :class:`StructCtlError` on bad parameters),
    ``activate_node``, ``deactivate_node``, ``stats`` and optionally ``health``.
    """

    NODE_NAME = "struct_node"
    DESCRIPTION = ""
    PARAMETERS: tuple[ParamSpec, ...] = ()

    @classmethod
    def all_parameters(cls) -> tuple[ParamSpec, ...]:
        own = {p.name for p in cls.PARAMETERS}
        return tuple(p for p in COMMON_PARAMETERS if p.name not in own) + tuple(cls.PARAMETERS)

    def __init__(self, **kwargs) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        for spec in self.all_parameters():
            self.declare_parameter(spec.name, spec.default)
        self.drops = DropCounter()
        self.failure_reason: str | None = None
        self.active = False
        self._entities: list[Any] = []
        self._ready_sent = False
        self._ready_check: Callable[[], bool] | None = None
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, diagnostics_qos())
        period = float(self.get_parameter("diagnostics_period_s").value)
        self._diag_timer = self.create_timer(period if period > 0 else 1.0, self.publish_diagnostics,
                                             clock=steady_clock())
        self._ready_pub = None
        self._ready_timer = None
        self.hot_loop = HotLoop(self)

    # ---- parameters -------------------------------------------------------------
    def p(self, name: str) -> Any:
        return self.get_parameter(name).value

    # ---- entity bookkeeping (destroyed on cleanup) --------------------------------
    def data_qos(self):
        return sensor_qos(int(self.p("qos_depth")), str(self.p("qos_reliability")))

    def make_publisher(self, msg_type, topic: str, qos=None):
        pub = self.create_publisher(msg_type, topic, qos if qos is not None else self.data_qos())
        self._entities.append(pub)
        return pub

    def make_subscription(self, msg_type, topic: str, callback, qos=None, *, hot: bool = False,
                          with_info: bool = False):
        """A subscription destroyed on cleanup; ``hot=True``: served by :attr:`hot_loop`
        (the per-sample data path; ``with_info``: ``callback(msg, info)``), else by the
        executor (latched, slow topics)."""
        qos = qos if qos is not None else self.data_qos()
        if hot:
            # JointState data arrives serialized (bytes; ChannelDecoder reads them in place)
            sub = self.hot_loop.subscribe(msg_type, topic, callback, qos, raw=msg_type is JointState,
                                          with_info=with_info)
        else:
            sub = self.create_subscription(msg_type, topic, callback, qos)
        self._entities.append(sub)
        return sub

    def make_timer(self, period_s: float, callback):
        timer = self.create_timer(period_s, callback, clock=steady_clock())
        self._entities.append(timer)
        return timer

    def locked(self, callback: Callable) -> Callable:
        """``callback`` run under :attr:`hot_loop` ``.lock`` (executor-side callbacks that
        touch state the hot loop's callbacks touch too)."""
        def run(*args, **kwargs):
            with self.hot_loop.lock:
                return callback(*args, **kwargs)
        return run

    def make_stamp_reference(self, scenario) -> "StampReference":
        """The :class:`StampReference` of this node's inputs (parameters
        :data:`STAMP_PARAMETERS`); in lockstep it follows the plant's ``/clock``."""
        from rosgraph_msgs.msg import Clock

        first_s = float(self.p("max_first_stamp_s"))
        if not (math.isfinite(first_s) and first_s >= 0):
            raise ConfigError("max_first_stamp_s", f"expected >= 0, got {first_s}", source="parameter")
        duration_ns = sample_stamp_ns(scenario.n_steps, scenario.dt_s)
        lockstep = bool(self.p("lockstep"))
        ref = StampReference(scenario.dt_s, max_jump_periods=int(self.p("max_stamp_jump_periods")),
                             max_first_ns=int(round(first_s * NS_PER_S)) if first_s > 0 else duration_ns,
                             wall_advance=not lockstep)
        if lockstep:
            self.make_subscription(Clock, "/clock", lambda msg: ref.observe_clock(stamp_to_ns(msg.clock)),
                                   clock_qos(), hot=True)
        return ref

    def _destroy_entities(self) -> None:
        from rclpy.publisher import Publisher
        from rclpy.subscription import Subscription

        self.hot_loop.stop()
        for ent in reversed(self._entities):
            if self.hot_loop.owns(ent):
                self.hot_loop.unsubscribe(ent)
            elif isinstance(ent, Publisher):
                self.destroy_publisher(ent)
            elif isinstance(ent, Subscription):
                self.destroy_subscription(ent)
            else:
                self.destroy_timer(ent)
        self._entities.clear()

    # ---- readiness ---------------------------------------------------------------
    def announce_ready_when(self, check: Callable[[], bool]) -> None:
        """Publish this node's name on ``ready_topic`` (latched) once ``check()`` holds."""
        self._ready_check = check
        self._ready_sent = False
        if self._ready_pub is None:
            self._ready_pub = self.make_publisher(String, str(self.p("ready_topic")), latched_qos())
        self._ready_timer = self.make_timer(0.02, self._poll_ready)

    def _poll_ready(self) -> None:
        if self._ready_sent or not self.active or self._ready_check is None:
            return
        if self._ready_check():
            self._ready_pub.publish(String(data=self.get_name()))
            self._ready_sent = True
            self._ready_timer.cancel()  # no executor wake-ups competing with the hot loop

    # ---- lifecycle ---------------------------------------------------------------
    def on_configure(self, state) -> TransitionCallbackReturn:
        self.failure_reason = None
        self.drops = DropCounter()
        try:
            self.configure_node()
        except StructCtlError as exc:
            return self._fail_configure(str(exc))
        except Exception as exc:  # noqa: BLE001 - any failure must fail the transition
            self.get_logger().error(traceback.format_exc())
            return self._fail_configure(f"{type(exc).__name__}: {exc}")
        self.get_logger().info("configured")
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def _fail_configure(self, reason: str) -> TransitionCallbackReturn:
        self.failure_reason = f"configure failed: {reason}"
        self.get_logger().error(self.failure_reason)
        self._destroy_entities()
        self._ready_pub = None
        self.publish_diagnostics()
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state) -> TransitionCallbackReturn:
        try:
            self._configure_hot_loop()
            with self.hot_loop.lock:
                self.activate_node()
        except Exception as exc:  # noqa: BLE001
            self.failure_reason = f"activate failed: {type(exc).__name__}: {exc}"
            self.get_logger().error(self.failure_reason)
            return TransitionCallbackReturn.FAILURE
        self.active = True
        # everything allocated so far (modules, model, design, buffers) leaves the cyclic
        # collector's generations: its passes during the run only scan per-sample garbage
        gc.collect()
        gc.freeze()
        self.hot_loop.start()
        self.get_logger().info("active")
        return TransitionCallbackReturn.SUCCESS

    def _configure_hot_loop(self) -> None:
        loop = self.hot_loop
        prio = int(self.p("realtime_priority"))
        if not 0 <= prio <= 99:
            raise ConfigError("realtime_priority", f"expected 0 (off) .. 99, got {prio}", source="parameter")
        text = str(self.p("cpu_affinity")).strip()
        try:
            cpus = {int(c) for c in text.split(",") if c.strip()}
        except ValueError:
            raise ConfigError("cpu_affinity", f"expected a comma-separated CPU list, got {text!r}",
                              source="parameter") from None
        margin = int(self.p("spin_margin_us"))
        if margin < 0:
            raise ConfigError("spin_margin_us", f"expected >= 0, got {margin}", source="parameter")
        loop.realtime_priority, loop.cpu_affinity, loop.spin_margin_ns = prio, cpus, margin * 1000

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.hot_loop.stop()
        self.deactivate_node()
        self.write_final_stats()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self.active = False
        self._destroy_entities()
        self._ready_pub = None
        self.cleanup_node()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.hot_loop.stop()
        self.write_final_stats()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self.active = False
        self.hot_loop.stop()
        self.get_logger().error("error processing; node back to unconfigured")
        self._destroy_entities()
        self._ready_pub = None
        return TransitionCallbackReturn.SUCCESS

    # ---- hooks -------------------------------------------------------------------
    def configure_node(self) -> None:
        raise NotImplementedError

    def activate_node(self) -> None:
        pass

    def deactivate_node(self) -> None:
        pass

    def cleanup_node(self) -> None:
        pass

    def stats(self) -> dict[str, Any]:
        return {}

    def on_process_exit(self) -> None:
        """Called once when the process stops (signal or shutdown), before the final stats."""

    def health(self) -> tuple[int, str]:
        """(level 0 OK / 1 WARN / 2 ERROR, message)."""
        return 0, "ok"

    # ---- reporting ---------------------------------------------------------------
    def lifecycle_label(self) -> str:
        return str(self._state_machine.current_state[1])

    def destroy_node(self) -> None:
        self.hot_loop.destroy()
        super().destroy_node()

    def full_stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {"state": self.lifecycle_label()}
        out |= self.drops.as_dict()
        if self.hot_loop.priority_error:
            out["scheduling_error"] = self.hot_loop.priority_error
        if self.hot_loop.callback_errors:
            out["callback_errors"] = self.hot_loop.callback_errors
        try:
            out |= self.stats()
        except Exception as exc:  # noqa: BLE001 - reporting must never kill the node
            out["stats_error"] = str(exc)
        return out

    def status(self) -> tuple[int, str]:
        if self.failure_reason:
            return 2, self.failure_reason
        label = self.lifecycle_label()
        if label != "active":
            return 0, label
        level, message = self.health()
        if level == 0 and self.drops.total:
            return 1, f"{message}; dropped {self.drops.total} messages"
        return level, message

    def publish_diagnostics(self) -> None:
        level, message = self.status()
        status = DiagnosticStatus(level=bytes([level]), name=self.get_fully_qualified_name(),
                                  message=message, hardware_id="structctl_ros")
        status.values = [KeyValue(key=str(k), value=_kv(v)) for k, v in self.full_stats().items()]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        try:
            self._diag_pub.publish(arr)
        except Exception:  # noqa: BLE001 - context may be shutting down
            pass

    def write_final_stats(self) -> None:
        run_dir = str(self.p("run_dir"))
        if not run_dir:
            return
        level, message = self.status()
        data = {"node": self.get_name(), "level": level, "message": message,
                "failure": self.failure_reason, "stats": self.full_stats()}
        try:
            Path(run_dir).mkdir(parents=True, exist_ok=True)
            write_json_atomic(Path(run_dir) / f"{self.get_name()}.json", data)
        except OSError as exc:
            self.get_logger().error(f"could not write final stats to {run_dir}: {exc}")


def _kv(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


# --------------------------------------------------------------------------------------
# process entry point
# --------------------------------------------------------------------------------------
def _make_executor():
    """The executor of the services, parameters and slow timers (data: :class:`HotLoop`).

    ``STRUCTCTL_EXECUTOR=events`` selects rclpy's experimental EventsExecutor. With the
    rclpy 9.1.2 PyPI wheel it dispatches nothing (no timer, no subscription callback
    ever runs), busy-spins a core and ignores SIGINT/SIGTERM -- kept only for
    experiments with other builds.
    """
    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("STRUCTCTL_EXECUTOR", "single") == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return SingleThreadedExecutor()



def split_ros_args(argv: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """``(own arguments, ["--ros-args", ...])`` of ``argv`` (default ``sys.argv[1:]``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" not in argv:
        return argv, []
    cut = argv.index("--ros-args")
    return argv[:cut], argv[cut:]

def main(node_cls: type | Sequence[type], argv: Sequence[str] | None = None, *,
         name: str | None = None, wire: Callable[[list], None] | None = None) -> int:
    """Run one node (or several: a sequence of classes, composed in one executor) here.

    ``--help`` prints the usage with all parameters and exits 0 without
    initialising ROS. ``--autostart`` configures and activates the node(s) itself.
    Everything from ``--ros-args`` on is passed to rclpy. SIGINT/SIGTERM stop the
    node(s) cleanly: the final statistics are written to ``run_dir`` before exit.
    Composed nodes keep their own names (parameters ``<node>: ros__parameters:``) and
    hot loops; topics between them stay in the process (DDS intra-process delivery)
    unless ``wire`` connects them by direct calls.
    ``wire(nodes)``, when given, is called once the nodes exist and before they are
    configured (composition: connect one node's output directly to another's input).
    """
    classes = tuple(node_cls) if isinstance(node_cls, (tuple, list)) else (node_cls,)
    name = name or classes[0].NODE_NAME
    own, ros = split_ros_args(argv)
    own = [a for a in own if a]  # launch may pass an empty argument (autostart off)
    parser = argparse.ArgumentParser(prog=f"structctl_ros.nodes.{name}", add_help=False)
    parser.add_argument("-h", "--help", action="store_true")
    parser.add_argument("--autostart", action="store_true")
    opts, unknown = parser.parse_known_args(own)
    if opts.help:
        print("\n\n".join(format_usage(name, cls.DESCRIPTION, cls.all_parameters()) for cls in classes))
        return 0
    if unknown:
        print(f"structctl_ros.nodes.{name}: unknown arguments {unknown} (use --help)", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=[f"structctl_ros.nodes.{name}"] + ros, signal_handler_options=SignalHandlerOptions.ALL)
    nodes: list[StructNode] = []
    code = 0
    try:
        executor = _make_executor()
        for cls in classes:
            nodes.append(cls())
            executor.add_node(nodes[-1])
        if wire is not None:
            wire(nodes)
        if opts.autostart:
            for node in nodes:
                for trigger in (node.trigger_configure, node.trigger_activate):
                    if trigger() != TransitionCallbackReturn.SUCCESS:
                        node.write_final_stats()
                        return 1
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001
        if rclpy.ok():
            traceback.print_exc()
            code = 1
        # else: an rclpy call raced with the signal-triggered shutdown; that is a clean stop
    finally:
        # a second Ctrl-C (a terminal signals the process group, and ros2 launch forwards one
        # more) must not interrupt the orderly stop: the final statistics are written once
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        for node in nodes:
            node.active = False
            node.hot_loop.stop()
            node.on_process_exit()
            node.write_final_stats()
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown()
    return code
