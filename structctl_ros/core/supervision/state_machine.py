"""The supervisor state machine and the lifecycle planning of the managed nodes (ROS-free).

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

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.supervision.watchdog import Fault

__all__ = ["SupervisorStateMachine", "Decision", "STATES", "LIFECYCLE_LABELS", "SAFE_MODE_ACTIONS", "PLANT_DONE",
           "next_transition", "next_step", "recorder_target", "describe_poles"]

STATES = ("idle", "configuring", "armed", "running", "safe_mode", "disarmed")
LIFECYCLE_LABELS = ("unconfigured", "inactive", "active", "finalized", "absent", "unresponsive")
SAFE_MODE_ACTIONS = ("zero", "output_feedback")
PLANT_DONE = "plant done"   # disarm reason at the end of a run (not a fault)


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
