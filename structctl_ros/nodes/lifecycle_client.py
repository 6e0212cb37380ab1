"""The supervisor's calls to the managed nodes' lifecycle services: async, never blocking.

:meth:`LifecycleClient.poll` (every poll tick) asks each node ``<node>/get_state``, one
call in flight per node: a node without the service is ``absent``, one that does not
answer within ``service_timeout_s`` is ``unresponsive``. :meth:`LifecycleClient.change`
issues ONE ``<node>/change_state`` call at a time; a successful answer is observed at once
as the state the transition leads to, and the owner is asked to advance (the next
transition is chained without waiting for the poll period). A call unanswered for
``transition_timeout_s`` makes the node ``unresponsive`` (:meth:`check_timeout`).

Epochs: per node, the change_state calls issued and answered are counted; a get_state
answer to a question asked before the latest of them describes the state before that
transition and is not observed (the transition's own answer is newer).

Every answer runs under the owner's ``hot_loop.lock`` (``node.locked``), like every
executor-side callback of the supervisor.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

TRANSITION_IDS = {"configure": Transition.TRANSITION_CONFIGURE,
                  "activate": Transition.TRANSITION_ACTIVATE,
                  "deactivate": Transition.TRANSITION_DEACTIVATE}
TRANSITION_RESULT = {"configure": "inactive", "activate": "active", "deactivate": "inactive"}
#: labels of a node whose pending change_state call will never be answered
GONE = ("absent", "unresponsive")


class LifecycleClient:
    """get_state / change_state clients of the managed nodes and the calls in flight.

    Parameters
    ----------
    node : StructNode
        The supervisor (creates the clients; ``node.locked`` wraps every answer).
    names : sequence of str
        Managed node names (relative: resolved in the supervisor's namespace).
    service_timeout_s, transition_timeout_s : float
        Longest wait for a get_state / change_state answer.
    observe : callable ``(t_s, node, label)``
        A node's lifecycle state was observed (``absent`` and ``unresponsive`` included).
    failed : callable ``(node, transition, t_s, waited_s)``
        A change_state call answered with failure.
    advance : callable ``(t_s)``
        An answer changed what is known: take the next step.
    """

    def __init__(self, node, names: Sequence[str], *, service_timeout_s: float, transition_timeout_s: float,
                 observe: Callable[[float, str, str], None], failed: Callable[[str, str, float, float], None],
                 advance: Callable[[float], None]) -> None:
        self.node = node
        self.names = tuple(names)
        self.service_timeout_s = float(service_timeout_s)
        self.transition_timeout_s = float(transition_timeout_s)
        self._observed, self._failed, self._advance = observe, failed, advance
        self.get_state = {n: node.create_client(GetState, f"{n}/get_state") for n in self.names}
        self.change_state = {n: node.create_client(ChangeState, f"{n}/change_state") for n in self.names}
        self._pending_state: dict[str, tuple[Any, float]] = {}
        self._change_epoch: dict[str, int] = {n: 0 for n in self.names}
        self._state_epoch: dict[str, int] = {}
        #: ``(node, transition, future, t issued)`` of the change_state call in flight
        self.pending_change: tuple[str, str, Any, float] | None = None
        #: ``(t_s, node, transition, ok)`` of every answered change_state call
        self.transitions: list[tuple[float, str, str, bool]] = []
        self.closed = False

    @property
    def busy(self) -> bool:
        """A change_state call is in flight (the next one waits for its answer)."""
        return self.pending_change is not None

    def close(self) -> None:
        """Destroy the clients; answers still arriving are ignored."""
        self.closed = True
        for client in (*self.get_state.values(), *self.change_state.values()):
            self.node.destroy_client(client)

    # ---- get_state -------------------------------------------------------------------
    def poll(self, t: float) -> None:
        """Ask every node without a get_state call in flight for its state."""
        for node in self.names:
            pending = self._pending_state.get(node)
            if pending is not None:
                if t - pending[1] > self.service_timeout_s:
                    del self._pending_state[node]
                    self._observe(t, node, "unresponsive")
                continue
            client = self.get_state[node]
            if not client.service_is_ready():
                self._observe(t, node, "absent")
                continue
            future = client.call_async(GetState.Request())
            self._pending_state[node] = (future, t)
            self._state_epoch[node] = self._change_epoch[node]
            future.add_done_callback(self.node.locked(lambda fut, node=node: self._on_get_state(node, fut)))

    def _on_get_state(self, node: str, future) -> None:
        if self._pending_state.get(node, (None,))[0] is not future:
            return  # timed out meanwhile
        del self._pending_state[node]
        result = future.result()
        changing = self.pending_change is not None and self.pending_change[0] == node
        if changing or self._state_epoch.get(node) != self._change_epoch[node]:
            return  # asked before a transition of this node: the transition's answer is newer
        if result is not None and not self.closed:
            self._observe(time.monotonic(), node, str(result.current_state.label))
            self._advance(time.monotonic())

    def _observe(self, t: float, node: str, label: str) -> None:
        pending = self.pending_change
        if pending is not None and pending[0] == node and (
                label in GONE or (label == "unconfigured" and pending[1] != "configure")):
            # the process the call went to is gone (or was replaced): stop waiting for it
            self.node.get_logger().warning(f"{pending[1]} of {node} abandoned: node is {label}")
            self.pending_change = None
        self._observed(t, node, label)

    # ---- change_state ----------------------------------------------------------------
    def change(self, node: str, transition: str) -> bool:
        """Issue ``transition`` (configure, activate, deactivate) of ``node``; False when its
        service is not there (yet). Call only when not :attr:`busy`."""
        client = self.change_state[node]
        if not client.service_is_ready():
            return False
        request = ChangeState.Request()
        request.transition.id = TRANSITION_IDS[transition]
        future = client.call_async(request)
        self.pending_change = (node, transition, future, time.monotonic())
        self._change_epoch[node] += 1
        future.add_done_callback(self.node.locked(lambda fut: self._on_change_state(node, transition, fut)))
        return True

    def _on_change_state(self, node: str, transition: str, future) -> None:
        pending = self.pending_change
        if self.closed:
            return
        t = time.monotonic()
        result = future.result()
        ok = bool(result is not None and result.success)
        self.transitions.append((t, node, transition, ok))
        if pending is None or pending[2] is not future:
            return  # answered after the timeout: logged; the get_state poll tells the truth
        self.pending_change = None
        self._change_epoch[node] += 1
        if ok:
            self.node.get_logger().info(f"{node}: {transition} ok")
            self._observe(t, node, TRANSITION_RESULT[transition])
        else:
            self._failed(node, transition, t, t - pending[3])
            self._pending_state.pop(node, None)
        self._advance(t)

    def check_timeout(self, t: float) -> None:
        """A change_state call unanswered for ``transition_timeout_s``: the node is unresponsive."""
        pending = self.pending_change
        if pending is not None and t - pending[3] > self.transition_timeout_s:
            # an unanswered call means a dead or hung node (recoverable when it comes back);
            # during bring-up the bring-up timeout turns it into a failure
            self.pending_change = None
            self.node.get_logger().error(f"{pending[1]} of {pending[0]} not answered within "
                                         f"{self.transition_timeout_s:g} s")
            self._pending_state.pop(pending[0], None)
            self._observe(t, pending[0], "unresponsive")
