"""``plant_sim``: the loop's plant as designed (``Scenario.make_loop_plant``: the sampled
structure with its actuators' dynamics, each command applied the computation delay late;
``DiscretePlant`` for ideal actuators without delay, or the nonlinear Lagrangian plant in
deviation coordinates) as a lifecycle node.

Per sample ``k`` (``t_k = k dt``) the plant publishes, in this order: ``/clock`` (lockstep
only), ``applied`` (the force on the structure just before ``t_k``: ``u_{k-d-1}`` for an
ideal actuator, ``force_state x_k + force_input u_{k-d-1}`` with actuator dynamics; ``d``
the whole periods of the delay it simulates, so ``u_{k-1}`` without delay), ``sensors``
(``y_k = C x_k + D u_{k-d-1} + F w_k + v_k``) and ``truth`` (``x_k``, the structure's states
then the actuators', ``Scenario.loop_model.state_names``); then it advances ``x_{k+1}`` with
the command ``u_k``. ``sensors`` and ``command`` are in the rig's units of the config's
calibration (``SI = scale * (raw - offset)``; a calibrated config runs the same in simulation
and on hardware); ``applied``, ``truth`` and the trace stay SI.

The delay the plant simulates: in lockstep the configured ``controller.delay`` (the loop
the design is certified for) plus ``inject_delay_s / dt``, exactly (the ZOH split at the
command's arrival); in real time none, the latency being physical: a command is applied
when it has arrived, and ``inject_delay_s`` holds each one back by that much wall time
before the plant may apply it (its measured latency includes it). Injection exists so
that the supervisor's check of the latency against the design's delay margin can be
tested; diagnostics ``epoch_latency_s_p99`` / ``epoch_latency_s_count`` give the latency
over the samples of the current command authority (what the supervisor judges),
``simulated_delay_periods`` the lockstep delay.

Real-time mode: ticks at the config's sample rate times ``realtime_factor`` on absolute
deadlines, run by the node's hot loop thread (:class:`~.hotloop.HotLoop`: wait for commands
until just before the deadline, spin to it, publish from that thread); at each tick the
latest command received is applied (ZOH). A command older than ``command_timeout_periods``
samples is replaced by zero force (counted: ``command_timeouts``); a command that did not
answer the previous sample in time is counted as ``late_commands``. A tick more than
``slip_after_periods`` late (the host stalled the simulator) re-anchors the deadlines
(``slips``, ``slipped_s``): overdue ticks back to back would give the controller no wall time
and count the host's stall as command timeouts.

Every sample stepped at zero force for want of a fresh command -- a command timeout, no
command authority (safe mode, disarmed, the supervisor's heartbeat lost), a lockstep timeout
-- is also counted in ``zero_force_samples``; with ``samples`` and ``command_timeouts``
(cumulative, in the ``/diagnostics`` status, with ``authority_epoch``: the epoch of the
command authority obeyed) it is what the supervisor's loss-of-control check judges over a
sliding window.

Lockstep mode: after publishing ``y_k`` the plant waits for the command stamped ``t_k``
(or ``lockstep_timeout_s`` of wall time -> zero force, counted ``lockstep_timeouts``),
then steps at once: deterministic, as fast as the chain allows.

A semi-active device (``actuators[i].device``, the MR damper; :mod:`.device_force`): the
command on its actuator is the voltage, clipped to ``[0, V_max]`` (0 V, the zero command of
timeouts and safe mode, is the passive-off damper); per sample the plant publishes the device
force ``f_k`` on ``device_force`` (before ``applied``), the structure receives ``f_k`` over the
sample (``u`` of the trace and ``applied`` at ``t_{k+1}``), and the device steps with the
voltage, as in the offline loop; the trace adds ``command`` (the voltages) and ``voltage_v``.

After ``n_steps`` (or ``duration_s``) the plant publishes ``plant_done`` (latched Bool),
a diagnostics message ``done``, and writes ``<run_dir>/trace.npz`` (``t``, ``y``, ``u``,
``x``, ``w``; monotonic wall times ``publish_wall_ns`` of each sample and
``command_wall_ns`` of the arrival of the command answering it, 0 if none: the
per-sample latency) and ``<run_dir>/plant_sim.json``.
"""
from __future__ import annotations

import io
import os
import time
from collections import deque
from pathlib import Path

import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String

from structctl_ros.core.devices.semi_active import scenario_device
from structctl_ros.core.errors import ConfigError
from structctl_ros.core.model.discretize import split_delay

from .authority import AUTHORITY_POLICIES, AUTHORITY_TOPIC, AuthorityGate, message_gid, publisher_gids
from .base import StructNode
from .cdr import clock_bytes
from .codecs import ChannelDecoder, JointStateEncoder, rig_calibrations
from .device_force import PlantDevice
from .disturbance import DISTURBANCE_TOPIC, DisturbancePublisher
from .entry import main as node_main
from .params import ParamSpec, load_scenario_param
from .qos import clock_qos, latched_qos
from .stamps import NS_PER_S, sample_stamp_ns
from .timing import LoopTiming, RingStats


class PlantSim(StructNode):
    """Discrete plant stepping at the config's sample rate (real time) or in lockstep with the chain."""

    NODE_NAME = "plant_sim"
    DESCRIPTION = ("Simulated flexible structure: publishes applied/sensors/truth per sample, "
                   "applies the actuator command (ZOH).")
    PARAMETERS = (
        ParamSpec("truth_topic", "truth", "JointState: plant state x_k (position)"),
        ParamSpec("disturbance_topic", DISTURBANCE_TOPIC, "JointState: disturbance w_k applied (effort)"),
        ParamSpec("duration_s", 0.0, "run length; 0 = the config's duration (n_steps)", min=0.0),
        ParamSpec("command_timeout_periods", 5, "real time: command older than this many samples -> zero",
                  min=1),
        ParamSpec("slip_after_periods", 2, "real time: a tick later than this many periods re-anchors "
                  "the deadlines (slips, slipped_s); 0 = always catch up", min=0),
        ParamSpec("lockstep_timeout_s", 2.0, "lockstep: wall time to wait for a command -> zero force",
                  min=0.0, exclusive_min=True),
        ParamSpec("realtime_factor", 1.0, "real time: wall rate = the config's sample rate * realtime_factor",
                  min=0.0, exclusive_min=True),
        ParamSpec("wait_for", "", "comma-separated node names to await on ready_topic before sample 0"),
        ParamSpec("publish_truth", True, "publish the plant state on truth_topic"),
        ParamSpec("min_output_subscribers", 0, "before sample 0 wait for this many readers of "
                                               "applied_topic and sensors_topic (estimator, recorder)"),
        ParamSpec("command_authority", "supervisor", "supervisor: apply only commands of the publisher the "
                  "supervisor armed (nodes/authority.py), zero force without its heartbeat; any: every "
                  "well-formed command (no supervisor)", choices=AUTHORITY_POLICIES),
        ParamSpec("authority_topic", AUTHORITY_TOPIC, "latched std_msgs/String: the supervisor's command authority"),
        ParamSpec("inject_delay_s", 0.0, "test device: the command of sample k reaches the plant this much "
                  "later (real time: held back by this wall time; lockstep: simulated exactly, added to "
                  "controller.delay)", min=0.0),
    )

    # ---- configuration -------------------------------------------------------------
    def configure_node(self) -> None:
        sc = load_scenario_param(str(self.p("config_file")))
        self.scenario = sc
        self.dt_s = sc.dt_s
        duration = float(self.p("duration_s"))
        n = sc.n_steps if duration == 0 else int(round(duration / sc.dt_s))
        if not 1 <= n <= sc.n_steps:
            raise ConfigError("duration_s", f"{duration} s gives {n} samples, outside 1..{sc.n_steps} "
                              f"(the config's duration is {sc.n_steps * sc.dt_s:g} s)", source="parameter")
        self.n = n
        self.timeout_periods = int(self.p("command_timeout_periods"))
        self.slip_after_periods = int(self.p("slip_after_periods"))
        if self.slip_after_periods >= self.timeout_periods:
            raise ConfigError("slip_after_periods", f"expected 0..{self.timeout_periods - 1} (below "
                              f"command_timeout_periods, else the catch-up after a stall times the "
                              f"controller out), got {self.slip_after_periods}", source="parameter")
        self.lockstep = bool(self.p("lockstep"))
        self.lockstep_timeout_ns = int(float(self.p("lockstep_timeout_s")) * NS_PER_S)
        self.tick_period_s = sc.dt_s / float(self.p("realtime_factor"))
        self.wait_for = {s.strip() for s in str(self.p("wait_for")).split(",") if s.strip()}
        policy = str(self.p("command_authority"))
        self.gate = AuthorityGate(policy)

        dss = sc.discrete
        self.inject_ns = int(round(float(self.p("inject_delay_s")) * NS_PER_S))
        self.plant_delay = self._simulated_delay(sc, float(self.p("inject_delay_s")))
        # the loop as designed: actuator dynamics, the delay in lockstep; ideal and no delay:
        # DiscretePlant (Lagrangian: the nonlinear equations in deviation coordinates);
        # reset() returns to the scenario's initial state
        self.plant = sc.make_loop_plant(delay_periods=self.plant_delay)
        self.applied_lag = split_delay(self.plant_delay)[0] + 1   # applied at t_k: u_{k - lag}
        act = sc.actuated
        self.force_rows = None if act is None else (np.asarray(act.force_state, dtype=np.float64),
                                                    np.asarray(act.force_input, dtype=np.float64))
        self.m, self.p_out, self.ns = dss.n_inputs, dss.n_outputs, self.plant.state.shape[0]
        self.limit = np.asarray(sc.saturation_n, dtype=np.float64)
        device = scenario_device(sc)
        self.device = None if device is None else PlantDevice(self, sc, device)
        # the command range per actuator: +-limit_n, [0, V_max] at a device (its voltage)
        self.lower, self.upper = ((-self.limit, self.limit) if self.device is None
                                  else (self.device.lower, self.device.upper))
        names_u = [a.name for a in sc.actuators]
        names_y = [s.name for s in sc.sensors]
        # the rig's units on sensors and command (the config's calibration); applied and truth SI
        cal_y, cal_u = rig_calibrations(sc)
        self.cmd_decoder = ChannelDecoder(names_u, field="effort", counter=self.drops, calibration=cal_u)
        self.enc_applied = JointStateEncoder(names_u, field="effort")
        self.enc_sensors = JointStateEncoder(names_y, field="position", calibration=cal_y)
        self.enc_truth = JointStateEncoder(sc.loop_model.state_names, field="position")
        self.pub_applied = self.make_publisher(JointState, str(self.p("applied_topic")))
        self.pub_sensors = self.make_publisher(JointState, str(self.p("sensors_topic")))
        self.publish_truth = bool(self.p("publish_truth"))
        self.pub_truth = self.make_publisher(JointState, str(self.p("truth_topic")))
        self.pub_disturbance = DisturbancePublisher(self, sc, topic=str(self.p("disturbance_topic")))
        self.pub_clock = self.make_publisher(Clock, "/clock", clock_qos()) if self.lockstep else None
        self.pub_done = self.make_publisher(Bool, str(self.p("done_topic")), latched_qos())
        self.make_subscription(JointState, str(self.p("command_topic")), self._on_command, hot=True,
                               with_info=True)
        if policy == "supervisor":
            self.make_subscription(String, str(self.p("authority_topic")), self.locked(self.gate.on_message),
                                   latched_qos())
        self.make_subscription(String, str(self.p("ready_topic")), self._on_ready, latched_qos(depth=64))
        self.ready_nodes: set[str] = set()
        # preallocated trace
        self.t = np.arange(n) * sc.dt_s
        self.y = np.zeros((n, self.p_out))
        self.u = np.zeros((n, self.m))
        self.x = np.zeros((n + 1, self.ns))
        self.command = np.zeros((n, self.m)) if self.device is not None else None   # the voltages
        self.volts = np.zeros(n) if self.device is not None else None
        self.pub_wall_ns = np.zeros(n, dtype=np.int64)
        self.cmd_wall_ns = np.zeros(n, dtype=np.int64)  # arrival of the command answering k (0: none)
        self.stamps = np.array([sample_stamp_ns(k, sc.dt_s) for k in range(n)], dtype=np.int64)
        self.force, self.zero_u = np.zeros(self.m), np.zeros(self.m)
        self._reset_run()

    def _simulated_delay(self, sc, inject_s: float) -> float:
        """The delay this plant simulates (sample periods): lockstep ``controller.delay``
        plus the injected one; real time none (the latency is physical, see the module doc)."""
        if not self.lockstep:
            return 0.0
        delay = sc.delay_periods + inject_s / sc.dt_s
        if inject_s and sc.lagrangian is not None:
            raise ConfigError("inject_delay_s", f"expected 0 for a lagrangian structure (its nonlinear plant "
                              f"applies each command at its sample), got {inject_s!r}", source="parameter")
        return delay

    def _reset_run(self) -> None:
        self.plant.reset()
        if self.device is not None:
            self.device.reset()
        self.cmd_wall_ns[:] = 0
        self.k = 0
        self.started = False
        self.done = False
        self.waiting = False
        self.u_held = np.zeros(self.m)
        self.cmd_value = np.zeros(self.m)
        self.cmd_index = -1
        self.x[0] = self.plant.state
        self.timing = LoopTiming(self.tick_period_s if not self.lockstep else 0.0)
        self.counts = {"command_timeouts": 0, "late_commands": 0, "lockstep_timeouts": 0,
                       "clipped_commands": 0, "unmatched_commands": 0, "foreign_commands": 0,
                       "unauthorized_commands": 0, "authority_zero_samples": 0, "zero_force_samples": 0}
        self.foreign: dict[str, int] = {}   # publisher GID -> commands dropped
        self.foreign_names: dict[str, str] = {}   # publisher GID -> its node
        self.cmd_decoder.reset()
        self._tick_timer = None
        self.held_back: deque[tuple[int, int, np.ndarray]] = deque()   # (release ns, index, values)
        self.epoch_latency = RingStats()
        self.latency_epoch = -1

    # ---- lifecycle -----------------------------------------------------------------
    def activate_node(self) -> None:
        self._reset_run()
        self._start_timer = self.make_timer(0.01, self._try_start)

    def deactivate_node(self) -> None:
        self.hot_loop.clear_periodic()
        for timer in (getattr(self, "_tick_timer", None), getattr(self, "_start_timer", None)):
            if timer is not None:
                timer.cancel()

    def _on_ready(self, msg: String) -> None:
        self.ready_nodes.add(msg.data)

    def _links_ready(self) -> bool:
        """Sample 0 goes out only when its readers can hear it (the topics are volatile)."""
        need = int(self.p("min_output_subscribers"))
        sensors, applied = self.pub_sensors.get_subscription_count(), self.pub_applied.get_subscription_count()
        # every reader of applied (estimator, recorder) must also hear sensors from sample 0
        if sensors < need or applied < need or not self.gate.armed:
            return False
        if self.device is not None and need and self.device.readers() < 1:
            return False      # the controller must hear the device force from sample 0
        return not self.wait_for or (self.wait_for <= self.ready_nodes and sensors >= 1)

    def _try_start(self) -> None:
        with self.hot_loop.lock:
            self._start()

    def _start(self) -> None:
        if self.started or not self.active or not self._links_ready():
            return
        self.started = True
        self._start_timer.cancel()
        self.get_logger().info(f"starting {self.n} samples at dt={self.dt_s:g} s "
                               f"({'lockstep' if self.lockstep else 'real time'})")
        if self.lockstep:
            self._tick_timer = self.make_timer(min(0.05, self.lockstep_timeout_ns / NS_PER_S / 4),
                                               self._lockstep_watchdog)
            self._begin_sample()
        else:
            # absolute deadlines on the hot loop thread (first tick now), not a wall timer
            self.hot_loop.set_periodic(self.tick_period_s, self._on_tick,
                                       slip_after_s=self.slip_after_periods * self.tick_period_s)

    # ---- one sample ----------------------------------------------------------------
    def _applied_force(self, k: int) -> np.ndarray:
        """The force on the structure just before ``t_k``: the command in effect then,
        ``u_{k-lag}``, through the actuators' force rows when they have dynamics."""
        lag = self.applied_lag
        u = self.u_held if lag == 1 else (self.u[k - lag] if k >= lag else self.zero_u)
        if self.force_rows is None:
            return u
        state_rows, input_rows = self.force_rows
        np.matmul(state_rows, self.plant.state, out=self.force)
        self.force += input_rows @ u
        return self.force

    def _begin_sample(self) -> None:
        """Publish clock, applied force, sensors y_k and truth x_k of sample k."""
        k = self.k
        stamp = int(self.stamps[k])
        sc = self.scenario
        self.y[k] = self.plant.output(self.u_held, sc.disturbance[k]) + sc.sensor_noise[k]
        now = time.monotonic_ns()
        self.pub_wall_ns[k] = now
        if self.pub_clock is not None:
            self.pub_clock.publish(clock_bytes(stamp))   # pre-serialized: 85 us of CPU less
        self.pub_disturbance.publish(stamp, sc.disturbance[k])
        if self.device is not None:
            self.device.begin(stamp, self.plant.state)
        self.pub_applied.publish(self.enc_applied.encode(stamp, self._applied_force(k)))
        self.pub_sensors.publish(self.enc_sensors.encode(stamp, self.y[k]))
        if self.publish_truth:
            self.pub_truth.publish(self.enc_truth.encode(stamp, self.plant.state))
        self.waiting = True

    def _end_sample(self, u: np.ndarray) -> None:
        """Apply u_k over [t_k, t_{k+1}), step the plant; finish after the last sample."""
        k = self.k
        self.waiting = False
        force = u
        if self.device is not None:   # u is the voltage; the structure receives the device force
            self.command[k] = u
            force, self.volts[k] = self.device.applied(u)
        self.plant.step(force, self.scenario.disturbance[k])
        self.u[k] = force
        self.x[k + 1] = self.plant.state
        if self.device is not None:
            self.device.end(self.volts[k], self.plant.state)
        self.u_held = self.u[k].copy()
        self.k = k + 1
        if self.k >= self.n:
            self._finish()

    def _on_tick(self) -> None:
        """Real-time tick: close sample k-1 with the latest command, open sample k."""
        if not self.active or self.done:
            return
        now = time.monotonic_ns()
        self.timing.tick(now)
        held = self.held_back
        while held and held[0][0] <= now:   # injected delay: the commands that have arrived by now
            _, self.cmd_index, self.cmd_value = held.popleft()
        if self.waiting:
            self._end_sample(self._select_command(self.k))
            if self.done:
                return
        self._begin_sample()

    def _select_command(self, k: int) -> np.ndarray:
        gate = self.gate
        fresh = gate.fresh()
        gate.track(fresh)
        if gate.force_zero(fresh=fresh):   # safe mode, disarmed, or the supervisor's heartbeat lost
            self.counts["authority_zero_samples"] += 1
            self.counts["zero_force_samples"] += 1
            return np.zeros(self.m)
        age = k - self.cmd_index
        if age > self.timeout_periods:
            self.counts["command_timeouts"] += 1
            self.counts["zero_force_samples"] += 1
            return np.zeros(self.m)
        if age > 0:
            self.counts["late_commands"] += 1
        return self.cmd_value

    def _lockstep_watchdog(self) -> None:
        with self.hot_loop.lock:
            self._check_lockstep_timeout()

    def _check_lockstep_timeout(self) -> None:
        if not self.active or self.done or not self.waiting:
            return
        if time.monotonic_ns() - int(self.pub_wall_ns[self.k]) > self.lockstep_timeout_ns:
            self.counts["lockstep_timeouts"] += 1
            self.counts["zero_force_samples"] += 1
            self.get_logger().warning(f"lockstep: no command for sample {self.k} within "
                                      f"{self.lockstep_timeout_ns / NS_PER_S:g} s; zero force")
            self._end_sample(np.zeros(self.m))
            if not self.done:
                self._begin_sample()

    def _on_command(self, msg: JointState, info) -> None:
        if not self.active or not self.started or self.done:
            return
        gate = self.gate
        fresh = gate.fresh()   # once per command: every question below shares it
        if gate.policy != "any" and fresh and not gate.admits(gid := message_gid(info), fresh=fresh):
            # not the armed controller (nor, in safe mode, the supervisor): never applied
            self.counts["foreign_commands"] += 1
            self.foreign[gid] = self.foreign.get(gid, 0) + 1
            return
        current = int(self.stamps[min(self.k, self.n - 1)])
        decoded = self.cmd_decoder.decode(msg, now_ns=current)
        if decoded is None:
            return
        stamp, values = decoded
        zeroed = gate.force_zero(fresh=fresh)
        if zeroed:
            # safe mode or lost heartbeat: the command only paces a lockstep run
            self.counts["unauthorized_commands"] += 1
            values = np.zeros(self.m)
        index = int(np.searchsorted(self.stamps, stamp))
        if index >= self.n or self.stamps[index] != stamp:
            self.counts["unmatched_commands"] += 1
            return
        clipped = np.clip(values, self.lower, self.upper)
        if np.any(clipped != values):
            self.counts["clipped_commands"] += 1
        arrival = time.monotonic_ns() + (0 if self.lockstep else self.inject_ns)
        self.cmd_wall_ns[index] = arrival
        self._track_latency((arrival - int(self.pub_wall_ns[index])) / NS_PER_S)
        if self.inject_ns and not self.lockstep:
            self.held_back.append((arrival, index, clipped))   # applied from the first tick after arrival
            return
        self.cmd_value, self.cmd_index = clipped, index
        if self.lockstep:
            if self.waiting and index == self.k:
                gate.track(fresh)
                self.counts["zero_force_samples"] += int(zeroed)
                self._end_sample(clipped)
                if not self.done:
                    self._begin_sample()
            else:
                self.counts["late_commands"] += 1

    def _track_latency(self, latency_s: float) -> None:
        """Latency of one command: over the run, and over the current command authority's
        epoch (a new arming, or safe mode, starts a new statistic)."""
        self.timing.latency.add(latency_s)
        current = self.gate.current
        epoch = current.epoch if current is not None else -1
        if epoch != self.latency_epoch:
            self.latency_epoch, self.epoch_latency = epoch, RingStats()
        self.epoch_latency.add(latency_s)

    # ---- end of run ----------------------------------------------------------------
    def _finish(self) -> None:
        self.done = True
        self.hot_loop.clear_periodic()
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        self.pub_done.publish(Bool(data=True))
        self.get_logger().info(f"done after {self.n} samples")
        self.write_trace()
        self.publish_diagnostics()
        self.write_final_stats()

    def on_process_exit(self) -> None:
        """Stopped mid-run (Ctrl-C, SIGTERM): the trace of what ran, marked ``complete=False``."""
        if getattr(self, "started", False) and not self.done:
            self.write_trace(n=self.k)

    def write_trace(self, *, n: int | None = None) -> None:
        """``<run_dir>/trace.npz``: the whole run, or its first ``n`` samples (aborted)."""
        run_dir = str(self.p("run_dir"))
        if not run_dir:
            return
        sc = self.scenario
        k = self.n if n is None else int(n)
        buf = io.BytesIO()
        device = {} if self.device is None else {"command": self.command[:k], "voltage_v": self.volts[:k]}
        np.savez(buf, **device, t=self.t[:k], y=self.y[:k], u=self.u[:k], x=self.x[:k + 1], w=sc.disturbance[:k],
                 complete=n is None,
                 stamp_ns=self.stamps[:k], publish_wall_ns=self.pub_wall_ns[:k],
                 command_wall_ns=self.cmd_wall_ns[:k], n_done=self.k,
                 dt_s=self.dt_s, lockstep=self.lockstep, config_sha256=sc.config_sha256,
                 simulated_delay_periods=self.plant_delay, inject_delay_s=self.inject_ns / NS_PER_S,
                 sensor_names=np.array([s.name for s in sc.sensors]),
                 actuator_names=np.array([a.name for a in sc.actuators]))
        path = Path(run_dir)
        path.mkdir(parents=True, exist_ok=True)
        tmp = path / f"trace.npz.tmp{os.getpid()}"
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, path / "trace.npz")

    # ---- reporting -----------------------------------------------------------------
    def stats(self) -> dict:
        if not hasattr(self, "timing"):
            return {}
        out = {"samples": self.k, "n_steps": self.n, "done": self.done, "lockstep": self.lockstep,
               "started": self.started}
        out |= self.counts
        out["command_authority"] = self.gate.describe()
        out["authority_expired_events"] = self.gate.expired_events
        out["authority_epoch"] = self.gate.current.epoch if self.gate.current is not None else -1
        if self.foreign:
            if any(g not in self.foreign_names for g in self.foreign):
                try:   # named while the graph still knows them (the final stats come after shutdown)
                    self.foreign_names |= {gid: node for node, gids in
                                           publisher_gids(self, str(self.p("command_topic"))).items()
                                           for gid in gids}
                except Exception:  # noqa: BLE001 - context already shut down
                    pass
            out["foreign_command_sources"] = ", ".join(f"{self.foreign_names.get(g, 'unnamed:' + g[:12])}={n}"
                                                       for g, n in sorted(self.foreign.items()))
        out |= self.timing.as_dict()
        schedule = self.hot_loop.schedule
        out["slips"], out["slipped_s"] = schedule.slips, schedule.slipped_ns / NS_PER_S
        out |= self.epoch_latency.summary("epoch_latency_s")
        out["latency_epoch"] = self.latency_epoch
        out["inject_delay_s"] = self.inject_ns / NS_PER_S
        out["simulated_delay_periods"] = self.plant_delay
        return out

    def health(self) -> tuple[int, str]:
        safe = self.counts["command_timeouts"] or self.counts["lockstep_timeouts"]
        if self.counts["foreign_commands"]:
            return 1, f"dropped {self.counts['foreign_commands']} commands of publishers without authority"
        if self.done:
            return (1 if safe else 0), "done"
        if safe:
            return 1, "safe mode: zero force after command timeouts"
        return 0, "running" if self.started else "waiting for nodes"


def main(argv=None) -> int:
    """Entry point: ``python -m structctl_ros.nodes.plant_sim``."""
    return node_main(PlantSim, argv)


if __name__ == "__main__":
    raise SystemExit(main())
