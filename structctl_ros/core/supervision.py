"""Supervision of the live node suite: a watchdog and the supervisor state machine (ROS-free).

The ROS adapter (:mod:`structctl_ros.nodes.supervisor`) feeds wall times (seconds, any
monotonic origin), decoded arrays and lifecycle labels into the objects defined here and
acts on what they return. Nothing here sleeps, reads a clock or talks to ROS.

Watchdog
--------
:class:`Watchdog` keeps the last receive time of every watched topic and node and returns
a list of *new* :class:`Fault` objects from each ``update_*`` / ``check`` call. A fault is
latched per ``(kind, source)``: it is reported once when the condition starts and cleared
(see :attr:`Watchdog.active`) when the condition is gone (a fresh message, a node back in
its expected state). Every fault carries its detection delay: the time from the last good
message of its source to the detection.

State machine
-------------
:class:`SupervisorStateMachine`::

    idle --arm--> configuring --all inactive--> armed --all active--> running
                                                  ^                      |
                                                  |  recover / arm       | fault / safe_mode
                                                  +------------------ safe_mode
    any --disarm / failed transition--> disarmed --arm--> configuring

``arm`` is refused (state unchanged) unless the design verdict is ``"stable"``; the
refusal names the offending closed-loop poles. ``safe_mode`` caused only by recoverable
faults (stale topics, lost or restarted nodes) is left automatically: once the faults
are cleared the machine goes back to ``armed`` (re-activating every node), and to
``running`` once every node is active and fresh data flows. Limit and non-finite faults
and a requested safe mode are latched: only ``arm`` leaves them.

:meth:`SupervisorStateMachine.targets` gives the lifecycle state every managed node
should be in; :func:`next_transition` says which lifecycle transition moves a node
towards it, and :func:`next_step` picks the one transition to issue now (configure /
activate strictly in the order of the managed nodes; deactivations at once).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np

from .errors import ConfigError

__all__ = ["Fault", "SignalCheck", "WatchdogConfig", "Watchdog", "LateCheckGuard", "SupervisorStateMachine",
           "Decision", "STATES", "RECOVERABLE_KINDS", "FAULT_KINDS", "ADVISORY_KINDS", "next_transition",
           "next_step", "describe_poles", "recorder_target"]

STATES = ("idle", "configuring", "armed", "running", "safe_mode", "disarmed")
FAULT_KINDS = ("stale", "displacement_limit", "force_limit", "non_finite", "node_silent",
               "node_state", "node_error", "transition_failed", "foreign_command", "foreign_publisher")
#: reported faults that never cause safe mode: the plant drops commands without authority
ADVISORY_KINDS = frozenset({"foreign_command", "foreign_publisher"})
RECOVERABLE_KINDS = frozenset({"stale", "node_silent", "node_state"})
LIFECYCLE_LABELS = ("unconfigured", "inactive", "active", "finalized", "absent", "unresponsive")
SAFE_MODE_ACTIONS = ("zero", "output_feedback")
PLANT_DONE = "plant done"   # disarm reason at the end of a run (not a fault)


@dataclass(frozen=True)
class Fault:
    """One detected fault.

    Attributes
    ----------
    kind : one of :data:`FAULT_KINDS`
    source : topic or node name
    detail : human-readable description naming the measured and the allowed value
    t_s : detection time (the caller's clock)
    delay_s : time from the last good message of ``source`` to the detection (NaN if the
        source never delivered a good message)
    """

    kind: str
    source: str
    detail: str
    t_s: float
    delay_s: float = math.nan

    @property
    def recoverable(self) -> bool:
        return self.kind in RECOVERABLE_KINDS

    def __str__(self) -> str:
        return f"{self.kind}({self.source}): {self.detail}"


@dataclass(frozen=True, kw_only=True)
class SignalCheck:
    """Limit check on the values of one topic.

    Attributes
    ----------
    quantity : "displacement" (fault kind ``displacement_limit``) or "force" (``force_limit``)
    limit : symmetric bound on ``|selection @ values|``; ``inf`` = only the finiteness check
    selection : (k, len(values)) map from message values to the checked quantity (e.g. the
        displacement rows of a state vector, or the displacement sensors); None = identity
    """

    quantity: str
    limit: float = math.inf
    selection: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.quantity not in ("displacement", "force"):
            raise ConfigError("quantity", f"expected 'displacement' or 'force', got {self.quantity!r}",
                              source="watchdog")
        if not (self.limit > 0):
            raise ConfigError("limit", f"expected > 0 (inf = none), got {self.limit!r}", source="watchdog")


@dataclass(frozen=True, kw_only=True)
class WatchdogConfig:
    """Thresholds of a :class:`Watchdog`.

    Attributes
    ----------
    period_s : nominal period of the data topics (the plant sample time)
    stale_after_periods : a watched topic without a message for longer than
        ``stale_after_periods * period_s`` is stale
    topics : names of the topics whose freshness is watched
    checks : topic -> :class:`SignalCheck` (limit and finiteness checks of the values)
    nodes : names of the nodes whose liveness is watched
    heartbeat_timeout_s : a node without a diagnostics heartbeat for longer is silent
    """

    period_s: float
    stale_after_periods: float = 100.0
    topics: tuple[str, ...] = ()
    checks: Mapping[str, SignalCheck] = field(default_factory=dict)
    nodes: tuple[str, ...] = ()
    heartbeat_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("period_s", "stale_after_periods", "heartbeat_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(name, f"expected a positive finite number, got {value!r}",
                                  source="watchdog")

    @property
    def stale_after_s(self) -> float:
        return self.stale_after_periods * self.period_s


class Watchdog:
    """Topic freshness, value limits and node liveness.

    Parameters
    ----------
    config : WatchdogConfig
    t0_s : start of supervision; a topic or node that never reports counts from here

    Notes
    -----
    State (explicit, inspectable): ``last_rx_s`` (topic -> last receive time),
    ``last_good_s`` (source -> last good message), ``last_heartbeat_s`` (node -> time),
    ``node_state`` (node -> lifecycle label), ``expected`` (node -> label it should
    have), ``active`` ((kind, source) -> Fault currently latched), ``history`` (every
    fault ever reported, in order).
    """

    def __init__(self, config: WatchdogConfig, *, t0_s: float = 0.0) -> None:
        self.config = config
        self.active: dict[tuple[str, str], Fault] = {}
        self.history: list[Fault] = []
        self.expected: dict[str, str] = {}
        self.reset(t0_s)

    def reset(self, t_s: float, *, topics: Iterable[str] | None = None) -> None:
        """Restart freshness timing at ``t_s`` (all topics, or only ``topics``).

        Clears the latched stale faults of those topics; call it when data is expected
        to (re)start flowing, e.g. once every node is active.
        """
        names = self.config.topics if topics is None else tuple(topics)
        if topics is None:
            self.start_s = float(t_s)
            self.last_rx_s: dict[str, float] = {}
            self.last_good_s: dict[str, float] = {}
            self.last_heartbeat_s: dict[str, float] = {}
            self.node_state: dict[str, str] = {}
            self._fresh_since = {name: float(t_s) for name in names}
        for name in names:
            self._fresh_since[name] = float(t_s)
            self.last_rx_s.pop(name, None)
            self.active.pop(("stale", name), None)

    # ---- helpers ---------------------------------------------------------------------
    def _raise(self, out: list[Fault], kind: str, source: str, detail: str, t_s: float,
               last_good: float | None) -> None:
        key = (kind, source)
        if key in self.active:
            return
        delay = t_s - last_good if last_good is not None else math.nan
        fault = Fault(kind, source, detail, float(t_s), float(delay))
        self.active[key] = fault
        self.history.append(fault)
        out.append(fault)

    def _clear(self, kind: str, source: str) -> None:
        self.active.pop((kind, source), None)

    def faults_of(self, kinds: Iterable[str] | None = None) -> list[Fault]:
        """Currently latched faults (optionally only of ``kinds``)."""
        wanted = None if kinds is None else set(kinds)
        return [f for (k, _), f in self.active.items() if wanted is None or k in wanted]

    def clear_latched(self) -> None:
        """Forget every latched fault (operator re-arm); the history is kept."""
        self.active.clear()

    # ---- inputs ----------------------------------------------------------------------
    def update_topic(self, t_s: float, topic: str, values: np.ndarray | None = None) -> list[Fault]:
        """A message on ``topic`` arrived at ``t_s`` with ``values`` (any length).

        Returns the new faults: ``non_finite`` (any NaN/inf value) or a limit violation of
        the topic's :class:`SignalCheck`. A good message clears the topic's stale,
        non-finite and limit faults.
        """
        out: list[Fault] = []
        t_s = float(t_s)
        self.last_rx_s[topic] = t_s
        self._clear("stale", topic)
        check = self.config.checks.get(topic)
        last_good = self.last_good_s.get(topic, self._fresh_since.get(topic, self.start_s))
        if values is not None:
            arr = np.asarray(values, dtype=np.float64).reshape(-1)
            bad = ~np.isfinite(arr)
            if bad.any():
                self._raise(out, "non_finite", topic, f"{int(bad.sum())} of {arr.size} values are "
                            f"not finite (first at index {int(np.flatnonzero(bad)[0])})", t_s, last_good)
                return out
            if check is not None and math.isfinite(check.limit):
                q = arr if check.selection is None else check.selection @ arr
                if q.size:
                    i = int(np.argmax(np.abs(q)))
                    if abs(q[i]) > check.limit:
                        kind = f"{check.quantity}_limit"
                        self._raise(out, kind, topic, f"|{check.quantity}[{i}]| = {abs(q[i]):.6g} "
                                    f"exceeds the limit {check.limit:.6g}", t_s, last_good)
                        return out
        self.last_good_s[topic] = t_s
        return out

    def update_heartbeat(self, t_s: float, node: str, *, level: int = 0, message: str = "") -> list[Fault]:
        """A diagnostics status of ``node`` (level 0 OK, 1 WARN, 2 ERROR) arrived."""
        out: list[Fault] = []
        t_s = float(t_s)
        self.last_heartbeat_s[node] = t_s
        self._clear("node_silent", node)
        if int(level) >= 2:
            self._raise(out, "node_error", node, f"reports ERROR: {message}", t_s,
                        self.last_good_s.get(node))
        else:
            self._clear("node_error", node)
            self.last_good_s[node] = t_s
        return out

    def update_node_state(self, t_s: float, node: str, label: str) -> list[Fault]:
        """The lifecycle state of ``node`` was observed (``absent``: service not available;
        ``unresponsive``: a get_state call timed out). A mismatch with :attr:`expected`
        raises ``node_state``; a match clears it."""
        out: list[Fault] = []
        self.node_state[node] = label
        want = self.expected.get(node)
        if want is None or label == want:
            self._clear("node_state", node)
            if label not in ("absent", "unresponsive"):
                self.last_good_s.setdefault(node, float(t_s))
            return out
        self._raise(out, "node_state", node, f"lifecycle state {label!r}, expected {want!r}",
                    float(t_s), self.last_good_s.get(node))
        return out

    def expect(self, node: str, label: str | None) -> None:
        """Set (or with None remove) the lifecycle state ``node`` must be in."""
        if label is None:
            self.expected.pop(node, None)
        else:
            self.expected[node] = label
        if self.expected.get(node) in (None, self.node_state.get(node)):
            self._clear("node_state", node)

    def check(self, t_s: float, *, topics: Iterable[str] | None = None,
              nodes: Iterable[str] | None = None) -> list[Fault]:
        """Periodic check at ``t_s``: stale topics (all watched, or only ``topics``) and
        silent nodes (all watched, or only ``nodes``). Returns the new faults."""
        out: list[Fault] = []
        t_s = float(t_s)
        limit = self.config.stale_after_s
        for topic in (self.config.topics if topics is None else topics):
            last = self.last_rx_s.get(topic)
            ref = last if last is not None else self._fresh_since.get(topic, self.start_s)
            age = t_s - ref
            if age > limit:
                what = "no message yet" if last is None else f"last message {age:.3g} s ago"
                self._raise(out, "stale", topic, f"{what} (> {self.config.stale_after_periods:g} periods "
                            f"= {limit:.3g} s)", t_s, ref)
        for node in (self.config.nodes if nodes is None else nodes):
            last = self.last_heartbeat_s.get(node)
            ref = last if last is not None else self.start_s
            if t_s - ref > self.config.heartbeat_timeout_s:
                what = "no diagnostics heartbeat yet" if last is None else \
                    f"last diagnostics heartbeat {t_s - ref:.3g} s ago"
                self._raise(out, "node_silent", node, f"{what} (timeout "
                            f"{self.config.heartbeat_timeout_s:g} s)", t_s, ref)
        return out

    def fresh(self, topics: Iterable[str] | None = None) -> bool:
        """True when every topic (default: all watched) delivered a good message since its
        last :meth:`reset` and none of them has a latched fault."""
        for topic in (self.config.topics if topics is None else topics):
            last = self.last_good_s.get(topic)
            if last is None or last < self._fresh_since.get(topic, self.start_s):
                return False
            if any(src == topic for (_, src) in self.active):
                return False
        return True


class LateCheckGuard:
    """Admits a periodic freshness check, or defers one that comes late.

    A checker that was itself not running (its process descheduled, its executor busy)
    cannot tell stale data from its own stall: the messages that arrived meanwhile are
    still queued behind the check (an executor runs a due timer before the queued
    subscriptions), so every topic would look silent at once. :meth:`admit` returns False
    for a check that comes more than ``max_gap_s`` after the previous one, and only once in
    a row: the next check runs whatever its timing, after the queue was taken, so a
    checker that is always late still checks every other call (a real fault is detected
    at most one check period later).

    Parameters
    ----------
    max_gap_s : float
        Largest gap (s) between two checks that still counts as on time, > 0.
    """

    def __init__(self, max_gap_s: float) -> None:
        if not (math.isfinite(max_gap_s) and max_gap_s > 0):
            raise ConfigError("max_gap_s", f"expected a finite value > 0, got {max_gap_s!r}")
        self.max_gap_s = float(max_gap_s)
        self.last_s: float | None = None
        self.deferred = 0          # checks deferred so far
        self.gap_s = 0.0           # gap before the latest check
        self.gap_max_s = 0.0       # largest gap between two checks seen
        self._deferred_last = False

    def admit(self, t_s: float) -> bool:
        """True when the check at ``t_s`` should run."""
        prev, self.last_s = self.last_s, float(t_s)
        if prev is None:
            return True
        gap = self.gap_s = self.last_s - prev
        self.gap_max_s = max(self.gap_max_s, gap)
        if gap > self.max_gap_s and not self._deferred_last:
            self._deferred_last = True
            self.deferred += 1
            return False
        self._deferred_last = False
        return True


# ------------------------------------------------------------------------------------------
# lifecycle planning
# ------------------------------------------------------------------------------------------
def next_transition(current: str, target: str) -> str | None:
    """Lifecycle transition (``configure``, ``activate``, ``deactivate``) moving a node
    from ``current`` towards ``target`` (``inactive`` / ``active``); None if there is
    nothing to do or nothing possible (absent, unresponsive, finalized)."""
    if current == target:
        return None
    if current == "unconfigured":
        return "configure"
    if current == "inactive" and target == "active":
        return "activate"
    if current == "active" and target in ("inactive", "unconfigured"):
        return "deactivate"
    return None


def next_step(order: Sequence[str], observed: Mapping[str, str],
              targets: Mapping[str, str]) -> tuple[str, str] | None:
    """The one ``(node, transition)`` to issue now, or None.

    Deactivations come first (safety: stop a controller before anything else). Then the
    nodes are brought up strictly in ``order``: a node is touched only when every node
    before it is at its target.
    """
    for node in order:
        target = targets.get(node)
        if target is not None and next_transition(observed.get(node, "absent"), target) == "deactivate":
            return node, "deactivate"
    for node in order:
        target = targets.get(node)
        if target is None:
            continue
        current = observed.get(node, "absent")
        if current == target:
            continue
        step = next_transition(current, target)
        return (node, step) if step is not None else None
    return None


def recorder_target(state: str, *, others_settled: bool, drained: bool) -> str | None:
    """Lifecycle target of a supervised recorder: first up, last down.

    ``None`` in ``idle`` (left alone); ``active`` from the first arm on, through safe mode
    (a fault is exactly what must be on record); ``inactive`` only once the machine is
    ``disarmed``, every other managed node has settled at its target (``others_settled``)
    and the recorder had time to store what is still in flight (``drained``).
    """
    if state == "idle":
        return None
    if state == "disarmed" and others_settled and drained:
        return "inactive"
    return "active"


def describe_poles(poles: Iterable[complex]) -> str:
    """``"0.1+2j, 0.1-2j"`` style list of poles (4 significant digits)."""
    parts = []
    for p in poles:
        p = complex(p)
        parts.append(f"{p.real:.4g}{p.imag:+.4g}j" if p.imag else f"{p.real:.4g}")
    return ", ".join(parts) if parts else "(none)"


# ------------------------------------------------------------------------------------------
# state machine
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Decision:
    """Answer to a request: ``accepted`` and the ``reason`` (always set)."""

    accepted: bool
    reason: str


class SupervisorStateMachine:
    """States :data:`STATES` with explicit, logged transitions.

    Parameters
    ----------
    nodes : managed node names, in bring-up order
    controller : name of the controller node (deactivated in safe mode with action ``zero``)
    safe_mode_action : "zero" or "output_feedback"

    Notes
    -----
    State: ``state``, ``reason`` (why the last transition happened), ``latched`` (safe
    mode needs an operator ``arm`` to leave), ``safe_faults`` (faults that caused safe
    mode), ``log`` (list of ``(t_s, from, to, reason)``).
    """

    def __init__(self, nodes: Sequence[str], *, controller: str = "controller",
                 safe_mode_action: str = "zero") -> None:
        if safe_mode_action not in SAFE_MODE_ACTIONS:
            raise ConfigError("safe_mode_action", f"expected one of {SAFE_MODE_ACTIONS}, got "
                              f"{safe_mode_action!r}", source="parameter")
        if len(set(nodes)) != len(nodes) or not nodes:
            raise ConfigError("managed_nodes", f"expected a non-empty list of distinct names, got "
                              f"{list(nodes)!r}", source="parameter")
        self.nodes = tuple(nodes)
        self.controller = controller
        self.safe_mode_action = safe_mode_action
        self.state = "idle"
        self.reason = "initial"
        self.latched = False
        self.safe_faults: list[Fault] = []
        self.log: list[tuple[float, str, str, str]] = []

    # ---- internals -------------------------------------------------------------------
    def _go(self, t_s: float, new: str, reason: str) -> None:
        self.log.append((float(t_s), self.state, new, reason))
        self.state, self.reason = new, reason

    # ---- requests --------------------------------------------------------------------
    def request_arm(self, t_s: float, *, verdict: str, poles: Iterable[complex] = (),
                    stability_tol: float = 0.0) -> Decision:
        """Operator (or ``auto_arm``) asks to arm. Refused unless ``verdict == "stable"``."""
        if verdict != "stable":
            bad = [p for p in np.asarray(list(poles), dtype=complex) if p.real >= -stability_tol]
            return Decision(False, f"arm refused: design verdict is {verdict!r}, expected 'stable'; "
                            f"unstable closed-loop poles (Re >= {-stability_tol:g}): {describe_poles(bad)}")
        if self.state in ("configuring", "armed", "running"):
            return Decision(True, f"already {self.state}")
        self.latched = False
        self.safe_faults = []
        if self.state == "safe_mode":
            self._go(t_s, "armed", "re-armed by request")
            return Decision(True, "re-armed: activating all nodes")
        self._go(t_s, "configuring", "arm requested")
        return Decision(True, "arming: configuring all nodes")

    def request_disarm(self, t_s: float, reason: str = "disarm requested") -> Decision:
        """Deactivate everything; allowed from every state."""
        if self.state == "disarmed":
            return Decision(True, "already disarmed")
        self.latched = False
        self._go(t_s, "disarmed", reason)
        return Decision(True, reason)

    def request_safe_mode(self, t_s: float, reason: str = "safe mode requested") -> Decision:
        """Operator safe mode (latched: only ``arm`` leaves it)."""
        if self.state in ("idle", "disarmed", "configuring"):
            return Decision(False, f"safe mode refused: nothing is running (state {self.state!r})")
        self.latched = True
        if self.state != "safe_mode":
            self._go(t_s, "safe_mode", reason)
        return Decision(True, f"safe mode ({self.safe_mode_action}): {reason}")

    # ---- events ----------------------------------------------------------------------
    def on_faults(self, t_s: float, faults: Sequence[Fault]) -> bool:
        """New faults -> safe mode (from armed, running). A failed lifecycle transition
        during bring-up (configuring, armed) -> disarmed. Returns True if the state changed."""
        if not faults:
            return False
        fatal = [f for f in faults if f.kind == "transition_failed"]
        if fatal and self.state in ("configuring", "armed"):
            self._go(t_s, "disarmed", "; ".join(str(f) for f in fatal))
            return True
        if self.state in ("armed", "running", "safe_mode"):
            self.safe_faults.extend(faults)
            if any(not f.recoverable for f in faults):
                self.latched = True
            if self.state != "safe_mode":
                self._go(t_s, "safe_mode", "; ".join(str(f) for f in faults))
                return True
        return False

    def on_nodes(self, t_s: float, observed: Mapping[str, str], *, data_fresh: bool,
                 faults_cleared: bool) -> bool:
        """Observed lifecycle states; returns True if the state changed.

        configuring -> armed when every node is inactive (or already active); armed ->
        running when every node is active and ``data_fresh``; unlatched safe mode ->
        armed when ``faults_cleared`` and every node is at its safe-mode target (the
        recovery re-activates every node).
        """
        labels = [observed.get(n, "absent") for n in self.nodes]
        if self.state == "configuring" and all(s in ("inactive", "active") for s in labels):
            self._go(t_s, "armed", "all nodes configured")
            return True
        if self.state == "armed" and all(s == "active" for s in labels) and data_fresh:
            self._go(t_s, "running", "all nodes active, fresh data")
            return True
        if self.state == "safe_mode" and not self.latched and faults_cleared:
            targets = self.targets()
            if all(observed.get(n) == targets[n] for n in self.nodes):
                kinds = sorted({f.kind for f in self.safe_faults})
                self.safe_faults = []
                self._go(t_s, "armed", f"recovering from {', '.join(kinds) or 'safe mode'}")
                return True
        return False

    # ---- outputs ---------------------------------------------------------------------
    def targets(self) -> dict[str, str]:
        """Lifecycle state each managed node should be in now (nodes absent from the dict
        are left alone)."""
        if self.state == "idle":
            return {}
        if self.state in ("configuring", "disarmed"):
            return {n: "inactive" for n in self.nodes}
        out = {n: "active" for n in self.nodes}
        if self.state == "safe_mode" and self.safe_mode_action == "zero" and self.controller in out:
            out[self.controller] = "inactive"
        return out

    @property
    def publishes_zero(self) -> bool:
        """True while the supervisor itself must publish zero commands."""
        return self.state == "safe_mode" and self.safe_mode_action == "zero"
