"""A hot loop started over a queued backlog delivers it first, flagged, then says so
(``HotLoop.backlog_done``; the controller answers only the newest sample it accepted of it).

Seen in a fresh-clone run: a controller restarted while the plant ran subscribed at configure,
and its reliable ``estimate`` queue filled until activation; once active it answered some 60
samples the plant had passed, each 190-260 ms late, and the plant's latency p99 over the new
command authority rose past the design's delay margin: a latency fault, safe mode again.
Every queued message is still delivered, so hostile ones are checked and counted.
"""
from __future__ import annotations

import threading

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from structctl_ros.nodes.hotloop import HotLoop

pytestmark = pytest.mark.ros

QUEUED = 20


def _loop_over_backlog(flagged: bool) -> tuple[list[tuple[int, bool]], int]:
    """Publish QUEUED reliable messages to a hot loop's subscription before its thread
    starts, start it, and return ``(value, in_backlog)`` per delivered message once all are
    delivered, and the number of ``backlog_done`` calls."""
    from rclpy.node import Node

    node = Node(f"backlog_{int(flagged)}")
    loop = HotLoop(node)
    got: list[tuple[int, bool]] = []
    done = []
    if flagged:
        loop.backlog_done = lambda: done.append(len(got))
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    all_in = threading.Event()

    def on_msg(msg) -> None:
        got.append((msg.data, loop.in_backlog))
        if len(got) == QUEUED:
            all_in.set()

    loop.subscribe(Int32, "backlog", on_msg, qos)
    pub = node.create_publisher(Int32, "backlog", qos)
    try:
        poll = threading.Event()
        while pub.get_subscription_count() < 1 and not poll.wait(0.01):
            pass
        for i in range(QUEUED):
            pub.publish(Int32(data=i))
        assert pub.wait_for_all_acked(), "the subscription did not receive the backlog"
        loop.start()
        assert all_in.wait(30.0), f"delivered {got}"
        with loop.lock:   # backlog_done runs under the lock, after the last message of it
            return list(got), len(done)
    finally:
        loop.destroy()
        node.destroy_node()


def test_a_backlog_is_delivered_flagged_then_closed(ros):
    got, done_calls = _loop_over_backlog(True)
    assert got == [(i, True) for i in range(QUEUED)] and done_calls == 1


def test_without_a_hook_a_backlog_is_ordinary_traffic(ros):
    got, done_calls = _loop_over_backlog(False)
    assert got == [(i, False) for i in range(QUEUED)] and done_calls == 0
