"""The recorder lifecycle node stores every message sent through real DDS, and a
SIGKILLed recorder leaves a file that recovers to everything up to its last chunk."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from structctl_ros.bag.reader import BagReader
from structctl_ros.bag.recover import recover, salvage
from structctl_ros.bag.errors import BagError
from structctl_ros.core.errors import ConfigError
from structctl_ros.nodes.recorder import RecorderNode
from structctl_ros.nodes.recorder_config import PARAMETER_DEFAULTS, recorded_counts, validate_parameters

from _paths import REPO

N = 300  # per topic; 3 topics at ~1 kHz total
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE)


def make(kind: str, i: int):
    if kind == "sensors":
        msg = JointState(name=["q0", "q1"], position=[float(i), -float(i)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1, i
        return msg
    if kind == "command_array":
        return Float64MultiArray(data=[float(i)])
    msg = DiagnosticArray(status=[DiagnosticStatus(name="n", message=str(i))])
    return msg


def index_of(kind: str, msg) -> int:
    if kind == "sensors":
        return int(msg.position[0])
    if kind == "command_array":
        return int(msg.data[0])
    return int(msg.status[0].message)


KINDS = ("sensors", "command_array", "diagnostics")




def spin_until(executor, condition, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True


def make_publishers(node, prefix):
    return {k: node.create_publisher(type(make(k, 0)), f"{prefix}/{k}", QOS) for k in KINDS}


def publish_all(pubs):
    """N messages per topic, interleaved, about 1 ms apart (about 1 kHz in total)."""
    for i in range(N):
        for kind, pub in pubs.items():
            pub.publish(make(kind, i))
            time.sleep(0.001)


def check_bag_holds(bag, prefix, counts):
    with AnyReader([bag]) as reader:
        seen = {k: [] for k in KINDS}
        for conn, _, raw in reader.messages():
            kind = conn.topic.rsplit("/", 1)[1]
            seen[kind].append(index_of(kind, reader.deserialize(raw, conn.msgtype)))
    assert {k: v for k, v in seen.items()} == {k: list(range(counts[k])) for k in KINDS}


def test_lifecycle_recorder_records_everything(ros, tmp_path):
    prefix = "/lc"
    bag = tmp_path / "bag"
    rec = RecorderNode(parameter_overrides=[
        Parameter("bag_dir", value=str(bag)),
        Parameter("topics", value=[f"{prefix}/{k}" for k in KINDS]),
        Parameter("chunk_size_bytes", value=8192),
        Parameter("discovery_period_s", value=0.1),
    ])
    pub_node = rclpy.create_node("bag_test_publisher")
    pubs = make_publishers(pub_node, prefix)
    executor = SingleThreadedExecutor()
    executor.add_node(rec)
    executor.add_node(pub_node)
    assert rec.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert rec.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()))
    sender = threading.Thread(target=publish_all, args=(pubs,))
    sender.start()
    assert spin_until(executor, lambda: sum(rec.counts().values()) >= 3 * N, timeout_s=40)
    sender.join()
    assert rec.counts() == {f"{prefix}/{k}": N for k in KINDS}
    assert json.loads(json.dumps(rec.stats()))["total"] == 3 * N
    assert rec.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert rec.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    check_bag_holds(bag, prefix, {k: N for k in KINDS})
    info = BagReader(bag).info()
    assert {t.name: t.message_count for t in info.topics} == {f"{prefix}/{k}": N for k in KINDS}
    qos = BagReader(bag).topics()[f"{prefix}/sensors"].qos_profiles
    assert qos and qos[0].reliability == "reliable"
    executor.shutdown()
    rec.destroy_node()
    pub_node.destroy_node()


@pytest.mark.parametrize("bad", [
    {"compression": "gzip"},
    {"max_bag_size_bytes": "big"},
    {"chunk_size_bytes": 0},
    {"topics": 3},
])
def test_bad_parameters_fail_configure(ros, tmp_path, bad):
    raw = dict(PARAMETER_DEFAULTS, bag_dir=str(tmp_path / "b"), **bad)
    with pytest.raises(ConfigError, match=next(iter(bad))):
        validate_parameters(raw)
    node = RecorderNode(node_name="bad_recorder", parameter_overrides=[
        Parameter("bag_dir", value=str(tmp_path / "b")),
        *[Parameter(k, value=v) for k, v in bad.items()],
    ])
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert not (tmp_path / "b").exists()
    node.destroy_node()


def test_existing_bag_dir_fails_configure(ros, tmp_path):
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x").write_text("taken")
    node = RecorderNode(node_name="busy_recorder",
                        parameter_overrides=[Parameter("bag_dir", value=str(tmp_path / "b"))])
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    node.destroy_node()


def test_help_does_not_start_ros():
    out = subprocess.run([sys.executable, "-m", "structctl_ros.nodes.recorder", "--help"],
                         capture_output=True, text=True, cwd=REPO, timeout=30,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert out.returncode == 0 and "usage: recorder" in out.stdout


def test_sigkill_leaves_recoverable_file(ros, tmp_path):
    prefix = "/kill"
    bag = tmp_path / "killed"
    chunk = 4096
    proc = subprocess.Popen(
        [sys.executable, "-m", "structctl_ros.nodes.recorder", "-o", str(bag),
         "--chunk-size", str(chunk),
         "--ros-args", "-p", "discovery_period_s:=0.2", "-p", "stats_period_s:=0.2"],
        cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        node = rclpy.create_node("bag_kill_publisher")
        pubs = make_publishers(node, prefix)
        stats = []   # the recorder's /diagnostics key/values
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: stats.extend(
            {kv.key: kv.value for kv in st.values} for st in m.status if st.name == "/recorder"), 10)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1
                                                for p in pubs.values()), timeout_s=30)
        publish_all(pubs)
        assert spin_until(executor, lambda: bool(stats) and int(stats[-1]["total"]) >= 3 * N, 30)
        assert recorded_counts(stats[-1]) == {f"{prefix}/{k}": N for k in KINDS}
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    files = sorted(bag.glob("*.mcap"))
    assert len(files) == 1
    with pytest.raises(BagError, match="recover"):
        BagReader(bag)
    # tolerant read: everything but (at most) the chunk that was open
    kept = salvage(files[0]).messages
    smallest_record = 31 + min(len(serialize_message(make(k, 0))) for k in KINDS)
    assert 3 * N - chunk // smallest_record - 1 <= len(kept) <= 3 * N
    report = recover(bag)
    assert report.messages_kept == len(kept) and report.repaired == (files[0],)
    counts = {k: report.topic_counts[f"{prefix}/{k}"] for k in KINDS}
    check_bag_holds(bag, prefix, counts)
    assert BagReader(bag).info().message_count == len(kept)
    executor.shutdown()
    node.destroy_node()
