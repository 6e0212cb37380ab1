"""P6: recorder throughput (highest zero-drop rate) and bag-writer cost per message.

(a) A publisher process sends pre-serialized ``sensor_msgs/JointState`` messages
(``CHANNELS`` names + positions, like the suite's ``sensors``) round-robin on 3 topics
at a total target rate (1k ... 20k msg/s; a fixed count per rate), paced by the wall
clock, with the suite's data QoS (``sensor_qos``: reliable, keep_last 100). The header
stamp carries the per-topic sequence number. Ours: ``python -m
structctl_ros.nodes.recorder`` (autostart, default queue depth and chunking) records
into a bag; the messages in the bag (:class:`BagReader`, unique stamps) are compared
with the count sent. Baseline: a bare rclpy sink process (same raw subscriptions and QoS
as the recorder, an executor ``spin_once`` loop, counting only). The recorder takes its
messages on a ``HotLoop`` thread (raw wait set, all ready subscriptions drained per wake),
so it may beat the baseline; before that change (executor ``spin_once`` per message) it
ingested at most ~4,000 msg/s and was drop-free only up to 2,000 msg/s. Figures: delivered fraction per
rate (``ratio = baseline / ours``: 1 = as lossless as the bare sink) and the highest
achieved rate with zero drops as a time per message (``ratio = baseline / ours`` =
our rate / the sink's rate).

(b) The same kind of messages written with :class:`BagWriter` versus the raw
``mcap.writer.Writer`` on a plain buffered file (same chunk size and compression,
pre-serialized bytes, no rclpy): time per message of the write loop plus close
(``ratio = raw / ours``, a speed-up: < 1 is our overhead), for ``none`` and ``zstd``.

``python -m bench.p6_recorder publish|sink ...`` are the helper processes of (a).
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .common import figure, time_once
from .live_chain import REPO, _env
from .relay_chain import _joint_state

NAME = "p6_recorder"
MSG_TYPE = "sensor_msgs/msg/JointState"
CHANNELS = 16
TOPICS = ("/p6/sensors_0", "/p6/sensors_1", "/p6/sensors_2")
RATES = (1000, 2000, 5000, 10000, 20000)
COUNT = 6000                      # per rate, summed over the topics (2x the recorder depth per topic)
SMOKE_RATES = (1000, 5000)
SMOKE_DURATION_S = 1.0            # smoke: count = rate x 1 s
WRITE_COUNT, SMOKE_WRITE_COUNT = 30000, 3000
WRITE_REPEATS, SMOKE_WRITE_REPEATS = 5, 3
COMPRESSIONS = ("none", "zstd")
SINK_NODE = "p6_sink"
STATS_PERIOD_S = 0.2
RECORDER_STATS = "/diagnostics"   # the recorder reports its counts there (the sink on ~/stats)
BASELINE_SINK = "bare rclpy sink (raw subscriptions, recorder QoS, executor spin_once loop, counting only)"
BASELINE_RAW = "raw mcap.writer.Writer on a buffered file (same chunk size/compression, pre-serialized bytes)"


# --------------------------------------------------------------------- messages

def messages(n: int, *, channels: int = CHANNELS, seed: int = 6) -> list[bytes]:
    """``n`` serialized JointState messages (random positions, stamp = index // 3)."""
    import array
    import random

    from rclpy.serialization import serialize_message

    rng, msg, out = random.Random(seed), _joint_state(channels, "position"), []
    for i in range(n):
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1, i // len(TOPICS)
        msg.position = array.array("d", [rng.gauss(0.0, 1e-3) for _ in range(channels)])
        out.append(bytes(serialize_message(msg)))
    return out


def _set_sequence(buf: bytearray, k: int) -> None:
    struct.pack_into("<iI", buf, 4, 1, k)  # header.stamp after the 4-byte CDR encapsulation


# --------------------------------------------------------------------- helper processes

def _publish(rate: float, count: int, topics: list[str], stats_topic: str, out_path: str) -> None:
    import rclpy
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from structctl_ros.nodes.qos import sensor_qos

    rclpy.init()
    node = rclpy.create_node("p6_publisher")
    pubs = [node.create_publisher(JointState, t, sensor_qos()) for t in topics]
    last = {"stats": {}, "t": time.monotonic()}

    def on_stats(doc):
        if doc.get("total") != last["stats"].get("total"):
            last["t"] = time.monotonic()
        last["stats"] = doc

    if stats_topic == RECORDER_STATS:   # the recorder's counts: its /diagnostics status
        from diagnostic_msgs.msg import DiagnosticArray

        def on_diagnostics(msg):
            for st in msg.status:
                if st.name == "/recorder":
                    values = {kv.key: kv.value for kv in st.values}
                    on_stats({k: int(values[k]) for k in ("total", "write_errors") if k in values})

        node.create_subscription(DiagnosticArray, stats_topic, on_diagnostics, 10)
    else:
        node.create_subscription(String, stats_topic, lambda msg: on_stats(json.loads(msg.data)), 10)
    deadline = time.monotonic() + 60
    while not all(p.get_subscription_count() >= 1 for p in pubs) or not last["stats"]:
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > deadline:
            raise SystemExit("p6 publisher: receiver not discovered within 60 s")
    end = time.monotonic() + 0.5  # let the reliable endpoints match both ways
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    buf, n_topics, sent = bytearray(messages(1)[0]), len(pubs), 0
    t0 = time.perf_counter()
    while sent < count:
        due = min(count, int((time.perf_counter() - t0) * rate) + 1)
        if due <= sent:
            time.sleep(min(5e-4, max(0.0, sent / rate - (time.perf_counter() - t0))))
            continue
        for i in range(sent, due):
            _set_sequence(buf, i // n_topics)
            pubs[i % n_topics].publish(bytes(buf))
        sent = due
    elapsed = time.perf_counter() - t0
    acked = all(p.wait_for_all_acked(Duration(seconds=10)) for p in pubs)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and last["stats"].get("total", 0) < count \
            and time.monotonic() - last["t"] < 1.0:
        rclpy.spin_once(node, timeout_sec=0.05)
    Path(out_path).write_text(json.dumps({"sent": sent, "elapsed_s": elapsed, "acked": acked,
                                          "achieved_msg_s": sent / elapsed if elapsed > 0 else None,
                                          "receiver_stats": last["stats"]}))
    rclpy.try_shutdown()


def _sink(topics: list[str]) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from structctl_ros.nodes.recorder_config import PARAMETER_DEFAULTS

    rclpy.init()
    node = rclpy.create_node(SINK_NODE)
    counts = dict.fromkeys(topics, 0)

    def on_message(topic, data):
        counts[topic] += 1

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(PARAMETER_DEFAULTS["queue_depth"]),
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    for t in topics:
        node.create_subscription(JointState, t, functools.partial(on_message, t), qos, raw=True)
    stats = node.create_publisher(String, "~/stats", 10)
    node.create_timer(STATS_PERIOD_S, lambda: stats.publish(String(data=json.dumps({"total": sum(counts.values())}))))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    print(json.dumps({"topics": counts}), flush=True)
    rclpy.try_shutdown()


# --------------------------------------------------------------------- (a) orchestration

def _stop(proc: subprocess.Popen, timeout_s: float = 20.0) -> str:
    """SIGINT the process group (SIGKILL after ``timeout_s``); its stdout."""
    for sig in (signal.SIGINT, signal.SIGKILL):
        try:
            if proc.poll() is None:
                os.killpg(proc.pid, sig)
            return proc.communicate(timeout=timeout_s)[0] or ""
        except (ProcessLookupError, subprocess.TimeoutExpired):
            continue
    return ""


def bag_counts(bag: Path) -> dict:
    """Messages in the bag, unique ``(topic, stamp)`` pairs, recorder ingest rate (msg/s
    between the first and the last log time)."""
    from structctl_ros.bag.reader import BagReader
    from structctl_ros.nodes.bag_topics import header_stamp_ns

    reader = BagReader(bag)
    info = reader.info()
    unique = len({(m.topic, header_stamp_ns(m.data)) for m in reader.messages()})
    span = info.duration_ns * 1e-9
    return {"in_bag": info.message_count, "received": unique,
            "ingest_msg_s": (info.message_count - 1) / span if span > 0 else None}


def load_run(kind: str, rate: float, count: int, tmp: Path, env: dict) -> dict:
    """One publisher run against ``kind`` = ``recorder`` | ``sink``; counts received."""
    bag = tmp / f"bag_{int(rate)}"
    if kind == "recorder":
        cmd = ["structctl_ros.nodes.recorder", "--topics", *TOPICS, "-o", str(bag), "--ros-args",
               "-p", f"stats_period_s:={STATS_PERIOD_S}", "-p", "discovery_period_s:=0.2"]
        stats_topic = RECORDER_STATS
    else:
        cmd, stats_topic = ["bench.p6_recorder", "sink", "--topics", *TOPICS], f"/{SINK_NODE}/stats"
    out = tmp / f"pub_{kind}_{int(rate)}.json"
    with open(tmp / f"{kind}_{int(rate)}.log", "w") as log:
        receiver = subprocess.Popen([sys.executable, "-m", *cmd], cwd=REPO, env=env, stdout=subprocess.PIPE,
                                    stderr=log, text=True, start_new_session=True)
        try:
            pub = subprocess.run([sys.executable, "-m", "bench.p6_recorder", "publish", "--rate", str(rate),
                                  "--count", str(count), "--stats-topic", stats_topic, "--out", str(out),
                                  "--topics", *TOPICS], cwd=REPO, env=env, capture_output=True, text=True,
                                 timeout=90 + 3 * count / rate)
        finally:
            stdout = _stop(receiver)
    if not out.exists():
        raise RuntimeError(f"p6 publisher produced no result ({kind}, {rate}): {pub.stderr[-2000:]}")
    res = json.loads(out.read_text())
    if kind == "recorder":
        res.update(bag_counts(bag))
    else:
        lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
        res["received"] = sum(json.loads(lines[-1])["topics"].values()) if lines else 0
    res["drop_fraction"] = 1.0 - res["received"] / res["sent"]
    return res


def _max_zero_drop(runs: list[dict]) -> tuple[float | None, bool]:
    """Highest achieved rate among the zero-drop runs; True if that is the highest rate tried."""
    ok = [r["achieved_msg_s"] for r in runs if r["received"] == r["sent"]]
    return (max(ok) if ok else None), bool(runs) and runs[-1]["received"] == runs[-1]["sent"]


def throughput(smoke: bool) -> list[dict]:
    rates = SMOKE_RATES if smoke else RATES
    env = _env()
    env["ROS_DOMAIN_ID"] = str(150 + (os.getpid() + int(time.time())) % 50)
    out, runs = [], {"recorder": [], "sink": []}
    with tempfile.TemporaryDirectory(prefix="bench_p6_") as tmp:
        for rate in rates:
            count = int(rate * SMOKE_DURATION_S) if smoke else COUNT
            for kind in ("sink", "recorder"):
                runs[kind].append(load_run(kind, rate, count, Path(tmp), env))
            ours, base = runs["recorder"][-1], runs["sink"][-1]
            out.append(figure(
                "recorder_delivered_fraction", f"target {rate} msg/s, {count} msgs, 3 topics x {CHANNELS} ch",
                ours["received"] / ours["sent"], "fraction", base["received"] / base["sent"],
                baseline=BASELINE_SINK, drop_fraction=ours["drop_fraction"],
                baseline_drop_fraction=base["drop_fraction"], sent=ours["sent"], recorded=ours["received"],
                in_bag=ours["in_bag"], baseline_received=base["received"], ingest_msg_s=ours["ingest_msg_s"],
                achieved_msg_s=ours["achieved_msg_s"], baseline_achieved_msg_s=base["achieved_msg_s"],
                acked=ours["acked"], baseline_acked=base["acked"],
                write_errors=ours["receiver_stats"].get("write_errors")))
    (ours_rate, ours_top), (base_rate, base_top) = _max_zero_drop(runs["recorder"]), _max_zero_drop(runs["sink"])
    per = None if ours_rate is None else 1e6 / ours_rate
    base = None if base_rate is None else 1e6 / base_rate
    out.append(figure("recorder_max_zero_drop_rate", f"time per message at the highest zero-drop rate "
                      f"(rates {', '.join(map(str, rates))} msg/s)", per, "us", base, baseline=BASELINE_SINK,
                      rate_msg_s=ours_rate, baseline_rate_msg_s=base_rate, lower_bound=ours_top,
                      baseline_lower_bound=base_top,
                      baseline_status="ok" if base is not None else "drops at every rate"))
    return out


# --------------------------------------------------------------------- (b) writer cost

def _ours(path: Path, compression: str, chunk: int):
    from structctl_ros.bag.writer import BagWriter

    w = BagWriter(path, compression=compression, chunk_size_bytes=chunk)
    for t in TOPICS:
        w.add_topic(t, MSG_TYPE)
    return (lambda key, t, data: w.write(key, data, log_time_ns=t, publish_time_ns=t)), TOPICS, w.close


def _raw(path: Path, compression: str, chunk: int):
    from mcap.writer import CompressionType, Writer

    from structctl_ros.bag.msgdefs import message_definition

    path.mkdir(parents=True)
    stream = open(path / "raw.mcap", "wb")
    w = Writer(stream, chunk_size=chunk, compression=CompressionType[compression.upper()])
    w.start(profile="ros2", library="raw")
    sid = w.register_schema(name=MSG_TYPE, encoding="ros2msg", data=message_definition(MSG_TYPE).encode())
    keys = tuple(w.register_channel(topic=t, message_encoding="cdr", schema_id=sid) for t in TOPICS)

    def close():
        w.finish()
        stream.close()

    return (lambda key, t, data: w.add_message(key, log_time=t, data=data, publish_time=t)), keys, close


def write_times(factories: dict, directory: Path, compression: str, data: list[bytes],
                repeats: int) -> dict[str, dict]:
    """Per writer: seconds per message of the write loop + close (min / median over fresh
    bags, the writers interleaved per repeat), setup seconds, file bytes."""
    from structctl_ros.nodes.recorder_config import PARAMETER_DEFAULTS

    chunk = int(PARAMETER_DEFAULTS["chunk_size_bytes"])
    res = {name: {"per": [], "setup": [], "bytes": 0} for name in factories}
    for r in range(repeats):
        for name, factory in factories.items():
            path = directory / f"{name}_{compression}_{r}"
            setup_s, (write, keys, close) = time_once(lambda: factory(path, compression, chunk))

            def loop():
                for i, msg in enumerate(data):
                    write(keys[i % 3], 1_000_000_000 + i * 1000, msg)
                close()

            res[name]["per"].append(time_once(loop)[0] / len(data))
            res[name]["setup"].append(setup_s)
            res[name]["bytes"] = sum(f.stat().st_size for f in path.glob("*.mcap"))
    out = {}
    for name, v in res.items():
        per = sorted(v["per"])
        out[name] = {"min": per[0], "median": per[len(per) // 2], "setup_s": min(v["setup"]), "bytes": v["bytes"]}
    return out


def writer_cost(smoke: bool) -> list[dict]:
    n = SMOKE_WRITE_COUNT if smoke else WRITE_COUNT
    repeats = SMOKE_WRITE_REPEATS if smoke else WRITE_REPEATS
    data = messages(n)
    out = []
    with tempfile.TemporaryDirectory(prefix="bench_p6w_") as tmp:
        for c in COMPRESSIONS:
            t = write_times({"raw": _raw, "ours": _ours}, Path(tmp), c, data, repeats)
            raw, ours = t["raw"], t["ours"]
            out.append(figure("bag_write_time_per_message", f"compression={c}, {n} msgs x {len(data[0])} B, "
                              "3 topics, 1 MiB chunks", ours["min"] * 1e6, "us", raw["min"] * 1e6,
                              baseline=BASELINE_RAW, median_us=ours["median"] * 1e6,
                              baseline_median_us=raw["median"] * 1e6, setup_s=ours["setup_s"],
                              baseline_setup_s=raw["setup_s"], file_bytes=ours["bytes"],
                              baseline_file_bytes=raw["bytes"], repeats=repeats))
    return out


def run(smoke: bool) -> list[dict]:
    return writer_cost(smoke) + throughput(smoke)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.p6_recorder")
    ap.add_argument("role", choices=("publish", "sink"))
    ap.add_argument("--topics", nargs="+", default=list(TOPICS))
    ap.add_argument("--rate", type=float, default=1000.0, help="total msg/s over the topics")
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--stats-topic", default=RECORDER_STATS)
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    if args.role == "publish":
        _publish(args.rate, args.count, args.topics, args.stats_topic, args.out)
    else:
        _sink(args.topics)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
