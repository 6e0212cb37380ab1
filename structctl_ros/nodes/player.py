"""``player``: republish a bag with its recorded timing.

Messages are published as the raw CDR bytes stored in the bag (rclpy's
``Publisher.publish`` accepts ``bytes`` for a publisher created with the message
type), at wall time ``start + (log_time - first_log_time) / rate``. Options: topic
filter, remaps ``FROM:=TO``, looping, and ``/clock`` (rosgraph_msgs/Clock)
publication carrying the bag time (``clock_hz`` while waiting and once before
every message). A bag that recorded ``/clock`` (lockstep: the sample time) replays that
stream as the clock instead: there is never more than one ``/clock`` stream.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from structctl_ros.bag.reader import BagReader
from structctl_ros.core.errors import ConfigError, StructCtlError, describe

NODE_NAME = "player"
CLOCK_TOPIC = "/clock"


@dataclass(frozen=True)
class PlayOptions:
    """How to play a bag.

    ``loops`` = 0 plays forever; ``wait_for_subscribers`` = n waits (up to
    ``wait_timeout_s``) until every publisher has n subscribers before starting.
    """

    rate: float = 1.0
    topics: tuple[str, ...] = ()
    remaps: Mapping[str, str] = field(default_factory=dict)
    loops: int = 1
    clock: bool = False
    clock_hz: float = 40.0
    wait_for_subscribers: int = 0
    wait_timeout_s: float = 10.0
    start_delay_s: float = 0.0
    queue_depth: int = 1000

    def __post_init__(self) -> None:
        if not (self.rate > 0):
            raise ConfigError("rate", f"expected > 0, got {describe(self.rate)}", source="play")
        if not (self.clock_hz > 0):
            raise ConfigError("clock_hz", f"expected > 0, got {describe(self.clock_hz)}",
                              source="play")
        if self.loops < 0:
            raise ConfigError("loops", f"expected >= 0, got {self.loops}", source="play")


@dataclass(frozen=True)
class PlayResult:
    """What a play published."""

    published: Mapping[str, int]
    loops_done: int
    wall_s: float


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``["FROM:=TO", ...]`` -> ``{"FROM": "TO"}``."""
    out: dict[str, str] = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise ConfigError("remap", f"expected FROM:=TO, got {item!r}", source="play")
        out[src] = dst
    return out


# --------------------------------------------------------------------- rclpy side
import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from structctl_ros.nodes.bag_topics import message_class, qos_for_playback  # noqa: E402
from structctl_ros.nodes.entry import split_ros_args  # noqa: E402


class Player:
    """Publishes the messages of one bag through ``node``."""

    def __init__(self, node: Node, bag: str | Path, options: PlayOptions) -> None:
        self.node = node
        self.options = options
        self.reader = BagReader(bag)
        topics = self.reader.topics()
        wanted = set(options.topics) if options.topics else set(topics)
        unknown = wanted - set(topics)
        if unknown:
            raise ConfigError("topics", f"expected topics of the bag ({', '.join(sorted(topics))}), "
                              f"got {', '.join(sorted(unknown))}", source="play")
        # one /clock stream only: a bag that recorded /clock (lockstep: the sample time) is its
        # own clock; a synthesized one (the recording's log time) would jump back and forth
        recorded_clock = options.clock and CLOCK_TOPIC in topics
        if recorded_clock:
            wanted.add(CLOCK_TOPIC)
        self.selected = tuple(sorted(wanted))
        self._pubs: dict[str, Any] = {}
        for name in self.selected:
            summary = topics[name]
            out_name = self._remapped(name)
            self._pubs[name] = node.create_publisher(
                message_class(summary.msg_type), out_name,
                qos_for_playback(summary.qos_profiles, depth=options.queue_depth),
            )
        self._clock_pub = (node.create_publisher(Clock, CLOCK_TOPIC, 10)
                           if options.clock and not recorded_clock else None)

    def _remapped(self, name: str) -> str:
        remaps = self.options.remaps
        if name in remaps:
            return remaps[name]
        if name.lstrip("/") in remaps:
            return remaps[name.lstrip("/")]
        return name

    def _publish_clock(self, bag_ns: int) -> None:
        if self._clock_pub is not None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
            self._clock_pub.publish(msg)

    def _wait_for_subscribers(self) -> None:
        need = self.options.wait_for_subscribers
        if need <= 0:
            return
        deadline = time.monotonic() + self.options.wait_timeout_s
        pubs = list(self._pubs.values())
        while time.monotonic() < deadline and rclpy.ok():
            if all(p.get_subscription_count() >= need for p in pubs):
                return
            time.sleep(0.01)
        self.node.get_logger().warning(
            f"starting playback although not every topic has {need} subscriber(s)"
        )

    def _sleep_until(self, target: float, bag_at: Any) -> bool:
        period = 1.0 / self.options.clock_hz
        while rclpy.ok():
            now = time.monotonic()
            if now >= target:
                return True
            if self._clock_pub is not None:
                self._publish_clock(bag_at(now))
            time.sleep(min(target - now, period if self._clock_pub is not None else 0.05))
        return False

    def run(self) -> PlayResult:
        """Play (``loops`` times, 0 = until shutdown); returns counts per topic."""
        self._wait_for_subscribers()
        if self.options.start_delay_s > 0:
            time.sleep(self.options.start_delay_s)
        counts = {name: 0 for name in self.selected}
        t_begin = time.monotonic()
        loops = 0
        rate = self.options.rate
        while rclpy.ok() and (self.options.loops == 0 or loops < self.options.loops):
            wall0: float | None = None
            bag0 = 0
            for msg in self.reader.messages(topics=self.selected):
                if wall0 is None:
                    wall0, bag0 = time.monotonic(), msg.log_time_ns
                target = wall0 + (msg.log_time_ns - bag0) * 1e-9 / rate
                if not self._sleep_until(
                    target, lambda now, w=wall0, b=bag0: b + int((now - w) * rate * 1e9)
                ):
                    break
                self._publish_clock(msg.log_time_ns)
                self._pubs[msg.topic].publish(msg.data)
                counts[msg.topic] += 1
            else:
                loops += 1
                if wall0 is not None:
                    continue  # an empty selection must not spin forever
            break
        self._wait_for_delivery()
        return PlayResult(published=counts, loops_done=loops, wall_s=time.monotonic() - t_begin)

    def _wait_for_delivery(self, timeout_s: float = 5.0) -> None:
        """Reliable publishers: wait until every subscriber acknowledged the last messages,
        so that exiting right after playback does not lose the tail of the bag."""
        from rclpy.duration import Duration

        if not rclpy.ok():  # interrupted: nobody is waiting for the tail any more
            return
        for pub in [*self._pubs.values(), *([self._clock_pub] if self._clock_pub else [])]:
            if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            try:
                pub.wait_for_all_acked(Duration(seconds=timeout_s))
            except RuntimeError:  # rclpy RCLError: shut down (SIGINT/SIGTERM) while waiting
                return


def play(bag: str | Path, options: PlayOptions, *, ros_args: Sequence[str] = ()) -> PlayResult:
    """Initialise rclpy, play ``bag`` through a node named ``player``, shut down."""
    rclpy.init(args=[NODE_NAME, *ros_args])
    node = rclpy.create_node(NODE_NAME)
    try:
        return Player(node, bag, options).run()
    except KeyboardInterrupt:
        return PlayResult(published={}, loops_done=0, wall_s=0.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``player`` and ``structctl bag play``."""
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    parser.add_argument("--topics", nargs="*", default=[], metavar="TOPIC",
                        help="only these topics (default: all)")
    parser.add_argument("--remap", nargs="*", default=[], metavar="FROM:=TO",
                        help="publish topic FROM as TO")
    parser.add_argument("--loop", action="store_true", help="play again and again")
    parser.add_argument("--loops", type=int, default=None, metavar="N",
                        help="play N times (overrides --loop)")
    parser.add_argument("--clock", action="store_true", help="publish /clock with the bag time")
    parser.add_argument("--clock-hz", type=float, default=40.0)
    parser.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                        help="wait until every topic has N subscribers before playing")
    parser.add_argument("--wait-timeout", type=float, default=10.0, metavar="S")
    parser.add_argument("--delay", type=float, default=0.0, metavar="S",
                        help="sleep this long before the first message")


def options_from_args(args: argparse.Namespace) -> PlayOptions:
    loops = args.loops if args.loops is not None else (0 if args.loop else 1)
    return PlayOptions(
        rate=args.rate,
        topics=tuple(args.topics),
        remaps=parse_remaps(args.remap),
        loops=loops,
        clock=args.clock,
        clock_hz=args.clock_hz,
        wait_for_subscribers=args.wait_for_subscribers,
        wait_timeout_s=args.wait_timeout,
        start_delay_s=args.delay,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``player BAG [options] [--ros-args ...]``."""
    argv, ros_args = split_ros_args(argv)
    parser = argparse.ArgumentParser(prog="player", description="Republish a bag.")
    add_play_arguments(parser)
    args = parser.parse_args(argv)
    try:
        result = play(args.bag, options_from_args(args), ros_args=ros_args)
    except StructCtlError as exc:
        print(f"player: error: {exc}", file=sys.stderr)
        return 2
    print(f"published {sum(result.published.values())} messages in {result.wall_s:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
