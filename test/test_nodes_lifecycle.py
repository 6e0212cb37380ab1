"""Lifecycle, bad parameters, run-time law switch and hostile messages, cross-process.

Nodes run as ``python -m structctl_ros.nodes.<node>`` processes; the test drives them
through the lifecycle_msgs services and watches ``/diagnostics`` and the topics.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from _node_helpers import REPO, Processes, RosClient, multi_law_design_arguments, node_env

CONFIG = REPO / "config/two_mass.yaml"


@pytest.fixture(scope="module")
def designs(tmp_path_factory):
    """A design with lqr + imsc + output_feedback, and one made for another config hash."""
    from structctl_ros.core.control.artifact import save_design
    from structctl_ros.core.control.design import design_from_model

    scenario, plant, kwargs = multi_law_design_arguments(CONFIG)
    d = tmp_path_factory.mktemp("designs")
    good = save_design(design_from_model(plant, **kwargs), d / "good.json")
    kwargs["config_sha256"] = "ab" * 32
    other = save_design(design_from_model(plant, **kwargs), d / "other_config.json")
    return {"good": str(good), "other": str(other), "scenario": scenario}


@pytest.fixture
def procs(tmp_path, ros_domain):
    p = Processes(tmp_path)
    yield p
    p.kill_all()


@pytest.fixture
def client(ros_domain):
    c = RosClient()
    yield c
    c.close()


def _params(designs, **extra):
    return {"config_file": str(CONFIG), "design_file": designs["good"], **extra}


def test_help_exits_zero_and_lists_parameters():
    for node in ("plant_sim", "estimator", "controller"):
        res = subprocess.run([sys.executable, "-m", f"structctl_ros.nodes.{node}", "--help"],
                             capture_output=True, text=True, env=node_env(), timeout=60)
        assert res.returncode == 0, res.stderr
        assert "config_file" in res.stdout and "--autostart" in res.stdout and "--ros-args" in res.stdout
    assert "command_timeout_periods" in subprocess.run(
        [sys.executable, "-m", "structctl_ros.nodes.plant_sim", "--help"], capture_output=True, text=True,
        env=node_env(), timeout=60).stdout


@pytest.mark.parametrize("node", ["plant_sim", "estimator", "controller"])
def test_lifecycle_transitions(procs, client, designs, node):
    procs.node(node, _params(designs))
    assert client.get_state(node) == "unconfigured"
    assert client.change_state(node, "configure")
    assert client.get_state(node) == "inactive"
    assert client.change_state(node, "activate")
    assert client.get_state(node) == "active"
    assert client.change_state(node, "deactivate")
    assert client.get_state(node) == "inactive"
    assert client.change_state(node, "cleanup")
    assert client.get_state(node) == "unconfigured"
    # configure again after cleanup (entities were released), then shut down
    assert client.change_state(node, "configure")
    assert client.change_state(node, "shutdown")
    assert client.get_state(node) == "finalized"


@pytest.mark.parametrize("node,bad,reason", [
    ("plant_sim", {"config_file": "/nonexistent/scenario.yaml"}, "does not exist"),
    ("estimator", {"config_file": ""}, "config_file"),
    ("controller", {"law": "bogus_law"}, "unknown law 'bogus_law'"),
    ("estimator", {"design_file": "OTHER"}, "sha256"),
    ("controller", {"design_file": "OTHER"}, "sha256"),
    # declarative checks of the parameter specs (nodes/params.py), before configure_node runs
    ("plant_sim", {"qos_depth": 5}, "parameter 'qos_depth': expected >= 10, got 5"),
    ("controller", {"realtime_priority": 120}, "parameter 'realtime_priority': expected 0 .. 99, got 120"),
    ("plant_sim", {"command_authority": "nobody"},
     "parameter 'command_authority': expected one of ['supervisor', 'any'], got 'nobody'"),
])
def test_bad_parameters_fail_configure_with_reason(procs, client, designs, node, bad, reason):
    params = _params(designs, **bad)
    if params["design_file"] == "OTHER":
        params["design_file"] = designs["other"]
    procs.node(node, params)
    assert client.change_state(node, "configure") is False
    assert client.get_state(node) == "unconfigured"

    def reported() -> bool:
        status = client.diagnostics.get(node)
        return status is not None and reason in status.message

    assert client.spin_until(reported), f"no diagnostics reason {reason!r}: {client.diagnostics.get(node)}"
    assert client.diagnostics[node].level == 2
    assert "configure failed" in client.diagnostics[node].message


def _wait_matched(client, pub):
    assert client.spin_until(lambda: pub.get_subscription_count() > 0), "subscriber never matched"


@pytest.mark.parametrize("composed", [False, True], ids=["separate", "composed"])
def test_law_switch_takes_effect_at_a_sample_boundary(procs, client, designs, composed):
    """``composed``: estimator + controller as ``nodes.composed`` (estimate handed over
    in-process, no controller subscription on ``estimate``)."""
    from sensor_msgs.msg import JointState

    from structctl_ros.core.control.artifact import load_design
    from structctl_ros.core.control.registry import build_law
    from structctl_ros.core.control.runtime import Saturation
    from structctl_ros.nodes.qos import sensor_qos
    from structctl_ros.nodes.stamps import stamp_to_ns

    estimates: dict[int, np.ndarray] = {}
    commands: list[tuple[int, np.ndarray]] = []
    client.node.create_subscription(JointState, "estimate", lambda m: estimates.__setitem__(
        stamp_to_ns(m.header.stamp), np.array(m.position)), sensor_qos())
    client.node.create_subscription(JointState, "command", lambda m: commands.append(
        (stamp_to_ns(m.header.stamp), np.array(m.effort))), sensor_qos())
    # readiness counts the probe among the readers of estimate and command, so the plant
    # starts only once the probe hears both from the first sample
    readers = {"min_output_subscribers": 2}
    if composed:
        procs.node("composed", _params(designs, lockstep=True, law="lqr", **readers), autostart=True)
    else:
        procs.node("estimator", _params(designs, lockstep=True, **readers), autostart=True)
        procs.node("controller", _params(designs, lockstep=True, law="lqr", **readers), autostart=True)
    procs.node("plant_sim", _params(designs, lockstep=True, wait_for="estimator,controller",
                                    command_authority="any"), autostart=True)   # no supervisor
    assert client.spin_until(lambda: len(commands) >= 200)
    ok, why = client.set_parameter("controller", "law", "no_such_law")
    assert not ok and "unknown law" in why
    n_before = len(commands)
    ok, why = client.set_parameter("controller", "law", "imsc")
    assert ok, why
    assert client.spin_until(lambda: len(commands) >= n_before + 200)
    estimate_readers = {i.node_name for i in client.node.get_subscriptions_info_by_topic("/estimate")}
    assert ("_controller_rt" in estimate_readers) is not composed, estimate_readers

    design = load_design(designs["good"])
    sat = Saturation(designs["scenario"].saturation_n)

    def law_output(name, xhat):
        return sat.apply(np.array(build_law(design, name).update(0.0, xhat)))

    labels = []
    for stamp, u in commands:
        xhat = estimates.get(stamp)
        if xhat is None:
            continue
        lqr, imsc = law_output("lqr", xhat), law_output("imsc", xhat)
        if np.array_equal(lqr, imsc):
            continue
        assert np.array_equal(u, lqr) or np.array_equal(u, imsc), f"command at {stamp} is neither law"
        labels.append((stamp, "lqr" if np.array_equal(u, lqr) else "imsc"))
    names = [name for _, name in labels]
    assert "lqr" in names and "imsc" in names
    first_imsc = names.index("imsc")
    assert all(n == "lqr" for n in names[:first_imsc]) and all(n == "imsc" for n in names[first_imsc:])
    # no command that was already received before the request was answered by the new law
    stamps_before = {s for s, _ in commands[:n_before]}
    assert all(name == "lqr" for s, name in labels if s in stamps_before)


def test_hostile_messages_are_dropped_and_counted(procs, client, designs):
    from sensor_msgs.msg import JointState

    from structctl_ros.nodes.qos import sensor_qos
    from structctl_ros.nodes.stamps import set_stamp, stamp_to_ns

    scenario = designs["scenario"]
    commands: list[tuple[int, np.ndarray]] = []
    client.node.create_subscription(JointState, "command", lambda m: commands.append(
        (stamp_to_ns(m.header.stamp), np.array(m.effort))), sensor_qos())
    pub = client.node.create_publisher(JointState, "estimate", sensor_qos())
    procs.node("controller", _params(designs, law="lqr"), autostart=True)
    _wait_matched(client, pub)
    names = list(build_state_names(designs))

    def send(position, stamp_ns, msg_names=None):
        msg = JointState(name=list(names if msg_names is None else msg_names), position=list(position))
        set_stamp(msg.header.stamp, stamp_ns)
        pub.publish(msg)

    n = len(names)
    send([np.nan] + [0.0] * (n - 1), 1_000_000)
    send([0.0] * (n + 1), 2_000_000, names + ["extra"])
    send([0.0] * (n - 1), 2_000_000, names[:-1])
    send([0.0] * n, 3_000_000, ["bogus"] + names[1:])
    send([1e-3] * n, 5_000_000)                       # valid: answered
    send([1e-3] * n, 4_000_000)                       # older than the last accepted: stale
    assert client.spin_until(lambda: len(commands) >= 1)

    def counted() -> bool:
        v = client.diag_values("controller")
        return (v.get("dropped_non_finite") == "1" and v.get("dropped_wrong_length") == "2"
                and v.get("dropped_unknown_name") == "1" and v.get("dropped_stale_stamp") == "1")

    assert client.spin_until(counted), client.diag_values("controller")
    assert client.diag_values("controller")["commands"] == "1"
    assert [s for s, _ in commands] == [5_000_000]
    assert np.all(np.isfinite(commands[0][1])) and np.max(np.abs(commands[0][1])) > 0
    assert scenario is not None


def test_plant_drops_future_and_malformed_commands(procs, client, designs):
    from sensor_msgs.msg import JointState

    from structctl_ros.nodes.qos import sensor_qos
    from structctl_ros.nodes.stamps import set_stamp

    sensors: list[int] = []
    applied: list[list[float]] = []
    client.node.create_subscription(JointState, "sensors", lambda m: sensors.append(1), sensor_qos())
    client.node.create_subscription(JointState, "applied", lambda m: applied.append(list(m.effort)),
                                    sensor_qos())
    pub = client.node.create_publisher(JointState, "command", sensor_qos())
    # the probe's readers counted: y_0 is published once, on a volatile topic
    procs.node("plant_sim", _params(designs, lockstep=True, lockstep_timeout_s=600.0,
                                    min_output_subscribers=1, command_authority="any"), autostart=True)
    _wait_matched(client, pub)
    assert client.spin_until(lambda: len(sensors) >= 1)   # y_0 published, plant waits for u_0

    def send(effort, stamp_ns):
        msg = JointState(name=["u1"], effort=list(effort))
        set_stamp(msg.header.stamp, stamp_ns)
        pub.publish(msg)

    send([1.0], 5_000_000)           # answers a sample not yet published: future
    send([float("inf")], 0)          # non-finite
    send([1.0, 2.0], 0)              # wrong length

    def counted() -> bool:
        v = client.diag_values("plant_sim")
        return (v.get("dropped_future_stamp") == "1" and v.get("dropped_non_finite") == "1"
                and v.get("dropped_wrong_length") == "1")

    assert client.spin_until(counted), client.diag_values("plant_sim")
    assert client.diag_values("plant_sim")["samples"] == "0"
    send([1.0], 0)                   # the valid answer to y_0: the plant steps
    assert client.spin_until(lambda: len(sensors) >= 2)
    assert client.spin_until(lambda: len(applied) >= 2)
    assert applied[:2] == [[0.0], [1.0]]   # applied of sample k carries u_{k-1}: none, then u_0


def build_state_names(designs):
    from structctl_ros.core.control.artifact import load_design

    return load_design(designs["good"]).state_names


def test_activated_over_a_queue_the_controller_answers_its_newest_sample_only(procs, client, designs):
    """Estimates queued while the controller was configured but inactive (a restart while
    the plant runs): every one is checked (the hostile one counted), only the newest
    accepted is answered, the others are counted as ``backlog_skipped``."""
    from sensor_msgs.msg import JointState

    from structctl_ros.nodes.qos import sensor_qos
    from structctl_ros.nodes.stamps import set_stamp, stamp_to_ns

    commands: list[int] = []
    client.node.create_subscription(JointState, "command", lambda m: commands.append(
        stamp_to_ns(m.header.stamp)), sensor_qos())
    pub = client.node.create_publisher(JointState, "estimate", sensor_qos())
    procs.node("controller", _params(designs, law="lqr"))
    assert client.change_state("controller", "configure")   # the call waits for the service
    _wait_matched(client, pub)
    names = list(build_state_names(designs))
    for k in range(1, 6):
        msg = JointState(name=names, position=[1e-3 * k] * len(names))
        set_stamp(msg.header.stamp, k * 1_000_000)
        pub.publish(msg)
        if k == 3:   # one hostile message inside the queue
            bad = JointState(name=names, position=[float("nan")] * len(names))
            set_stamp(bad.header.stamp, 3_500_000)
            pub.publish(bad)
    assert pub.wait_for_all_acked(), "the controller did not receive the queued estimates"
    assert client.change_state("controller", "activate")
    assert client.spin_until(lambda: len(commands) >= 1)

    def counted() -> bool:
        v = client.diag_values("controller")
        return v.get("backlog_skipped") == "4" and v.get("dropped_non_finite") == "1"

    assert client.spin_until(counted), client.diag_values("controller")
    assert client.diag_values("controller")["commands"] == "1"
    assert commands == [5_000_000]
