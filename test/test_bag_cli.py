"""``structctl bag``: info/export values, play timing, remap, /clock, loops, errors."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from structctl_ros.bag.writer import BagWriter
from structctl_ros.cli import main as structctl

from _paths import REPO

N = 40
DT_NS = 20_000_000  # recorded spacing per topic: 20 ms -> span 0.79 s
T0 = 1_750_000_000_000_000_000
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def joint_state(i):
    msg = JointState(name=["a", "b"], position=[float(i), 2.0 * i], velocity=[0.5, -0.5],
                     effort=[-float(i), 1.0])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i, 250_000_000
    return msg


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "run"
    writer = BagWriter(path, compression="zstd", chunk_size_bytes=2048)
    writer.add_topic("/sensors", "sensor_msgs/msg/JointState")
    writer.add_topic("/command_array", "std_msgs/msg/Float64MultiArray")
    for i in range(N):
        writer.write("/sensors", serialize_message(joint_state(i)), log_time_ns=T0 + i * DT_NS)
        writer.write("/command_array", serialize_message(Float64MultiArray(data=[float(i), -1.0])),
                     log_time_ns=T0 + i * DT_NS + DT_NS // 2)
    writer.close()
    return path




def test_info_json_counts(bag, capsys):
    assert structctl(["bag", "info", str(bag), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {t["name"]: t["count"] for t in info["topics"]} == {"/sensors": N, "/command_array": N}
    assert {t["name"]: t["type"] for t in info["topics"]}["/sensors"] == "sensor_msgs/msg/JointState"
    assert info["message_count"] == 2 * N
    assert info["start_ns"] == T0 and info["end_ns"] == T0 + (N - 1) * DT_NS + DT_NS // 2
    assert structctl(["bag", "info", str(bag)]) == 0
    assert "Count: 40" in capsys.readouterr().out


def test_export_csv_and_npz_values(bag, tmp_path):
    csv_path, npz_path = tmp_path / "s.csv", tmp_path / "s.npz"
    assert structctl(["bag", "export", str(bag), "--topic", "/sensors", "--format", "csv",
                      "-o", str(csv_path)]) == 0
    assert structctl(["bag", "export", str(bag), "--topic", "/sensors", "--format", "npz",
                      "-o", str(npz_path)]) == 0
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header == ["log_time_s", "stamp_s", "position.a", "position.b", "velocity.a",
                      "velocity.b", "effort.a", "effort.b"]
    table = np.genfromtxt(csv_path, delimiter=",", skip_header=1)
    npz = np.load(npz_path)
    i = np.arange(N, dtype=float)
    for data in (lambda c: table[:, header.index(c)], lambda c: npz[c]):
        np.testing.assert_array_equal(data("position.a"), i)
        np.testing.assert_array_equal(data("position.b"), 2 * i)
        np.testing.assert_array_equal(data("effort.a"), -i)
        np.testing.assert_allclose(data("stamp_s"), 100 + i + 0.25)
        np.testing.assert_allclose(data("log_time_s"), (T0 + i * DT_NS) * 1e-9)
    assert list(npz["columns"]) == header
    arr_path = tmp_path / "a.npz"
    assert structctl(["bag", "export", str(bag), "--topic", "/command_array", "--format", "npz",
                      "-o", str(arr_path)]) == 0
    arr = np.load(arr_path)
    np.testing.assert_array_equal(arr["data.0"], i)
    np.testing.assert_array_equal(arr["data.1"], -np.ones(N))


def test_bad_input_is_one_line_exit_2(bag, tmp_path, capsys):
    assert structctl(["bag", "export", str(bag), "--topic", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "'/nope'" in err and "/sensors" in err and "Traceback" not in err
    assert structctl(["bag", "info", str(tmp_path / "missing")]) == 2
    assert "no such directory" in capsys.readouterr().err


def test_recover_complete_bag_keeps_everything(bag, capsys):
    assert structctl(["bag", "recover", str(bag), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["messages_kept"] == 2 * N and report["files"][0]["was_complete"]


def run_play(bag, extra, expect):
    """Play ``bag`` in a subprocess; collect arrivals until ``expect(received)`` or timeout."""
    node = rclpy.create_node("bag_play_listener")
    got = {"/replayed": [], "/sensors": [], "/command_array": [], "/clock": []}

    def keep(topic):
        return lambda msg: got[topic].append((time.monotonic(), msg))

    node.create_subscription(JointState, "/replayed", keep("/replayed"), QOS)
    node.create_subscription(JointState, "/sensors", keep("/sensors"), QOS)
    node.create_subscription(Float64MultiArray, "/command_array", keep("/command_array"), QOS)
    node.create_subscription(Clock, "/clock", keep("/clock"), QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    proc = subprocess.Popen(
        [sys.executable, "-m", "structctl_ros.cli", "bag", "play", str(bag),
         "--remap", "/sensors:=/replayed", "--wait-for-subscribers", "1", *extra],
        cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while not expect(got) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
    finally:
        if proc.poll() is None:
            proc.terminate()
        out, err = proc.communicate(timeout=10)
        executor.shutdown()
        node.destroy_node()
    return got, proc.returncode, out + err


def test_play_timing_remap_and_clock(ros, bag):
    got, code, log = run_play(bag, ["--clock"], lambda g: len(g["/replayed"]) >= N
                              and len(g["/command_array"]) >= N)
    assert code == 0, log
    assert [int(m.position[0]) for _, m in got["/replayed"]] == list(range(N))
    assert [int(m.data[0]) for _, m in got["/command_array"]] == list(range(N))
    assert got["/sensors"] == []  # remapped away
    arrivals = sorted([t for t, _ in got["/replayed"]] + [t for t, _ in got["/command_array"]])
    recorded_span = ((N - 1) * DT_NS + DT_NS // 2) * 1e-9
    ratio = (arrivals[-1] - arrivals[0]) / recorded_span
    assert 0.5 < ratio < 3.0, ratio
    # Across topics, arrival order depends on DDS delivery (two writers), so it is not
    # asserted message by message; per-topic order and the overall span are (above).
    clock_ns = [m.clock.sec * 1_000_000_000 + m.clock.nanosec for _, m in got["/clock"]]
    assert clock_ns, "no /clock published"
    assert all(T0 <= c <= T0 + N * DT_NS for c in clock_ns)
    assert clock_ns == sorted(clock_ns)


def test_play_loops_and_rate(ros, bag):
    got, code, log = run_play(bag, ["--loops", "2", "--rate", "4", "--topics", "/command_array"],
                              lambda g: len(g["/command_array"]) >= 2 * N)
    assert code == 0, log
    assert [int(m.data[0]) for _, m in got["/command_array"]] == list(range(N)) * 2
    assert got["/replayed"] == []  # filtered out
    first = [t for t, _ in got["/command_array"][:N]]
    ratio = (first[-1] - first[0]) / ((N - 1) * DT_NS * 1e-9 / 4)
    assert 0.5 < ratio < 3.0, ratio


def test_play_clock_of_a_lockstep_bag_is_the_recorded_sample_time(ros, tmp_path):
    """A lockstep bag records ``/clock`` (sample time from 0). ``--clock`` must not add a
    second stream of its own (the recording's log time, ~1.75e9 s): a listener sees exactly
    the recorded sample times, in order, never jumping back."""
    path = tmp_path / "lockstep"
    writer = BagWriter(path, compression="zstd", chunk_size_bytes=2048)
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    writer.add_topic("/sensors", "sensor_msgs/msg/JointState")
    for i in range(N):
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(i * 1_000_000, 1_000_000_000)   # 1 kHz samples
        writer.write("/clock", serialize_message(clock), log_time_ns=T0 + i * DT_NS)
        writer.write("/sensors", serialize_message(joint_state(i)), log_time_ns=T0 + i * DT_NS + 1)
    writer.close()
    got, code, log = run_play(path, ["--clock"], lambda g: len(g["/replayed"]) >= N and len(g["/clock"]) >= N)
    assert code == 0, log
    clock_ns = [m.clock.sec * 1_000_000_000 + m.clock.nanosec for _, m in got["/clock"]]
    assert clock_ns == [i * 1_000_000 for i in range(N)], clock_ns[:10]
