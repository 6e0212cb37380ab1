"""Bare rclpy relay chain: the latency baseline of P1/P2 (no numerics, no structctl nodes).

Same topology, messages, sizes and QoS as the live suite: a plant-like process publishes
``applied`` (JointState effort, m values) then ``sensors`` (JointState position, p values)
at ``rate_hz`` from a plain rclpy wall timer; a relay "estimator" process answers each
``sensors`` message with an ``estimate`` (ns positions, same stamp); a relay "controller"
process answers each ``estimate`` with a ``command`` (m efforts, same stamp); the plant
measures the latency ``command arrival - publication of the sample it answers`` and the
timer period, exactly as ``plant_sim`` does. ``--lockstep``: no timer, the plant publishes
sample k+1 as soon as the command answering sample k arrives (``rtf`` = simulated time /
wall time between the first and the last publication, like plant_sim's lockstep). Every process is a plain ``rclpy.node.Node``
spun by ``rclpy.spin`` (SingleThreadedExecutor), reliable KEEP_LAST 100 volatile QoS.

``--realtime-priority P`` (P > 0): once its entities exist, every thread of the process (the
spinning thread and the DDS threads) runs SCHED_FIFO P -- the scheduling the suite's
``--realtime-priority`` gives its data path -- so that real-time cases compare like with like.

``python -m bench.relay_chain plant|estimator|controller --rate R --duration D --sizes p,m,ns
--out FILE.json``; :func:`run_chain` starts the three processes on a fresh domain and
returns the plant's statistics.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NS = 1_000_000_000


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=100, durability=DurabilityPolicy.VOLATILE)


def _joint_state(n: int, field: str):
    import array

    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.name = [f"c{i}" for i in range(n)]
    setattr(msg, field, array.array("d", [0.0] * n))
    return msg


def _realtime(priority: int) -> str | None:
    """SCHED_FIFO ``priority`` for every thread of this process (0: leave as is); the
    error text when the system refuses it (the run goes on time-shared, and says so)."""
    if priority <= 0:
        return None
    param = os.sched_param(int(priority))
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
    except OSError as exc:
        return f"SCHED_FIFO {priority}: {exc}"
    return None


def _relay(role: str, sizes: tuple[int, int, int], priority: int = 0) -> None:
    import rclpy
    from sensor_msgs.msg import JointState

    p, m, ns = sizes
    rclpy.init()
    node = rclpy.create_node(f"relay_{role}")
    if role == "estimator":
        out, src, extra = _joint_state(ns, "position"), "sensors", "applied"
        pub = node.create_publisher(JointState, "estimate", _qos())
    else:
        out, src, extra = _joint_state(m, "effort"), "estimate", None
        pub = node.create_publisher(JointState, "command", _qos())

    def relay(msg):
        out.header.stamp = msg.header.stamp
        pub.publish(out)

    node.create_subscription(JointState, src, relay, _qos())
    if extra:
        node.create_subscription(JointState, extra, lambda msg: None, _qos())
    _realtime(priority)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, Exception):  # noqa: BLE001 - shutdown by signal
        pass
    finally:
        rclpy.try_shutdown()


def _plant(rate_hz: float, duration_s: float, sizes: tuple[int, int, int], out_path: str,
           n_readers: int, lockstep: bool = False, priority: int = 0) -> None:
    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState

    p, m, _ = sizes
    n = int(round(duration_s * rate_hz))
    dt_ns = int(round(NS / rate_hz))
    rclpy.init()
    node = rclpy.create_node("relay_plant")
    pub_a = node.create_publisher(JointState, "applied", _qos())
    pub_y = node.create_publisher(JointState, "sensors", _qos())
    msg_a, msg_y = _joint_state(m, "effort"), _joint_state(p, "position")
    pub_ns = np.zeros(n, dtype=np.int64)
    latency = np.full(n, np.nan)
    ticks = np.zeros(n + 1, dtype=np.int64)
    state = {"k": 0, "started": False, "done": False, "t_start": time.monotonic()}

    def on_command(msg):
        k = (msg.header.stamp.sec * NS + msg.header.stamp.nanosec) // dt_ns
        if 0 <= k < n and pub_ns[k]:
            latency[k] = (time.monotonic_ns() - pub_ns[k]) / NS
            if lockstep and k == state["k"] - 1:
                tick()

    def tick():
        k = state["k"]
        ticks[k] = time.monotonic_ns()
        if k >= n:
            state["done"] = True
            return
        sec, nsec = divmod(k * dt_ns, NS)
        for msg in (msg_a, msg_y):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        pub_ns[k] = time.monotonic_ns()
        pub_a.publish(msg_a)
        pub_y.publish(msg_y)
        state["k"] = k + 1

    node.create_subscription(JointState, "command", on_command, _qos())
    # discovery: wait for the relays (estimator on sensors, controller answering on command)
    while rclpy.ok() and not (pub_y.get_subscription_count() >= n_readers
                              and node.count_publishers("command") >= 1):
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() - state["t_start"] > 60:
            raise SystemExit("relay_chain plant: relays not discovered within 60 s")
    time.sleep(0.5)  # let the reliable endpoints match both ways
    scheduling_error = _realtime(priority)
    timer = None if lockstep else node.create_timer(1.0 / rate_hz, tick)
    if lockstep:
        tick()
    while rclpy.ok() and not state["done"]:
        rclpy.spin_once(node, timeout_sec=0.1)
        if lockstep and state["k"] >= n and np.isfinite(latency[n - 1]):
            break
    if timer is not None:
        timer.cancel()
    end = time.monotonic() + 0.5  # late commands of the last samples
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    period = np.diff(ticks) / NS
    stats = _stats(latency, period, 1.0 / rate_hz)
    from bench.common import WARMUP_S, latency_stats

    stats["steady"] = latency_stats(latency, warmup_samples=int(round(WARMUP_S * rate_hz)))
    span = (pub_ns[n - 1] - pub_ns[0]) / NS
    stats["rtf"] = (n - 1) / rate_hz / span if n > 1 and span > 0 else None
    if scheduling_error:
        stats["scheduling_error"] = scheduling_error
    Path(out_path).write_text(json.dumps(stats))
    rclpy.try_shutdown()


def _stats(latency, period, period_s: float, *, deadline_factor: float = 1.5) -> dict:
    """The plant_sim statistics (same definitions as ``LoopTiming``) of a relay run."""
    import numpy as np

    lat = latency[np.isfinite(latency)]
    out = {"samples": int(latency.size), "answered": int(lat.size),
           "deadline_misses": int(np.sum(period > deadline_factor * period_s)),
           "period_s_count": int(period.size), "nominal_period_s": period_s}
    for name, arr in (("latency_s", lat), ("period_s", period)):
        if arr.size:
            p50, p99 = np.percentile(arr, [50, 99])
            out |= {f"{name}_mean": float(arr.mean()), f"{name}_std": float(arr.std()),
                    f"{name}_p50": float(p50), f"{name}_p99": float(p99), f"{name}_max": float(arr.max())}
    return out


def run_chain(rate_hz: float, duration_s: float, sizes: tuple[int, int, int], *,
              lockstep: bool = False, timeout_s: float = 120.0, realtime_priority: int = 0) -> dict:
    """Start plant, estimator and controller relays on a fresh domain; the plant's stats."""
    from bench.common import ros_env, stop_sessions

    env = ros_env(salt=11)
    size_arg = ",".join(str(s) for s in sizes)
    with tempfile.TemporaryDirectory(prefix="relay_chain_") as tmp:
        out = Path(tmp) / "plant.json"
        base = [sys.executable, "-m", "bench.relay_chain"]
        common = ["--rate", str(rate_hz), "--duration", str(duration_s), "--sizes", size_arg,
                  "--realtime-priority", str(int(realtime_priority))]
        procs = [subprocess.Popen(base + [role] + common, env=env, cwd=REPO, start_new_session=True,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                 for role in ("estimator", "controller")]
        plant = subprocess.Popen(base + ["plant", *common, "--out", str(out)]
                                 + (["--lockstep"] if lockstep else []), env=env, cwd=REPO,
                                 start_new_session=True, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
        try:
            _, err = plant.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            err = "timeout"
        finally:
            stop_sessions([plant, *procs])
        if not out.exists():
            raise RuntimeError(f"relay chain produced no result: {err[-2000:] if err else plant.returncode}")
        return json.loads(out.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.relay_chain")
    ap.add_argument("role", choices=("plant", "estimator", "controller"))
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--sizes", default="2,1,4", help="p,m,ns: sensors, actuators, estimate states")
    ap.add_argument("--out", default="")
    ap.add_argument("--readers", type=int, default=1, help="readers of sensors before the start")
    ap.add_argument("--lockstep", action="store_true", help="publish sample k+1 on the command for k")
    ap.add_argument("--realtime-priority", type=int, default=0, help="SCHED_FIFO priority of all threads; 0 = off")
    args = ap.parse_args(argv)
    sizes = tuple(int(s) for s in args.sizes.split(","))
    if args.role == "plant":
        _plant(args.rate, args.duration, sizes, args.out, args.readers, args.lockstep, args.realtime_priority)
    else:
        _relay(args.role, sizes, args.realtime_priority)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
