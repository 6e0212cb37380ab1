"""A hot loop started over a queued backlog delivers only the newest message of it
(``HotLoop.newest_backlog_only``, set by the controller).

Seen in a fresh-clone run: a controller restarted while the plant ran subscribed at configure,
and its reliable ``estimate`` queue filled until activation; once active it answered some 60
samples the plant had passed, each 190-260 ms late, and the plant's latency p99 over the new
command authority rose past the design's delay margin: a latency fault, safe mode again.
"""
from __future__ import annotations

import threading

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from structctl_ros.nodes.hotloop import HotLoop

pytestmark = pytest.mark.ros

QUEUED = 20


def _loop_over_backlog(newest_only: bool) -> tuple[list[int], int]:
    """Publish QUEUED reliable messages to a hot loop's subscription before its thread
    starts, start it, and return what it delivered until the first callback plus its count
    of skipped messages."""
    from rclpy.node import Node

    node = Node(f"backlog_{int(newest_only)}")
    loop = HotLoop(node)
    loop.newest_backlog_only = newest_only
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    got: list[int] = []
    first = threading.Event()

    def on_msg(msg) -> None:
        got.append(msg.data)
        first.set()

    loop.subscribe(Int32, "backlog", on_msg, qos)
    pub = node.create_publisher(Int32, "backlog", qos)
    try:
        deadline = threading.Event()
        while pub.get_subscription_count() < 1 and not deadline.wait(0.01):
            pass
        for i in range(QUEUED):
            pub.publish(Int32(data=i))
        assert pub.wait_for_all_acked(), "the subscription did not receive the backlog"
        loop.start()
        assert first.wait(30.0), "nothing delivered"
        with loop.lock:   # the loop delivers the backlog under its lock
            delivered = list(got)
        if not newest_only:
            while len(got) < QUEUED and not deadline.wait(0.01):
                pass
            delivered = list(got)
        return delivered, loop.backlog_skipped
    finally:
        loop.destroy()
        node.destroy_node()


def test_the_newest_of_a_backlog_only(ros):
    delivered, skipped = _loop_over_backlog(True)
    assert delivered == [QUEUED - 1] and skipped == QUEUED - 1


def test_every_message_of_a_backlog_by_default(ros):
    delivered, skipped = _loop_over_backlog(False)
    assert delivered == list(range(QUEUED)) and skipped == 0
