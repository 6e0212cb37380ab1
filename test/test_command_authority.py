"""Nothing but the armed controller moves the actuators (issue "Command authority").

* A foreign process on the domain publishes on ``command`` with the stamps of the current
  samples (one hop closer than the controller, so it would win every sample), as a "pump"
  (+-limit in phase with the roof velocity) mixed with NaN bursts. The plant drops all of it:
  the lockstep trace equals the offline closed loop, the plant counts the drops per source,
  the supervisor names the node in a fault, and no safe mode follows (no denial of service).
* The supervisor is killed: without its heartbeat the plant holds zero force and the
  controller deactivates itself.
"""
from __future__ import annotations

import json
import signal

import numpy as np
import pytest

from _node_helpers import REPO, Processes, read_json, run_cli
from structctl_ros.suite.probe import Probe

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CONFIG = REPO / "config" / "two_mass.yaml"


class Attacker(Probe):
    """A foreign node answering every ``sensors`` sample on ``command`` with the same stamp."""

    def __init__(self, limit_n: float) -> None:
        from sensor_msgs.msg import JointState

        from structctl_ros.nodes.qos import sensor_qos

        super().__init__("attacker", diagnostics=False)
        self.limit = float(limit_n)
        self.sent = 0
        self._last_y = None
        self.pub = self.publisher(JointState, "/command", sensor_qos())
        self.subscribe(JointState, "/sensors", self._on_sensors, sensor_qos())

    def _on_sensors(self, msg) -> None:
        from sensor_msgs.msg import JointState

        y = msg.position[-1]
        velocity = 0.0 if self._last_y is None else y - self._last_y
        self._last_y = y
        cmd = JointState(name=["u1"])
        cmd.header.stamp = msg.header.stamp
        cmd.effort = [float("nan")] if self.sent % 50 == 49 else [self.limit * float(np.sign(velocity) or 1.0)]
        self.pub.publish(cmd)
        self.sent += 1


@pytest.fixture
def procs(tmp_path, ros_domain):
    p = Processes(tmp_path)
    yield p
    p.kill_all()


def test_foreign_commands_are_never_applied(procs, tmp_path):
    from structctl_ros.suite.processes import load_trace
    from structctl_ros.core.control.artifact import load_design
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.sim.closed_loop import simulate_closed_loop

    scenario = load_scenario(CONFIG)
    assert [a.name for a in scenario.actuators] == ["u1"]
    attacker = Attacker(limit_n=float(np.max(scenario.saturation_n)) if np.isfinite(
        np.max(scenario.saturation_n)) else 1e3)
    run_dir = tmp_path / "run"
    try:
        code, out = run_cli(["run", str(CONFIG), "--lockstep", "--duration", "1.5", "--run-dir", str(run_dir),
                             "--json"], procs)
    finally:
        attacker.close()
    summary = json.loads(out)
    assert attacker.sent > 100, attacker.sent
    # the attacker moved nothing: the live loop is the offline closed loop of the design
    design = load_design(run_dir / "design.json")
    n = int(round(1.5 / scenario.dt_s))
    ref = simulate_closed_loop(scenario, design, n_steps=n)
    trace = load_trace(run_dir)
    np.testing.assert_allclose(trace["u"], ref.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(trace["x"], ref.x, rtol=0, atol=1e-9)
    plant = read_json(run_dir / "plant_sim.json")["stats"]
    assert plant["foreign_commands"] > 0, plant
    assert "/attacker=" in plant["foreign_command_sources"], plant
    faults = json.loads(read_json(run_dir / "supervisor.json")["stats"]["faults"])
    named = {f["source"] for f in faults if f["kind"] in ("foreign_command", "foreign_publisher")}
    assert "/attacker" in named, faults
    # reported, never a denial of service: no safe mode, the run reached its end
    assert not [f for f in faults if f["kind"] == "non_finite"], faults
    assert summary["supervisor"]["state"] == "disarmed" and "plant done" in summary["supervisor"]["reason"], summary
    assert code == 1 and any("foreign_commands" in p for p in summary["problems"]), summary["problems"]


def test_killed_supervisor_zeroes_the_force_and_the_controller_stands_down(tmp_path, ros_domain):
    from structctl_ros.suite.drills import Drill

    drill = Drill(CONFIG, tmp_path / "run", wall_period_s=0.01).start()
    p = drill.probe
    try:
        drill.wait_running(min_k=100)
        drill.signal("supervisor", signal.SIGKILL)
        k_kill = p.last_k()
        p.wait(lambda: p.diag("controller").get("state") == "inactive", "the controller deactivating itself")
        p.wait(lambda: int(p.diag("plant_sim").get("authority_zero_samples", "0") or 0) > 0,
               "the plant holding zero force")
        k_zero = p.last_k()
        drill.wait_periods(20)
        applied_after = [u for _, st, u in p.samples["applied"] if p.k(st) > k_zero + 1]
        assert applied_after and all(v == 0.0 for u in applied_after for v in u), applied_after[:5]
        assert "command authority lost" in p.diag("controller").get("failure", "") or \
            "command authority lost" in drill.log_tail(20000)
        assert k_zero >= k_kill
    finally:
        drill.close()
