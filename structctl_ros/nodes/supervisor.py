"""``supervisor``: lifecycle manager, watchdog and diagnostics aggregator of the node suite.

The supervisor is itself a lifecycle node (:class:`~structctl_ros.nodes.common.StructNode`),
started with ``--autostart``: its parameters are validated in ``configure`` (a bad value
fails the transition and the process exits 1 with the reason) and it gets the common
``--help``, parameter handling and final statistics for free. Once active it manages the
other nodes; nothing manages the supervisor.

Per poll tick (``poll_period_s``) the node makes ONE pass over the core objects of
:mod:`structctl_ros.core.supervision`: observed lifecycle states (async
``<node>/get_state``) and topic / heartbeat times go into the :class:`Watchdog`; its faults
into the :class:`SupervisorStateMachine`; the machine's target states through
:func:`next_step` into at most one async ``<node>/change_state`` call (chained at once on
success, so a bring-up does not wait for the poll period). Nothing blocks the executor.
A tick that comes late (more than ``max(2 poll_period_s, stale limit / 2)`` after the
previous one: the supervisor itself was descheduled) skips its freshness checks once
(:class:`LateCheckGuard`; counted ``checks_deferred_late_tick``, largest gap
``poll_gap_s_max``): the messages that arrived meanwhile are still queued behind the tick,
and judging before taking them would call every topic stale at once.

Safe mode (``safe_mode_action``):
``zero``
    the controller is deactivated and the supervisor answers every ``sensors`` sample
    with a zero command stamped like the sample (the plant's ZOH applies it at once, in
    real time and in lockstep). Its own zero commands are not counted as controller data.
``output_feedback``
    the controller's ``law`` parameter is set to ``output_feedback`` through
    ``<controller>/set_parameters``; the previous law (from the controller's diagnostics)
    is restored when the suite is running again.

When the plant publishes ``plant_done`` the supervisor disarms (reason ``plant done``,
diagnostics level OK): the end of the run is not a stale-topic fault.

Data topics are subscribed BEST_EFFORT, depth 10: a watchdog must never exert
back-pressure on the control loop, and a sample it misses does not matter. They are served
by the node's hot loop thread (``common.HotLoop``, while active), not the rclpy executor (at
1 kHz that dispatch cost ~28 % of a core); every executor-side callback (poll tick,
services, /diagnostics, futures) runs under ``hot_loop.lock``.

``/diagnostics``: the supervisor ignores any array that contains its own status (its own
aggregated output, so no feedback loop) and re-publishes one array with its own status
(name = its fully qualified name) followed by one status per managed node (the recorder
included) named ``<supervisor>/<node>``, carrying the node's latest key/values (timing,
drops, recorded counts, ...) plus ``lifecycle_state`` and ``heartbeat_age_s``. Every node's
heartbeat is its own ``/diagnostics`` status; the recorder's faults are reported but never
cause safe mode, and it comes up first and goes down last (``recorder_target``).
"""
from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from structctl_ros.core.errors import ConfigError
from structctl_ros.core.supervision import (ADVISORY_KINDS, PLANT_DONE, Fault, LateCheckGuard, SignalCheck, SupervisorStateMachine,
                                            Watchdog, WatchdogConfig, next_step, recorder_target)

from .authority import AUTHORITY_TOPIC, AuthorityIssuer, message_gid
from .common import (DIAGNOSTICS_TOPIC, NS_PER_S, ChannelDecoder, JointStateEncoder, ParamSpec, StructNode, diagnostics_qos, latched_qos,
                     load_design_param, load_scenario_param, main as node_main, sensor_qos, stamp_of,
                     _kv)

TRANSITION_IDS = {"configure": Transition.TRANSITION_CONFIGURE,
                  "activate": Transition.TRANSITION_ACTIVATE,
                  "deactivate": Transition.TRANSITION_DEACTIVATE}
TRANSITION_RESULT = {"configure": "inactive", "activate": "active", "deactivate": "inactive"}
TOPIC_FIELDS = {"sensors": "position", "estimate": "position", "truth": "position",
                "command": "effort", "applied": "effort"}
RECENT = 20


def _now() -> float:
    return time.monotonic()


class SupervisorNode(StructNode):
    """Brings the suite up in order, watches it, falls back to safe mode, re-arms."""

    NODE_NAME = "supervisor"
    DESCRIPTION = ("Supervisor: configures/activates the managed nodes in order, watches topic "
                   "freshness, limits and node liveness, safe mode, aggregated /diagnostics.")
    PARAMETERS = (
        ParamSpec("managed_nodes", ["estimator", "controller", "plant_sim"],
                  "nodes to manage, in bring-up order"),
        ParamSpec("controller_node", "controller", "name of the controller among managed_nodes"),
        ParamSpec("auto_arm", True, "arm at activation (configure -> activate all in order)"),
        ParamSpec("safe_mode_action", "zero", "zero | output_feedback"),
        ParamSpec("watch_topics", "", "comma-separated topics (sensors, estimate, command, applied, "
                  "truth) whose freshness is watched; empty = sensors, command (+ estimate if the "
                  "estimator is managed)"),
        ParamSpec("realtime_factor", 1.0, "the plant's realtime_factor: one sample period lasts "
                  "dt / realtime_factor of wall time (the unit of stale_after_periods)"),
        ParamSpec("stale_after_periods", 100.0, "a watched topic silent for this many sample periods is stale"),
        ParamSpec("displacement_limit_m", 0.0, "limit on |displacement| (0 = off)"),
        ParamSpec("displacement_source", "sensors", "sensors (displacement channels) | truth (all DOFs)"),
        ParamSpec("force_limit_n", 0.0, "limit on |command| (0 = off)"),
        ParamSpec("heartbeat_timeout_s", 3.0, "a managed node without diagnostics for longer is silent"),
        ParamSpec("poll_period_s", 0.1, "period of get_state polling and watchdog checks"),
        ParamSpec("service_timeout_s", 2.0, "a get_state / set_parameters call unanswered for longer "
                  "fails (node unresponsive)"),
        ParamSpec("transition_timeout_s", 30.0, "a change_state call unanswered for longer -> node "
                  "unresponsive (configure loads the scenario and design: allow for it)"),
        ParamSpec("bringup_timeout_s", 60.0, "configuring/armed longer than this -> disarmed"),
        ParamSpec("truth_topic", "truth", "JointState: plant state (only read with displacement_source truth)"),
        ParamSpec("recorder_node", "", "recorder to manage as well (empty = none): brought up before, "
                  "deactivated after the managed nodes; heartbeat = its /diagnostics like every node's; "
                  "its faults are reported but never cause safe mode"),
        ParamSpec("recorder_drain_s", 3.0, "after a disarm, keep the recorder active this long once "
                  "the other nodes are inactive (messages still in flight)"),
        ParamSpec("authority_topic", AUTHORITY_TOPIC, "latched std_msgs/String: the command authority "
                  "(who may command the actuators), republished every poll tick as the heartbeat"),
        ParamSpec("authority_timeout_s", 2.0, "the plant holds zero force once the authority heartbeat "
                  "is older than this"),
        ParamSpec("exit_when_done", False, "once the run has ended (disarmed and every node settled, "
                  "or arm refused) shut this process down: exit code 0 for a healthy run (disarmed "
                  "for 'plant done', no fault), 1 otherwise (what ros2 launch waits for)"),
    )

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.sm: SupervisorStateMachine | None = None
        self.exit_code: int | None = None   # set when exit_when_done ends the process
        self._clients: list[Any] = []
        self._srv = [self.create_service(Trigger, f"~/{name}", self.locked(getattr(self, f"_srv_{name}")))
                     for name in ("arm", "disarm", "safe_mode")]

    # ---- configuration -------------------------------------------------------------
    def _positive(self, name: str) -> float:
        value = float(self.p(name))
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(name, f"expected a positive number, got {value}", source="parameter")
        return value

    def _limit(self, name: str) -> float:
        value = float(self.p(name))
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(name, f"expected >= 0 (0 = off), got {value}", source="parameter")
        return value if value > 0 else math.inf

    def configure_node(self) -> None:
        from structctl_ros.core.sim.closed_loop import physical_displacement

        sc = load_scenario_param(str(self.p("config_file")))
        self.design = load_design_param(str(self.p("design_file")), sc)
        self.scenario = sc
        nodes = [str(n) for n in self.p("managed_nodes")]
        recorder = str(self.p("recorder_node")).strip() or None
        if recorder is not None and recorder in nodes:
            raise ConfigError("recorder_node", f"{recorder!r} is also in managed_nodes {nodes}; "
                              "name the recorder only here", source="parameter")
        self.recorder_drain_s = float(self.p("recorder_drain_s"))
        if not (math.isfinite(self.recorder_drain_s) and self.recorder_drain_s >= 0):
            raise ConfigError("recorder_drain_s", f"expected >= 0, got {self.recorder_drain_s}",
                              source="parameter")
        controller = str(self.p("controller_node"))
        action = str(self.p("safe_mode_action"))
        self.sm = None
        sm = SupervisorStateMachine(nodes, controller=controller, safe_mode_action=action)
        if controller not in nodes:
            raise ConfigError("controller_node", f"{controller!r} is not in managed_nodes {nodes}",
                              source="parameter")
        if action == "output_feedback" and "output_feedback" not in self.design.gains:
            raise ConfigError("safe_mode_action", "'output_feedback' needs an output_feedback law in "
                              f"the design, which offers {sorted(self.design.gains)} (add "
                              "extra_laws: [output_feedback] to the controller config)", source="parameter")
        topics = self._watch_topics(nodes)
        source = str(self.p("displacement_source"))
        if source not in ("sensors", "truth"):
            raise ConfigError("displacement_source", f"expected 'sensors' or 'truth', got {source!r}",
                              source="parameter")
        disp_limit, force_limit = self._limit("displacement_limit_m"), self._limit("force_limit_n")
        checks = {"command": SignalCheck(quantity="force", limit=force_limit)}
        if source == "truth":
            sel = physical_displacement(sc, np.eye(sc.discrete.n_states)).T  # (n_dof, ns)
            checks["truth"] = SignalCheck(quantity="displacement", limit=disp_limit, selection=sel)
        else:
            rows = [i for i, s in enumerate(sc.sensors) if s.kind == "displacement"]
            sel = np.eye(len(sc.sensors))[rows]
            checks["sensors"] = SignalCheck(quantity="displacement", limit=disp_limit, selection=sel)
        wall_period_s = sc.dt_s / self._positive("realtime_factor")
        self.wd_config = WatchdogConfig(period_s=wall_period_s, stale_after_periods=self._positive("stale_after_periods"),
                                        topics=tuple(topics), checks=checks,
                                        nodes=tuple(nodes) + ((recorder,) if recorder else ()),
                                        heartbeat_timeout_s=self._positive("heartbeat_timeout_s"))
        self.poll_s = self._positive("poll_period_s")
        # a tick later than this cannot judge freshness before the queued messages are taken
        self.check_guard = LateCheckGuard(max(2.0 * self.poll_s, 0.5 * self.wd_config.stale_after_s))
        self.service_timeout_s = self._positive("service_timeout_s")
        self.transition_timeout_s = self._positive("transition_timeout_s")
        self.bringup_timeout_s = self._positive("bringup_timeout_s")
        self.nodes, self.controller, self.action = nodes, controller, action
        self.recorder = recorder
        self.all_nodes = ([recorder] if recorder else []) + nodes
        self._settled_since: float | None = None
        self.ns = self.get_namespace().rstrip("/")
        self.fqn = {n: f"{self.ns}/{n}" for n in self.all_nodes}
        self.by_fqn = {v: k for k, v in self.fqn.items()}
        seen = [f"{ns.rstrip('/')}/{name}" for name, ns in self.get_node_names_and_namespaces()]
        twice = sorted({n for n in [*self.fqn.values(), self.get_fully_qualified_name()] if seen.count(n) > 1})
        if twice:
            raise ConfigError("managed_nodes", f"more than one node named {', '.join(twice)} on this ROS domain "
                              "(another suite?); run each suite on its own domain (--domain-id) or namespace",
                              source="parameter")

        self.watchdog = Watchdog(self.wd_config, t0_s=_now())
        self.sm = sm
        self.observed: dict[str, str] = {n: "absent" for n in self.all_nodes}
        self.node_status: dict[str, tuple[float, DiagnosticStatus]] = {}
        self.faults: list[Fault] = []
        self.transitions: list[tuple[float, str, str, bool]] = []
        self.state_since = _now()
        self._pending_state: dict[str, tuple[Any, float]] = {}
        # per node: change_state calls issued + answered; a get_state answer issued before the
        # latest of them describes the state before that transition and is not observed
        self._change_epoch: dict[str, int] = {n: 0 for n in self.all_nodes}
        self._state_epoch: dict[str, int] = {}
        self._pending_change: tuple[str, str, Any, float] | None = None
        self._pending_param: tuple[str, Any, float] | None = None
        self._law_set: str | None = None
        self._saved_law: str | None = None
        self._last_sensor_stamp = -1
        self._last_zero_stamp = -1
        self.arm_refusal: str | None = None
        self._clients = []
        self.get_state = {n: self._client(GetState, f"{n}/get_state") for n in self.all_nodes}
        self.change_state = {n: self._client(ChangeState, f"{n}/change_state") for n in self.all_nodes}
        self.set_params = self._client(SetParameters, f"{controller}/set_parameters")

        qos = sensor_qos(10, "best_effort")
        # executor-side callbacks take the hot loop's lock: the data callbacks (hot loop
        # thread) share the watchdog and the state machine with them
        self.make_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self.locked(self._on_diagnostics),
                               diagnostics_qos())
        subscribed = set(topics) | set(checks) | {"sensors"}
        for key in sorted(subscribed):
            topic = str(self.p("truth_topic" if key == "truth" else f"{key}_topic"))
            if key == "command":   # who wrote each command matters: message info
                self.make_subscription(JointState, topic, self._on_command_data, qos, hot=True, with_info=True)
                continue
            self.make_subscription(JointState, topic, lambda msg, key=key: self._on_data(key, msg), qos,
                                   hot=True)  # per-sample data: the hot loop thread, not the executor
        names = {"sensors": [x.name for x in sc.sensors], "command": [a.name for a in sc.actuators],
                 "applied": [a.name for a in sc.actuators], "truth": list(sc.discrete.state_names),
                 "estimate": list(self.design.state_names)
                 or [f"x{i}" for i in range(self.design.n_design_states)]}
        self.decoders = {key: ChannelDecoder(names[key], field=TOPIC_FIELDS[key], counter=self.drops)
                         for key in subscribed}
        self.future_margin_ns = int(round(max(1.0, 100 * sc.dt_s) * NS_PER_S))
        self.diag_counts = {"diagnostics_ignored": 0, "diagnostics_bad_level": 0}
        self.zero_encoder = JointStateEncoder([a.name for a in sc.actuators], field="effort")
        self.zero_u = np.zeros(len(sc.actuators))
        self.pub_command = self.make_publisher(JointState, str(self.p("command_topic")))
        self.authority = AuthorityIssuer(self, command_topic=str(self.p("command_topic")),
                                         authority_topic=str(self.p("authority_topic")),
                                         controller_fqn=self.fqn[controller],
                                         timeout_s=self._positive("authority_timeout_s"), qos=latched_qos())
        self.make_subscription(Bool, str(self.p("done_topic")), self.locked(self._on_done), latched_qos())

    def _watch_topics(self, nodes: list[str]) -> list[str]:
        raw = str(self.p("watch_topics")).strip()
        if not raw:
            return ["sensors", "command"] + (["estimate"] if "estimator" in nodes else [])
        topics = [t.strip() for t in raw.split(",") if t.strip()]
        bad = [t for t in topics if t not in TOPIC_FIELDS]
        if bad:
            raise ConfigError("watch_topics", f"unknown topic(s) {bad}; expected some of "
                              f"{sorted(TOPIC_FIELDS)}", source="parameter")
        return topics

    def _client(self, srv_type, name: str):
        client = self.create_client(srv_type, name)
        self._clients.append(client)
        return client

    def cleanup_node(self) -> None:
        for client in self._clients:
            self.destroy_client(client)
        self._clients = []
        self.sm = None

    def activate_node(self) -> None:
        self.watchdog.reset(_now())
        self.make_timer(self.poll_s, self.locked(self._tick))
        if bool(self.p("exit_when_done")):
            self.make_timer(self.poll_s, self.locked(self._exit_if_done))
        if bool(self.p("auto_arm")):
            ok, reason = self._arm("auto_arm")
            if not ok:
                self.get_logger().error(reason)

    def deactivate_node(self) -> None:
        pass  # the poll timer checks self.active

    def _exit_if_done(self) -> None:
        """``exit_when_done``: shut the process down once the run has ended -- disarmed with
        every node inactive (the recorder after its drain) or unable to move (absent, failed
        configure), or the auto arm refused. Sets :attr:`exit_code`; ``main`` returns it."""
        if not self.active or self.sm is None or self.exit_code is not None:
            return
        if self.sm.state == "idle" and self.arm_refusal:
            problems = [self.arm_refusal]
        elif self.sm.state == "disarmed":
            # the end state of every node, the recorder last (after its drain)
            settled = ("inactive", "unconfigured", "finalized", "absent", "unresponsive")
            if not all(self.observed[n] in settled for n in self.all_nodes):
                return
            problems = [] if self.sm.reason == PLANT_DONE else [
                f"disarmed ({self.sm.reason}), expected {PLANT_DONE!r}"]
            if self.faults:
                problems.append(f"{len(self.faults)} fault(s), last: {self.faults[-1]}")
        else:
            return
        self.exit_code = 1 if problems else 0
        self.get_logger().info("run ended: exiting with code 0 (healthy)" if not problems else
                               f"run ended: exiting with code 1 (unhealthy: {'; '.join(problems)})")
        executor = self.executor
        if executor is not None:   # spin returns; main writes the final stats, then exits
            executor.shutdown(timeout_sec=0)

    # ---- operator requests -----------------------------------------------------------
    def _arm(self, why: str) -> tuple[bool, str]:
        d = self.sm.request_arm(_now(), verdict=self.design.stability, poles=self.design.closed_loop_poles)
        self.arm_refusal = None if d.accepted else d.reason
        if d.accepted:
            self.watchdog.clear_latched()
            self._after_request()
        return d.accepted, d.reason

    def _after_request(self) -> None:
        self._on_state_change()
        self._reconcile()
        self.publish_diagnostics()

    def _reply(self, response, ok: bool, message: str):
        response.success, response.message = bool(ok), message
        (self.get_logger().info if ok else self.get_logger().warning)(message)
        return response

    def _not_ready(self, response):
        return self._reply(response, False, "supervisor is not active (configure and activate it first)")

    def _srv_arm(self, request, response):
        if self.sm is None or not self.active:
            return self._not_ready(response)
        return self._reply(response, *self._arm("arm service"))

    def _srv_disarm(self, request, response):
        if self.sm is None or not self.active:
            return self._not_ready(response)
        d = self.sm.request_disarm(_now(), "disarm requested")
        self._after_request()
        return self._reply(response, d.accepted, d.reason)

    def _srv_safe_mode(self, request, response):
        if self.sm is None or not self.active:
            return self._not_ready(response)
        d = self.sm.request_safe_mode(_now(), "safe mode requested")
        if d.accepted:
            self._after_request()
        return self._reply(response, d.accepted, d.reason)

    # ---- inputs ----------------------------------------------------------------------
    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        if self.sm is None:
            return
        own = self.get_fully_qualified_name()
        if any(s.name == own or s.name.startswith(own + "/") for s in msg.status):
            return  # our own aggregate: never feed it back
        t = _now()
        for status in msg.status:
            node = self.by_fqn.get(status.name)
            if node is None:
                self.diag_counts["diagnostics_ignored"] += 1
                continue
            level = status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)
            if level not in (0, 1, 2, 3):
                self.diag_counts["diagnostics_bad_level"] += 1
                continue
            self.node_status[node] = (t, status)
            self._handle(self.watchdog.update_heartbeat(t, node, level=level, message=status.message))

    def _decode(self, key: str, msg: JointState) -> np.ndarray | None:
        """Validated values of ``msg`` (drops counted per reason, like every node); a
        non-finite message is dropped too, but raises the ``non_finite`` fault first."""
        before = self.drops.counts["non_finite"]
        limit = None if key == "sensors" else self._last_sensor_stamp + self.future_margin_ns
        decoded = self.decoders[key].decode(msg, now_ns=limit if self._last_sensor_stamp >= 0 else None)
        if decoded is None:
            if self.drops.counts["non_finite"] > before:
                self._handle(self.watchdog.update_topic(_now(), key, self.decoders[key].rejected_values))
            return None
        return decoded[1]

    def _on_command_data(self, msg: JointState, info) -> None:
        """A message on the command topic: the controller's is watched; one of any other
        publisher (never applied by the plant) is a fault naming its node."""
        if self.sm is None:
            return
        gid = message_gid(info)
        if self.authority.is_own(gid):
            return  # our own zero command
        if not self.authority.is_controller(gid):
            source = self.authority.node_of(gid)
            if source is None:
                return   # a publisher the graph does not name yet: judged once it does
            if self.authority.report_once(source):
                self._handle([Fault("foreign_command", source, f"commands on the command topic from {source}, "
                                    "which has no command authority (dropped by the plant)", _now(), 0.0)])
            return
        self._on_data("command", msg)

    def _authority_mode(self) -> str:
        state = self.sm.state
        if state in ("armed", "running") or (state == "safe_mode" and not self.sm.publishes_zero):
            return "armed"
        return "safe" if state == "safe_mode" else "disarmed"

    def _on_data(self, key: str, msg: JointState) -> None:
        if self.sm is None:
            return
        stamp = stamp_of(msg)
        if key == "command" and stamp <= self._last_zero_stamp:
            return  # our own zero command (or older)
        values = self._decode(key, msg)
        if values is None:
            return
        if key == "sensors":
            self._last_sensor_stamp = stamp
            if self.sm.publishes_zero and stamp > self._last_zero_stamp:
                self._last_zero_stamp = stamp
                self.pub_command.publish(self.zero_encoder.encode(stamp, self.zero_u))
            if key not in self.wd_config.topics and key not in self.wd_config.checks:
                return
        self._handle(self.watchdog.update_topic(_now(), key, values))

    def _on_done(self, msg: Bool) -> None:
        """The plant finished its run: disarm (its topics stop; that is not a fault)."""
        if self.sm is None or not msg.data or self.sm.state in ("idle", "disarmed"):
            return
        self.sm.request_disarm(_now(), PLANT_DONE)
        self._after_request()

    # ---- the poll tick: ONE pass over the core objects -------------------------------
    def _tick(self) -> None:
        if not self.active or self.sm is None:
            return
        t = _now()
        self._poll_states(t)
        faults: list[Fault] = []
        state = self.sm.state
        on_time = self.check_guard.admit(t)   # late tick: take the queued messages first
        if not on_time:
            self.get_logger().warning(f"poll tick {self.check_guard.gap_s:.3g} s after the previous one "
                                      f"(period {self.poll_s:g} s): freshness checks deferred once")
        if on_time and state in ("running", "safe_mode"):
            topics = [x for x in self.wd_config.topics if not (self.sm.publishes_zero and x == "command")]
            faults += self.watchdog.check(t, topics=topics)
        if on_time and state in ("armed", "running", "safe_mode"):
            faults += self.watchdog.check(t, topics=(), nodes=self.all_nodes)
        if state in ("configuring", "armed") and t - self.state_since > self.bringup_timeout_s:
            late = [f"{n}={self.observed[n]}" for n in self.nodes if self.observed[n] != "active"]
            faults.append(Fault("transition_failed", "supervisor", f"bring-up not finished within "
                                f"{self.bringup_timeout_s:g} s in state {state!r}: {', '.join(late) or 'no fresh data'}",
                                t, t - self.state_since))
        self.authority.refresh_graph()
        faults += [Fault("foreign_publisher", node, f"{node} publishes on the command topic without "
                         "command authority", t, 0.0) for node in self.authority.new_foreign_publishers()]
        self._handle(faults)
        self._advance(t)
        self.authority.publish(self._authority_mode())   # also the heartbeat

    def _advance(self, t: float) -> None:
        watched = [x for x in self.wd_config.topics if not (self.sm.publishes_zero and x == "command")]
        cleared = not [f for f in self.watchdog.faults_of() if f.source != self.recorder]
        changed = self.sm.on_nodes(t, self.observed, data_fresh=self.watchdog.fresh(watched),
                                   faults_cleared=cleared)
        if changed:
            self._on_state_change()
        self._reconcile()
        self._sync_law(t)

    def _handle(self, faults: list[Fault]) -> None:
        if not faults:
            return
        for f in faults:
            self.faults.append(f)
            self.get_logger().error(f"fault {f} (detected {f.delay_s:.4g} s after the last good message)")
        # a lost recorder, and commands the plant never applies (no authority), are reported,
        # but never take the structure into safe mode (else any process could)
        faults = [f for f in faults if (self.recorder is None or f.source != self.recorder)
                  and f.kind not in ADVISORY_KINDS]
        if faults and self.sm.on_faults(faults[0].t_s, faults):
            self._on_state_change()
            self._reconcile()

    def _on_state_change(self) -> None:
        t = _now()
        self.state_since = t
        state = self.sm.state
        targets = self.sm.targets()
        for n in self.nodes:
            self.watchdog.expect(n, targets.get(n) if state in ("running", "safe_mode") else None)
        if self.recorder:
            self.watchdog.expect(self.recorder, "active" if state in ("running", "safe_mode") else None)
        if state == "configuring":
            for dec in self.decoders.values():
                dec.reset()  # a new run (restarted plant) starts its stamps at 0 again
        if state == "armed":
            self.watchdog.reset(t, topics=self.wd_config.topics)
        if state == "safe_mode":
            if self.sm.publishes_zero:
                self.watchdog.reset(t, topics=["command"])
            elif self._saved_law is None:
                self._saved_law = self._controller_law() or self.design.default_law
        self.get_logger().info(f"state {state}: {self.sm.reason}")
        self.publish_diagnostics()

    # ---- lifecycle calls -------------------------------------------------------------
    def _poll_states(self, t: float) -> None:
        for node in self.all_nodes:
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
            future.add_done_callback(self.locked(lambda fut, node=node: self._on_get_state(node, fut)))

    def _on_get_state(self, node: str, future) -> None:
        if self._pending_state.get(node, (None,))[0] is not future:
            return  # timed out meanwhile
        del self._pending_state[node]
        result = future.result()
        changing = self._pending_change is not None and self._pending_change[0] == node
        if changing or self._state_epoch.get(node) != self._change_epoch[node]:
            return  # asked before a transition of this node: the transition's answer is newer
        if result is not None and self.sm is not None:
            self._observe(_now(), node, str(result.current_state.label))
            self._advance(_now())

    def _observe(self, t: float, node: str, label: str) -> None:
        if label != "active" and node == self.controller:
            self._law_set = None  # a restarted controller comes back with its own law
        self.observed[node] = label
        pending = self._pending_change
        if pending is not None and pending[0] == node and (
                label in ("absent", "unresponsive") or (label == "unconfigured" and pending[1] != "configure")):
            # the process the call went to is gone (or was replaced): stop waiting for it
            self.get_logger().warning(f"{pending[1]} of {node} abandoned: node is {label}")
            self._pending_change = None
        self._handle(self.watchdog.update_node_state(t, node, label))

    def _reconcile(self) -> None:
        if self._pending_change is not None or self.sm is None:
            return
        step = next_step(self.all_nodes, self.observed, self._targets())
        if step is None:
            return
        node, transition = step
        client = self.change_state[node]
        if not client.service_is_ready():
            return
        request = ChangeState.Request()
        request.transition.id = TRANSITION_IDS[transition]
        future = client.call_async(request)
        self._pending_change = (node, transition, future, _now())
        self._change_epoch[node] += 1
        future.add_done_callback(self.locked(lambda fut: self._on_change_state(node, transition, fut)))

    def _targets(self) -> dict[str, str]:
        """The state machine's targets plus the recorder's (first up, last down)."""
        targets = self.sm.targets()
        if not self.recorder:
            return targets
        t = _now()
        settled = all(self.observed.get(n) == targets.get(n) for n in self.nodes)
        if not settled:
            self._settled_since = None
        elif self._settled_since is None:
            self._settled_since = t
        drained = self._settled_since is not None and t - self._settled_since >= self.recorder_drain_s
        want = recorder_target(self.sm.state, others_settled=settled, drained=drained)
        if want is not None:
            targets[self.recorder] = want
        return targets

    def _on_change_state(self, node: str, transition: str, future) -> None:
        pending = self._pending_change
        if self.sm is None:
            return
        t = _now()
        result = future.result()
        ok = bool(result is not None and result.success)
        self.transitions.append((t, node, transition, ok))
        if pending is None or pending[2] is not future:
            return  # answered after the timeout: logged; the get_state poll tells the truth
        self._pending_change = None
        self._change_epoch[node] += 1
        if ok:
            self.get_logger().info(f"{node}: {transition} ok")
            self._observe(t, node, TRANSITION_RESULT[transition])
        else:
            last = self.node_status.get(node)
            why = f": {last[1].message}" if last is not None and last[1].level[0] >= 2 else ""
            self._handle([Fault("transition_failed", node, f"{transition} of {node} failed{why}", t,
                                t - pending[3])])
            self._pending_state.pop(node, None)
        self._advance(t)

    def _check_pending_change(self, t: float) -> None:
        pending = self._pending_change
        if pending is not None and t - pending[3] > self.transition_timeout_s:
            # an unanswered call means a dead or hung node (recoverable when it comes back);
            # during bring-up the bring-up timeout turns it into a failure
            self._pending_change = None
            self.get_logger().error(f"{pending[1]} of {pending[0]} not answered within "
                                    f"{self.transition_timeout_s:g} s")
            self._pending_state.pop(pending[0], None)
            self._observe(t, pending[0], "unresponsive")

    # ---- controller law (safe_mode_action output_feedback) ---------------------------
    def _controller_law(self) -> str | None:
        entry = self.node_status.get(self.controller)
        if entry is None:
            return None
        return next((kv.value for kv in entry[1].values if kv.key == "law"), None)

    def _desired_law(self) -> str | None:
        if self.sm.state == "safe_mode" and self.action == "output_feedback":
            return "output_feedback"
        if self.sm.state == "running" and self._saved_law is not None:
            return self._saved_law
        return None

    def _sync_law(self, t: float) -> None:
        self._check_pending_change(t)
        pending = self._pending_param
        if pending is not None:
            if t - pending[2] > self.service_timeout_s:
                self._pending_param = None
            return
        want = self._desired_law()
        if want is None or want == self._law_set or self.observed.get(self.controller) != "active":
            return
        if not self.set_params.service_is_ready():
            return
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=want)
        future = self.set_params.call_async(SetParameters.Request(parameters=[Parameter(name="law", value=value)]))
        self._pending_param = (want, future, t)
        future.add_done_callback(self.locked(lambda fut: self._on_set_law(want, fut)))

    def _on_set_law(self, want: str, future) -> None:
        self._pending_param = None
        result = future.result()
        ok = result is not None and all(r.successful for r in result.results)
        if ok:
            self._law_set = want
            self.get_logger().info(f"controller law set to {want!r}")
            if self.sm is not None and self.sm.state == "running" and want == self._saved_law:
                self._saved_law = None
        else:
            reason = "; ".join(r.reason for r in result.results) if result is not None else "no answer"
            self._handle([Fault("transition_failed", self.controller,
                                f"setting law {want!r} failed: {reason}", _now())])

    # ---- reporting -------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        if self.sm is None:
            return {}
        recent = self.faults[-RECENT:]
        delays = [f.delay_s for f in self.faults if math.isfinite(f.delay_s)]
        out: dict[str, Any] = {
            "supervisor_state": self.sm.state, "state_reason": self.sm.reason,
            "safe_mode_action": self.action, **self.diag_counts,
            "faults_active": len(self.watchdog.active), "faults_total": len(self.faults),
            "checks_deferred_late_tick": self.check_guard.deferred,
            "poll_gap_s_max": self.check_guard.gap_max_s,
            "detection_delay_s_max": max(delays) if delays else float("nan"),
            "faults": json.dumps([{"kind": f.kind, "source": f.source, "detail": f.detail,
                                   "t_s": f.t_s, "delay_s": f.delay_s} for f in recent]),
            "transitions": json.dumps([{"t_s": t, "node": n, "transition": tr, "ok": ok}
                                       for (t, n, tr, ok) in self.transitions[-50:]]),
            "state_log": json.dumps([{"t_s": t, "from": a, "to": b, "reason": r}
                                     for (t, a, b, r) in self.sm.log[-50:]]),
        }
        if self.arm_refusal:
            out["arm_refusal"] = self.arm_refusal
        for n in self.all_nodes:
            out[f"lifecycle_{n}"] = self.observed[n]
        return out

    def health(self) -> tuple[int, str]:
        if self.sm is None:
            return 0, "not configured"
        msg = f"{self.sm.state}: {self.sm.reason}"
        if self.arm_refusal:
            return 2, self.arm_refusal
        if self.sm.state == "safe_mode":
            return (2 if self.sm.latched else 1), msg
        if self.sm.state == "disarmed" and self.sm.reason not in ("disarm requested", PLANT_DONE):
            return 2, msg
        return 0, msg

    def _node_statuses(self) -> list[DiagnosticStatus]:
        out = []
        own = self.get_fully_qualified_name()
        t = _now()
        for n in self.all_nodes:
            entry = self.node_status.get(n)
            status = DiagnosticStatus(name=f"{own}/{n}", hardware_id="structctl_ros")
            extra = [KeyValue(key="lifecycle_state", value=self.observed[n])]
            if entry is None:
                status.level, status.message = DiagnosticStatus.STALE, "no diagnostics received"
            else:
                rx, src = entry
                status.level, status.message = src.level, src.message
                extra.append(KeyValue(key="heartbeat_age_s", value=_kv(t - rx)))
                extra += list(src.values)
            status.values = extra
            out.append(status)
        return out

    def publish_diagnostics(self) -> None:
        with self.hot_loop.lock:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        level, message = self.status()
        own = DiagnosticStatus(level=bytes([level]), name=self.get_fully_qualified_name(),
                               message=message, hardware_id="structctl_ros")
        own.values = [KeyValue(key=str(k), value=_kv(v)) for k, v in self.full_stats().items()]
        arr = DiagnosticArray(status=[own] + (self._node_statuses() if self.sm is not None else []))
        arr.header.stamp = self.get_clock().now().to_msg()
        try:
            self._diag_pub.publish(arr)
        except Exception:  # noqa: BLE001 - context may be shutting down
            pass


def main(argv=None) -> int:
    """Entry point: ``python -m structctl_ros.nodes.supervisor``; with ``exit_when_done`` the
    exit code says whether the run was healthy."""
    nodes: list[SupervisorNode] = []
    code = node_main(SupervisorNode, argv, wire=nodes.extend)
    return code or next((n.exit_code for n in nodes if n.exit_code), 0)


if __name__ == "__main__":
    raise SystemExit(main())
