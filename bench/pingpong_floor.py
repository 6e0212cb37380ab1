"""The platform's floor for closed-loop latency: a two-hop Fast DDS ping-pong (P1's floor).

The composed chain is two DDS hops: plant -> (estimator + controller) -> plant. This is the
same pair of hops with nothing else: a ``ping`` process publishes, at ``rate_hz`` on
absolute deadlines, a serialized ``sensor_msgs/JointState`` with ``p`` positions (the
scenario's sensor channels); a ``pong`` process answers each with a JointState of ``m``
efforts (its actuator channels) carrying the same stamp. The round trip is ``pong arrival
- ping publication`` of the sample it answers, as the plant measures ``sensors`` ->
``command``.

Like the suite's data path: pre-serialized messages (:class:`structctl_ros.nodes.cdr.
JointStateTemplate`, only the stamp is patched per sample), raw subscriptions, the stamp
read with :func:`~structctl_ros.nodes.cdr.parse_joint_state`, the data QoS
(:func:`~structctl_ros.nodes.qos.sensor_qos`: reliable, keep_last 100, volatile), each
process's data served by the suite's :class:`~structctl_ros.nodes.hotloop.HotLoop` (a
wait set over the one data subscription; the ping's periodic tick), which also applies the
scheduling: ``--realtime-priority P`` > 0 puts the hot thread and the DDS threads at
SCHED_FIFO P (the main thread P - 1), exactly what ``--realtime-priority`` does to the
suite. No numerics, no decoding of values, no lifecycle, no ``applied`` / ``truth``
topics: no chain of these two hops can be faster on this machine.

``python -m bench.pingpong_floor pong --sizes p,m [--realtime-priority P]`` and
``... ping --rate R --duration D --sizes p,m --out FILE.json [--warmup W]``;
:func:`run_pingpong` starts both on a fresh domain and returns the ping's statistics.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NS = 1_000_000_000
DISCOVERY_TIMEOUT_S = 60.0
MATCH_WAIT_S = 0.5     # after discovery: let the reliable endpoints match both ways
LATE_WAIT_S = 0.5      # after the last ping: answers still on their way


def _names(prefix: str, n: int) -> list[str]:
    return [f"{prefix}{i}" for i in range(n)]


def _hot_loop(node, topic: str, callback, priority: int):
    """The suite's hot loop on ``node`` with one raw data subscription on ``topic``."""
    from sensor_msgs.msg import JointState

    from structctl_ros.nodes.hotloop import HotLoop
    from structctl_ros.nodes.qos import sensor_qos

    loop = HotLoop(node)
    loop.subscribe(JointState, topic, callback, sensor_qos(), raw=True)
    loop.realtime_priority = int(priority)
    return loop


def _pong(sizes: tuple[int, int], priority: int) -> None:
    """Answer every ``ping`` with a ``pong`` of ``m`` efforts and the same stamp, until SIGINT."""
    import gc

    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState

    from structctl_ros.nodes.cdr import JointStateTemplate, parse_joint_state
    from structctl_ros.nodes.qos import sensor_qos

    _, m = sizes
    rclpy.init()
    node = rclpy.create_node("floor_pong")
    pub = node.create_publisher(JointState, "pong", sensor_qos())
    template = JointStateTemplate(_names("u", m), field="effort")
    values = np.zeros(m)

    def on_ping(data: bytes) -> None:
        parsed = parse_joint_state(data)
        if parsed is not None:
            pub.publish(template.encode(parsed.stamp_ns, values))

    loop = _hot_loop(node, "ping", on_ping, priority)
    gc.collect()
    gc.freeze()
    loop.start()
    try:
        while rclpy.ok():
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        loop.destroy()
        rclpy.try_shutdown()


def _ping(rate_hz: float, duration_s: float, sizes: tuple[int, int], out_path: str, priority: int,
          warmup_s: float) -> None:
    """Publish ``rate_hz * duration_s`` pings on absolute deadlines; write the statistics."""
    import gc

    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState

    from bench.common import latency_stats
    from structctl_ros.nodes.cdr import JointStateTemplate, parse_joint_state
    from structctl_ros.nodes.qos import sensor_qos

    p, _ = sizes
    n = int(round(duration_s * rate_hz))
    dt_ns = int(round(NS / rate_hz))
    rclpy.init()
    node = rclpy.create_node("floor_ping")
    pub = node.create_publisher(JointState, "ping", sensor_qos())
    template = JointStateTemplate(_names("y", p), field="position")
    values = np.zeros(p)
    pub_ns = np.zeros(n, dtype=np.int64)
    back_ns = np.zeros(n, dtype=np.int64)
    ticks = np.zeros(n + 1, dtype=np.int64)
    state = {"k": 0, "done": False}

    def on_pong(data: bytes) -> None:
        now = time.monotonic_ns()
        parsed = parse_joint_state(data)
        if parsed is None:
            return
        k = parsed.stamp_ns // dt_ns
        if 0 <= k < n and pub_ns[k] and not back_ns[k]:
            back_ns[k] = now

    def tick() -> None:
        k = state["k"]
        ticks[k] = time.monotonic_ns()
        if k >= n:
            state["done"] = True
            loop.clear_periodic()
            return
        data = template.encode(k * dt_ns, values)
        pub_ns[k] = time.monotonic_ns()
        pub.publish(data)
        state["k"] = k + 1

    loop = _hot_loop(node, "pong", on_pong, priority)
    give_up = time.monotonic() + DISCOVERY_TIMEOUT_S
    while not (pub.get_subscription_count() >= 1 and node.count_publishers("pong") >= 1):
        if time.monotonic() > give_up:
            raise SystemExit(f"pingpong_floor ping: no pong within {DISCOVERY_TIMEOUT_S:g} s")
        time.sleep(0.02)
    time.sleep(MATCH_WAIT_S)
    gc.collect()
    gc.freeze()
    loop.start()
    loop.set_periodic(1.0 / rate_hz, tick)
    while not state["done"]:
        time.sleep(0.02)
    time.sleep(LATE_WAIT_S)
    loop.stop()
    latency = np.where(back_ns > 0, (back_ns - pub_ns) / NS, np.nan)
    period = np.diff(ticks) / NS
    stats = latency_stats(latency, warmup_samples=int(round(warmup_s * rate_hz)))
    finite = latency[np.isfinite(latency)]
    stats |= {"rate_hz": rate_hz, "duration_s": duration_s, "sizes": list(sizes), "hops": 2,
              "realtime_priority": priority, "pings": n,
              "latency_s_max_with_warmup": float(finite.max()) if finite.size else None,
              "period_s_count": int(period.size), "period_s_max": float(period.max()),
              "deadline_misses": int(np.sum(period > 1.5 / rate_hz)),
              "scheduling_error": loop.priority_error}
    Path(out_path).write_text(json.dumps(stats))
    loop.destroy()
    rclpy.try_shutdown()


def run_pingpong(rate_hz: float, duration_s: float, sizes: tuple[int, int], *, realtime_priority: int = 0,
                 warmup_s: float | None = None, timeout_s: float | None = None) -> dict:
    """Run the ping-pong in two processes on a fresh ROS domain.

    Parameters
    ----------
    rate_hz : float
        Ping rate (Hz), absolute deadlines.
    duration_s : float
        Pings sent = ``round(duration_s * rate_hz)``.
    sizes : (p, m)
        Channels of the ping (positions) and of the pong (efforts).
    realtime_priority : int
        SCHED_FIFO priority of both processes' data paths; 0 = time-shared.
    warmup_s : float, optional
        Leading time left out of the statistics (default ``bench.common.WARMUP_S``).
    timeout_s : float, optional
        Cap on the whole run (default ``duration_s * 3 + 120``).

    Returns
    -------
    dict
        :func:`bench.common.latency_stats` of the round trip (``latency_s_p50`` / ``_p99`` /
        ``_max`` in s, ``samples``, ``answered``, ``warmup_samples``) plus ``pings``,
        ``latency_s_max_with_warmup``, the ping's tick ``period_s_max`` /
        ``deadline_misses``, ``scheduling_error`` (None when applied) and the arguments.

    Raises
    ------
    RuntimeError
        The ping wrote no result (its stderr tail in the message).
    """
    from bench.common import WARMUP_S, ros_env, stop_sessions

    warmup = WARMUP_S if warmup_s is None else float(warmup_s)
    env = ros_env(salt=23)
    base = [sys.executable, "-m", "bench.pingpong_floor"]
    common = ["--sizes", ",".join(str(int(s)) for s in sizes), "--realtime-priority", str(int(realtime_priority))]
    with tempfile.TemporaryDirectory(prefix="pingpong_floor_") as tmp:
        out = Path(tmp) / "ping.json"
        pong = subprocess.Popen(base + ["pong", *common], env=env, cwd=REPO, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        ping = subprocess.Popen(base + ["ping", *common, "--rate", str(rate_hz), "--duration", str(duration_s),
                                        "--warmup", str(warmup), "--out", str(out)],
                                env=env, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        try:
            _, err = ping.communicate(timeout=duration_s * 3 + 120 if timeout_s is None else timeout_s)
        except subprocess.TimeoutExpired:
            err = "timeout"
        finally:
            stop_sessions([ping, pong])
        if not out.exists():
            raise RuntimeError(f"pingpong_floor produced no result: {err[-2000:] if err else ping.returncode}")
        return json.loads(out.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.pingpong_floor")
    ap.add_argument("role", choices=("ping", "pong"))
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--warmup", type=float, default=0.5, help="s left out of the statistics")
    ap.add_argument("--sizes", default="2,1", help="p,m: channels of the ping and of the pong")
    ap.add_argument("--out", default="")
    ap.add_argument("--realtime-priority", type=int, default=0, help="SCHED_FIFO priority; 0 = off")
    args = ap.parse_args(argv)
    p, m = (int(s) for s in args.sizes.split(","))
    if args.role == "ping":
        if not args.out:
            ap.error("ping: --out FILE.json is required")
        _ping(args.rate, args.duration, (p, m), args.out, args.realtime_priority, args.warmup)
    else:
        _pong((p, m), args.realtime_priority)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
