"""``controller``: the command half of the design's ``core.sim.ControllerRuntime`` as a node.

Every law of the design is built at configure time. Parameter ``law`` selects one; it
can be changed at run time (``ros2 param set /controller law imsc``). A switch is
applied at a sample boundary: on the first message of a sample newer than the last one
answered. State-feedback laws read ``estimate``; direct output feedback reads
``sensors`` (so it runs without the estimator). The command ``u_k =
saturation(law.update(t_k, signal_k))`` (``ControllerRuntime.command``, the same
step as the offline ``core.sim.closed_loop``) is published on ``command`` (JointState effort, stamp
of the answered measurement) and mirrored on ``command_array_topic`` (Float64MultiArray;
empty = off). A failed update (exception or non-finite command) publishes a zero
command, is counted (``update_failures``) and reported in diagnostics. Input stamps are
checked against the node's ``StampReference`` (:mod:`.stamps`; far-future -> ``future_stamp``);
the samples its input skipped (lost, or dropped as stale when they came out of order) are
counted (``input_samples_skipped``). Stats also give the peak and RMS of the commands sent
per actuator (``command_peak_n``, ``command_rms_n``).

``final_zero_command`` (hardware mode): on deactivation the controller publishes one zero
command (stamped like the last sample it answered) and a zero ``command_array``, so that a
rig that holds the last command it got (a ros2_control ``forward_command_controller``) is
left at zero force.

Units: ``command`` and ``command_array`` carry the rig's actuator units and ``sensors`` (read
by output feedback) its sensor units when the config calibrates the channels
(``SI = scale * (raw - offset)``, :class:`~structctl_ros.core.model.channels.Calibration`; a
zero force is ``raw = offset``); the law computes in SI. ``estimate``, ``reference`` and the
stats (``command_peak_n``, ``command_rms_n``) stay SI.

Reference (tracking laws): a ``sensor_msgs/JointState`` on ``reference_topic`` (``name`` the
tracked sensors, ``position`` the values) is the new set point of every tracking law of the
design (``ControllerRuntime.set_reference``), from the next sample on; the newest message
wins whatever its stamp (counted ``reference_updates``; a malformed one is dropped). Without
one the laws follow the design's reference schedule (``controller.reference``), as offline.

Device force (a semi-active device, ``actuators[i].device``: the clipped-optimal law, whose
command is the MR damper's voltage): the laws that measure the device force get ``f_k`` from the
plant's ``device_force`` topic before they answer sample ``k``; a sample whose force has not yet
arrived is answered when it does (:class:`~.device_force.DeviceForceInput`).

Local estimate input (composition, ``nodes.composed``): with
:attr:`ControllerNode.local_estimate_input` set before configure, no subscription on
``estimate_topic`` is created; the estimator of the same process calls
:meth:`ControllerNode.on_local_estimate` with every estimate instead (the same sample
logic as a message on ``estimate``, without the DDS hop). Stats: ``estimate_source``
(``local`` / ``topic``).
"""
from __future__ import annotations

import array
import time

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from structctl_ros.core.errors import ConfigError

from .authority import AUTHORITY_POLICIES, AUTHORITY_TOPIC, AuthorityGate
from .base import StructNode
from .codecs import ChannelDecoder, JointStateEncoder, rig_calibrations
from .device_force import DeviceForceInput
from .entry import main as node_main
from .params import STAMP_PARAMETERS, ParamSpec, load_design_param, load_scenario_param
from .qos import COMMAND_QOS_RELIABILITY, command_qos, latched_qos, sensor_qos
from .stamps import NS_PER_S
from .timing import LoopTiming

class ControllerNode(StructNode):
    """Control law between ``estimate`` (or ``sensors``) and ``command``."""

    NODE_NAME = "controller"
    DESCRIPTION = ("Controller: u_k = saturation(law(xhat_k or y_k)), published with the stamp of "
                   "the measurement it answers; law switchable at run time.")
    PARAMETERS = (
        ParamSpec("law", "", "control law of the design (a name of core.control.registry: lqr, imsc, tracking, "
                             "on_off, ...); empty = the design's default; settable at run time"),
        ParamSpec("command_array_topic", "", "std_msgs/Float64MultiArray mirror of the command (empty = off)"),
        ParamSpec("command_authority", "supervisor", "supervisor: deactivate when the supervisor's authority "
                  "heartbeat is lost after arming this controller; any: no supervisor",
                  choices=AUTHORITY_POLICIES),
        ParamSpec("authority_topic", AUTHORITY_TOPIC, "latched std_msgs/String: the supervisor's command authority"),
        ParamSpec("reference_topic", "reference", "sensor_msgs/JointState: a new set point of the design's "
                  "tracking laws (name: tracked sensors, position: values), from the next sample on; empty = off"),
        ParamSpec("final_zero_command", False, "on deactivation publish a zero command (and command_array): a "
                  "rig that holds the last command is left at zero force (hardware mode)"),
        COMMAND_QOS_RELIABILITY,
        *STAMP_PARAMETERS,
    )

    #: Set by a composition before configure (``nodes.composed``): the estimate comes from
    #: :meth:`on_local_estimate` calls of an estimator in this process, and no subscription
    #: on ``estimate_topic`` is created. Default False: the estimate is read from the topic.
    local_estimate_input: bool = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.runtime = None   # ControllerRuntime (laws + saturation), set at configure
        # activated while the plant runs (a restart, a re-arm): answer the newest sample only
        self.hot_loop.backlog_done = self._answer_backlog
        self.add_on_set_parameters_callback(self._on_set_parameters)

    @property
    def law(self):
        """The active runtime law (``name``, ``signal``, ``update(t_s, signal)``)."""
        return self.runtime.law

    # ---- configuration -------------------------------------------------------------
    def configure_node(self) -> None:
        from structctl_ros.core.sim.controller_runtime import ControllerRuntime

        sc = load_scenario_param(str(self.p("config_file")))
        design = load_design_param(str(self.p("design_file")), sc)
        try:
            runtime = ControllerRuntime.from_design(design, law=str(self.p("law")) or None,
                                                    saturation_n=sc.saturation_n, with_estimator=False)
        except ConfigError as exc:
            raise ConfigError(exc.field, exc.problem, source="parameter") from None
        if str(self.p("law")) != runtime.law.name:
            # ``law`` always names the law that runs (``ros2 param get`` shows it, not '')
            self.runtime = None   # the switch callback ignores this write
            self.set_parameters([Parameter("law", Parameter.Type.STRING, runtime.law.name)])
        self.runtime = runtime
        names_u = [a.name for a in sc.actuators]
        names_y = [s.name for s in sc.sensors]
        state_names = list(design.state_names) or [f"x{i}" for i in range(design.n_design_states)]
        self.stamp_ref = self.make_stamp_reference(sc)  # estimate and sensors: one sample clock
        cal_y, cal_u = rig_calibrations(sc)
        self.decoders = {
            "state": ChannelDecoder(state_names, field="position", counter=self.drops, reference=self.stamp_ref),
            "output": ChannelDecoder(names_y, field="position", counter=self.drops, reference=self.stamp_ref,
                                     calibration=cal_y),
        }
        self.encoder = JointStateEncoder(names_u, field="effort", calibration=cal_u)
        self.zero_u = np.zeros(len(names_u))
        self.pub = self.make_publisher(JointState, str(self.p("command_topic")), command_qos(self))
        topic = str(self.p("command_array_topic"))
        self.pub_array = self.make_publisher(Float64MultiArray, topic, command_qos(self)) if topic else None
        self.array_msg = Float64MultiArray()
        self.local_input = bool(self.local_estimate_input)  # fixed until the next configure
        self.n_states = len(state_names)
        self.sub_x = (None if self.local_input else
                      self.make_subscription(JointState, str(self.p("estimate_topic")),
                                             lambda msg: self._on_signal(msg, "state"), hot=True))
        # sensors only if some law reads them (saves one message per sample otherwise)
        self.sub_y = (self.make_subscription(JointState, str(self.p("sensors_topic")),
                                             lambda msg: self._on_signal(msg, "output"), hot=True)
                      if "output" in {law.signal for law in self.runtime.laws.values()} else None)
        self.device_force = DeviceForceInput.for_runtime(self, sc, self.runtime)
        self.timing = LoopTiming(0.0 if bool(self.p("lockstep")) else sc.dt_s)
        ref_topic = str(self.p("reference_topic"))
        self.reference_decoder = None
        if self.runtime.reference_names and ref_topic:
            # a set point is a command, not a sample: the newest message wins whatever its stamp
            self.reference_decoder = ChannelDecoder(self.runtime.reference_names, field="position", counter=self.drops)
            self.make_subscription(JointState, ref_topic, self.locked(self._on_reference))
        policy = str(self.p("command_authority"))
        self.gate = AuthorityGate(policy)
        if policy == "supervisor":
            self.make_subscription(String, str(self.p("authority_topic")), self.gate.on_message, latched_qos())
        self._reset()

    def _reset(self) -> None:
        self.runtime.reset()   # the laws' memory (an integrator): every activation starts afresh
        if self.device_force is not None:
            self.device_force.reset()
        self.stamp_ref.reset()
        for dec in self.decoders.values():
            dec.reset()
        self.last_answered = -1
        self.last_local_ns = -1
        self.counts = {"commands": 0, "update_failures": 0, "law_switches": 0, "reference_updates": 0,
                       "backlog_skipped": 0}
        self.backlog_pending: tuple | None = None
        self.u_peak = np.zeros(len(self.zero_u))
        self.u_sum_sq = np.zeros(len(self.zero_u))

    def activate_node(self) -> None:
        self._reset()
        self._armed_once = False
        if self.gate.policy == "supervisor":
            self.make_timer(0.1, self._check_authority)

        def ready() -> bool:
            readers = self.pub.get_subscription_count()
            if readers < int(self.p("min_output_subscribers")):
                return False
            if self.law.signal == "state" and self.local_input:
                return True  # the estimator is in this process (it checks its own inputs)
            sub = self.sub_x if self.law.signal == "state" else self.sub_y
            return sub.get_publisher_count() > 0

        self.announce_ready_when(ready)

    def _check_authority(self) -> None:
        """A watchdog above the supervisor: armed once, then its heartbeat lost (supervisor
        dead or cut off) -> deactivate, so that nothing unsupervised commands the actuators."""
        if not self.active:
            return
        gate = self.gate
        if gate.armed and gate.current.node == self.get_fully_qualified_name():
            self._armed_once = True
        elif self._armed_once and not gate.fresh():
            self.failure_reason = "command authority lost: no supervisor heartbeat"
            self.get_logger().error(f"{self.failure_reason} for {gate.current.timeout_s:g} s; deactivating")
            self.trigger_deactivate()

    # ---- run-time law switch -------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        for prm in params:
            if prm.name != "law" or self.runtime is None:
                continue
            try:
                self.runtime.request_law(str(prm.value) or None)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=exc.problem)
        return SetParametersResult(successful=True)

    # ---- reference of the tracking laws ----------------------------------------------
    def _on_reference(self, msg: JointState) -> None:
        """A new set point on ``reference_topic``: followed from the next command on (runs
        under the hot loop's lock, so never in the middle of a sample)."""
        self.reference_decoder.reset()
        decoded = self.reference_decoder.decode(msg)
        if decoded is None:
            return
        self.runtime.set_reference(decoded[1])
        self.counts["reference_updates"] += 1
        self.get_logger().info(f"reference {list(self.runtime.reference_names)} = {decoded[1].tolist()}")

    # ---- one sample ----------------------------------------------------------------
    def _on_signal(self, msg: JointState, kind: str) -> None:
        """A message on ``estimate`` (kind ``state``) or ``sensors`` (``output``)."""
        if not self.active:
            return
        decoded = self.decoders[kind].decode(msg)
        if decoded is None:
            return
        self._on_sample(decoded[0], decoded[1], kind)

    def on_local_estimate(self, stamp_ns: int, xhat: np.ndarray) -> None:
        """The estimate ``xhat_k`` (ns,) of sample ``stamp_ns`` from an estimator in this process.

        Called on the estimator's hot loop thread (holding the estimator's lock); takes this
        node's ``hot_loop.lock`` (this node never calls into the estimator: no lock-order
        inversion). Same as a message on ``estimate``: the values are only checked
        (``wrong_length`` / ``non_finite`` / ``stale_stamp`` drops), not decoded; ``xhat``
        is not kept beyond the call.
        """
        with self.hot_loop.lock:
            if not self.active or not self.local_input:
                return
            if xhat.shape != (self.n_states,):
                self.drops.drop("wrong_length")
                return
            if not np.all(np.isfinite(xhat)):
                self.drops.drop("non_finite")
                return
            stamp = int(stamp_ns)
            if stamp <= self.last_local_ns:
                self.drops.drop("stale_stamp")
                return
            self.last_local_ns = stamp
            self.stamp_ref.accept(stamp)  # as an accepted ``estimate`` message does
            self._on_sample(stamp, xhat, "state")

    def _on_sample(self, stamp: int, signal: np.ndarray, kind: str) -> None:
        """One accepted input sample (both input paths): law switch at a sample boundary,
        then the command if it is the active law's signal and a sample not yet answered."""
        if stamp > self.last_answered and self.runtime.pending_law is not None:
            self._switch()
        if kind != self.runtime.law.signal or stamp <= self.last_answered:
            return
        if self.hot_loop.in_backlog:   # queued while inactive: only the newest is answered
            self.counts["backlog_skipped"] += self.backlog_pending is not None
            self.backlog_pending = (stamp, signal.copy(), kind)
            return
        self.timing.tick(time.monotonic_ns())
        self.last_answered = stamp
        if self.device_force is not None and not self.device_force.ready(stamp, signal):
            return   # answered when the device force of this sample arrives
        self._command(stamp, signal)

    def _answer_backlog(self) -> None:
        """After the queued samples were checked: answer the newest accepted one."""
        pending, self.backlog_pending = self.backlog_pending, None
        if pending is not None and self.active:
            self._on_sample(*pending)

    def _switch(self) -> None:
        old = self.runtime.law.name
        if self.runtime.switch_pending():
            self.get_logger().info(f"law switch {old} -> {self.runtime.law.name}")
            self.counts["law_switches"] += 1

    def _command(self, stamp: int, signal: np.ndarray) -> None:
        """ONE core step: u_k = runtime.command(t_k, signal_k) (law + saturation); publish it."""
        t0 = time.monotonic_ns()
        u = self.guarded_step(self.runtime.command, stamp / NS_PER_S, signal, what=self._law_label)
        if u is None:
            self.counts["update_failures"] += 1
            u = self.zero_u
        else:
            self.counts["commands"] += 1
        self._publish(stamp, u)
        np.maximum(self.u_peak, np.abs(u), out=self.u_peak)
        self.u_sum_sq += u * u
        self.timing.compute.add((time.monotonic_ns() - t0) / NS_PER_S)

    def _publish(self, stamp: int, u: np.ndarray) -> None:
        self.pub.publish(self.encoder.encode(stamp, u))
        if self.pub_array is not None:
            raw = np.ascontiguousarray(self.encoder.to_raw(u), dtype=np.float64)
            self.array_msg.data = array.array("d", raw.tobytes())
            self.pub_array.publish(self.array_msg)

    def _law_label(self) -> str:
        return f"law {self.runtime.law.name}"

    def deactivate_node(self) -> None:
        # ``active`` is already False: wait for a local estimate call in flight (estimator
        # thread) so that the final stats are not written in the middle of a sample
        with self.hot_loop.lock:
            if bool(self.p("final_zero_command")) and self.last_answered >= 0:
                self._publish(self.last_answered, self.zero_u)   # the last word to the rig: zero force

    # ---- reporting -----------------------------------------------------------------
    def stats(self) -> dict:
        if not hasattr(self, "counts"):
            return {}
        out = dict(self.counts)
        out["law"] = self.law.name
        out["estimate_source"] = "local" if self.local_input else "topic"
        n = self.counts["commands"] + self.counts["update_failures"]
        out["command_peak_n"] = self.u_peak.tolist()
        out["command_rms_n"] = (np.sqrt(self.u_sum_sq / n) if n else self.u_sum_sq).tolist()
        out |= self.stamp_ref.sequence_stats()
        if self.device_force is not None:
            out |= self.device_force.stats()
        out |= self.timing.as_dict()
        return out

    def health(self) -> tuple[int, str]:
        if self.counts["update_failures"]:
            return 2, f"{self.counts['update_failures']} failed updates (zero command sent)"
        return 0, f"running law {self.law.name}"


def main(argv=None) -> int:
    """Entry point: ``python -m structctl_ros.nodes.controller``."""
    return node_main(ControllerNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
