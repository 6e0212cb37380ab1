"""BagWriter output is a rosbag2 bag: rosbags and the mcap reader decode every message."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from structctl_ros.bag.msgdefs import SEPARATOR, message_definition
from structctl_ros.bag.reader import BagReader
from structctl_ros.bag.recover import recover
from structctl_ros.bag.metadata import QosProfile
from structctl_ros.bag.writer import BagWriter
from structctl_ros.bag.errors import BagError

T0 = 1_700_000_000_000_000_000
N = 60


def joint_state(i: int) -> JointState:
    # velocity and effort filled: rmw_fastrtps' serialize_message pads messages with
    # empty float64 sequences by 8 bytes, which rosbags rejects as a size mismatch
    # (messages received from DDS are exact; see the recorder tests).
    msg = JointState(name=["x1", "x2"], position=[0.1 * i, -0.2 * i],
                     velocity=[float(i), 2.0], effort=[0.5, -float(i)])
    msg.header.stamp.sec, msg.header.stamp.nanosec = i, 1000 * i
    msg.header.frame_id = "base"
    return msg


def multiarray(i: int) -> Float64MultiArray:
    return Float64MultiArray(data=[float(i), i * 0.5, -1.0])


def diagnostics(i: int) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp.sec = i
    msg.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name="plant", message=f"m{i}",
                                   values=[KeyValue(key="k", value=str(i))])]
    return msg


TOPICS = {
    "/sensors": ("sensor_msgs/msg/JointState", joint_state),
    "/command_array": ("std_msgs/msg/Float64MultiArray", multiarray),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", diagnostics),
}


def write_bag(path, *, n=N, **options):
    writer = BagWriter(path, **options)
    for name, (msg_type, _) in TOPICS.items():
        writer.add_topic(name, msg_type, qos_profiles=[QosProfile(depth=100)])
    for i in range(n):
        for k, (name, (_, make)) in enumerate(TOPICS.items()):
            writer.write(name, serialize_message(make(i)), log_time_ns=T0 + i * 1_000_000 + k)
    return writer.close()


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_rosbags_decodes_every_message(tmp_path, compression):
    bag = tmp_path / "run"
    write_bag(bag, compression=compression, chunk_size_bytes=4096)
    seen = {name: [] for name in TOPICS}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            k: v[0] for k, v in TOPICS.items()}
        for conn, stamp, raw in reader.messages():
            seen[conn.topic].append((stamp, reader.deserialize(raw, conn.msgtype)))
    assert {k: len(v) for k, v in seen.items()} == {k: N for k in TOPICS}
    for i, (stamp, msg) in enumerate(seen["/sensors"]):
        assert stamp == T0 + i * 1_000_000
        assert list(msg.name) == ["x1", "x2"]
        np.testing.assert_array_equal(msg.position, [0.1 * i, -0.2 * i])
        np.testing.assert_array_equal(msg.effort, [0.5, -float(i)])
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (i, 1000 * i)
    for i, (_, msg) in enumerate(seen["/command_array"]):
        np.testing.assert_array_equal(msg.data, [float(i), i * 0.5, -1.0])
    for i, (_, msg) in enumerate(seen["/diagnostics"]):
        assert msg.status[0].message == f"m{i}" and msg.status[0].values[0].value == str(i)


def test_mcap_reader_with_ros2_decoder(tmp_path):
    bag = tmp_path / "run"
    summary = write_bag(bag, compression="zstd")
    with open(summary.files[0], "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        schemas = reader.get_summary().schemas.values()
        assert {s.encoding for s in schemas} == {"ros2msg"}
        values = [(ch.topic, msg) for _, ch, _, msg in reader.iter_decoded_messages(
            topics=["/command_array"])]
    assert [list(m.data) for _, m in values] == [[float(i), i * 0.5, -1.0] for i in range(N)]
    decoded = list(BagReader(bag).decoded(topics=["/sensors"]))
    assert [list(m.velocity) for _, m in decoded] == [[float(i), 2.0] for i in range(N)]


def test_channel_metadata_and_rosbag2_record(tmp_path):
    bag = tmp_path / "run"
    summary = write_bag(bag)
    with open(summary.files[0], "rb") as stream:
        reader = make_reader(stream)
        channels = reader.get_summary().channels.values()
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    for ch in channels:
        assert ch.message_encoding == "cdr"
        qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "reliable" and qos[0]["depth"] == 100
        assert qos[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
    embedded = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    assert embedded["version"] == 9 and embedded["message_count"] == 3 * N


def test_metadata_yaml(tmp_path):
    bag = tmp_path / "run"
    write_bag(bag)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "kilted"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["message_count"] == 3 * N
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == (N - 1) * 1_000_000 + 2
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {k: N for k in TOPICS}
    meta = info["topics_with_message_count"][0]["topic_metadata"]
    assert meta["offered_qos_profiles"][0]["history"] == "keep_last"
    assert meta["type_description_hash"].startswith("RIHS01_")
    assert [f["path"] for f in info["files"]] == ["run_0.mcap"]
    assert info["files"][0]["message_count"] == 3 * N
    assert (info["compression_format"], info["compression_mode"]) == ("", "")


@pytest.mark.parametrize("split", [{"max_bag_size_bytes": 6000}, {"max_bag_duration_s": 0.01}])
def test_splitting_gives_several_readable_files(tmp_path, split):
    bag = tmp_path / "split"
    summary = write_bag(bag, chunk_size_bytes=1500, **split)
    names = [p.name for p in summary.files]
    assert len(names) > 2 and names == [f"split_{i}.mcap" for i in range(len(names))]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == names
    assert sum(f["message_count"] for f in info["files"]) == 3 * N
    with AnyReader([bag]) as reader:
        stamps = [t for _, t, _ in reader.messages()]
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
    assert len(stamps) == 3 * N and stamps == sorted(stamps)
    assert BagReader(bag).info().message_count == 3 * N


def test_schema_text_is_rosbag2_concatenation():
    text = message_definition("sensor_msgs/msg/JointState")
    parts = text.split(f"\n{SEPARATOR}\n")
    assert "std_msgs/Header header" in parts[0]
    assert [p.splitlines()[0] for p in parts[1:]] == [
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert "uint32 nanosec" in parts[2]


def test_recover_truncated_file(tmp_path):
    bag = tmp_path / "cut"
    summary = write_bag(bag, chunk_size_bytes=2000)
    data = summary.files[0].read_bytes()
    summary.files[0].write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(BagError, match="recover"):
        BagReader(bag)
    report = recover(bag)
    assert 0 < report.messages_kept < 3 * N
    with AnyReader([bag]) as reader:
        assert sum(1 for _ in reader.messages()) == report.messages_kept
    # what survived is a prefix of what was written
    vals = [m.data[0] for _, m in BagReader(bag).decoded(topics=["/command_array"])]
    assert vals == [float(i) for i in range(len(vals))]


def test_bad_options_raise_bag_error(tmp_path):
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "a", compression="gzip")
    with pytest.raises(BagError, match="chunk_size_bytes"):
        BagWriter(tmp_path / "b", chunk_size_bytes=-1)
    writer = BagWriter(tmp_path / "c")
    with pytest.raises(BagError, match="not registered"):
        writer.write("/x", b"\x00\x01\x00\x00", log_time_ns=1)
    with pytest.raises(BagError, match="pkg/msg/Type"):
        writer.add_topic("/x", "not a type")
    writer.close()
    with pytest.raises(BagError, match="exists"):
        BagWriter(tmp_path / "c")
