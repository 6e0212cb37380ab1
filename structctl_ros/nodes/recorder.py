"""``recorder``: lifecycle node writing every run into a rosbag2-compatible MCAP bag.

A :class:`~structctl_ros.nodes.common.StructNode` like every node of the suite: parameters
from :class:`~structctl_ros.nodes.common.ParamSpec` s, a ``/diagnostics`` status (relative
``diagnostics``: ``<ns>/diagnostics`` under a namespace), ``<run_dir>/recorder.json`` final
statistics on deactivate and at exit.

Transitions
-----------
configure   read and validate parameters, open the bag (FAILURE + logged reason
            on bad parameters or an unusable ``bag_dir``)
activate    subscribe (raw CDR bytes) at once to every typed topic (``NAME:TYPE``) and
            announce the recorder on ``ready_topic``; untyped wanted topics are
            (re-)discovered every ``discovery_period_s`` (``topics`` empty = all topics)
deactivate  take what is still queued (nothing received is lost), unsubscribe, flush
cleanup     close the bag (summary, ``metadata.yaml``)
shutdown    take what is queued, close the bag if still open

Parameters
----------
Besides the common ones (``run_dir``, ``diagnostics_period_s``, ...):

topics : string[]            topics to record; empty = every discovered topic. An entry
                             ``NAME:pkg/msg/Type`` is subscribed at activation (before any
                             publisher exists: nothing is missed from its first message);
                             a bare ``NAME`` is subscribed once discovered
exclude_topics : string[]    never recorded (default ``/rosout``, ``/parameter_events``)
bag_dir : string             default ``bags/<run_name or UTC timestamp>``
run_name : string            names the default bag directory
compression : string         ``none`` | ``zstd`` | ``lz4`` (MCAP chunk compression)
max_bag_size_bytes : int     split threshold per file (0 = none)
max_bag_duration_s : float   split threshold per file (0 = none)
chunk_size_bytes : int       MCAP chunk size; each finished chunk is flushed to disk
queue_depth : int            subscription history depth (keep_last)
discovery_period_s : float   topic re-discovery period
stats_period_s : float       period of the counts report: the ``/diagnostics`` status is
                             published every ``min(stats_period_s, diagnostics_period_s)``
ready_topic : string         latched std_msgs/String: the recorder's name once its typed
                             subscriptions exist (a plant with ``wait_for: recorder`` starts
                             only then); empty (default) = no announcement
autostart : bool             configure and activate at process start (default true: the
                             recorder records by itself; false: a lifecycle manager does it)

The recorder's own parameters accept any type at declaration and are checked in configure
(:func:`validate_parameters`: a wrong type fails the transition naming the parameter).

Diagnostics: per recorded topic a key ``recorded <topic>`` with its message count
(:func:`count_key`, read back with :func:`recorded_counts`), plus ``total``,
``write_errors`` and ``bag_dir``; level WARN once a message could not be written (it is
missing from the bag), ERROR when configure failed. The ``/diagnostics`` topic itself is
recorded only when listed in ``topics`` or, in discovery mode, once a node other than the
recorder publishes on it (the recorder never records a topic only it publishes).

Ingest: the subscriptions live on the node's :class:`~structctl_ros.nodes.common.HotLoop`
(own thread, raw wait set, every ready subscription drained per wake); lifecycle and
parameter services and the timers stay on the executor. Typed subscriptions are created in
list order: put the topics whose readers the publishers count (``sensors``, ``applied``,
``command``) last, so a publisher that sees the recorder on them has already matched the
earlier ones.
"""
from __future__ import annotations

import argparse
import functools
import importlib
import json
import math
import signal
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from structctl_ros.bag.writer import BagWriter, QosProfile
from structctl_ros.core.errors import ConfigError, StructCtlError, describe

NODE_NAME = "recorder"
DEFAULT_EXCLUDE = ("/rosout", "/parameter_events")
COMPRESSIONS = ("none", "zstd", "lz4")
COUNT_KEY_PREFIX = "recorded "


@dataclass(frozen=True)
class RecorderConfig:
    """Validated recorder parameters."""

    topics: tuple[str, ...]
    typed_topics: tuple[tuple[str, str], ...]
    exclude_topics: tuple[str, ...]
    bag_dir: Path
    compression: str
    max_bag_size_bytes: int
    max_bag_duration_s: float
    chunk_size_bytes: int
    queue_depth: int
    discovery_period_s: float
    stats_period_s: float
    ready_topic: str = ""


PARAMETER_DEFAULTS: dict[str, Any] = {
    "topics": [],
    "exclude_topics": list(DEFAULT_EXCLUDE),
    "bag_dir": "",
    "run_name": "",
    "compression": "none",
    "max_bag_size_bytes": 0,
    "max_bag_duration_s": 0.0,
    "chunk_size_bytes": 1024 * 1024,
    "queue_depth": 1000,
    "discovery_period_s": 1.0,
    "stats_period_s": 1.0,
    "ready_topic": "",
}

PARAMETER_DESCRIPTIONS: dict[str, str] = {
    "topics": "topics to record (NAME: once discovered; NAME:pkg/msg/Type: subscribed at "
              "activation); empty = every discovered topic",
    "exclude_topics": "topics never recorded",
    "bag_dir": "bag directory (new or empty); empty = bags/<run_name or UTC timestamp>",
    "run_name": "names the default bag directory",
    "compression": "MCAP chunk compression: none | zstd | lz4",
    "max_bag_size_bytes": "start a new file at this size (0 = never)",
    "max_bag_duration_s": "start a new file after this long (0 = never)",
    "chunk_size_bytes": "MCAP chunk size; each finished chunk is flushed to disk",
    "queue_depth": "KEEP_LAST depth of the recording subscriptions",
    "discovery_period_s": "period of the discovery of untyped topics",
    "stats_period_s": "period of the counts report on /diagnostics (the shorter of this and "
                      "diagnostics_period_s applies)",
    "ready_topic": "latched std_msgs/String: the recorder's name once its typed subscriptions "
                   "exist; empty = no announcement",
}


def default_bag_dir(run_name: str) -> Path:
    """``bags/<run_name>`` or ``bags/<UTC timestamp>``."""
    name = run_name or time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path("bags") / name


def count_key(topic: str) -> str:
    """Diagnostics key of the message count of ``topic``."""
    return COUNT_KEY_PREFIX + topic


def recorded_counts(values: Mapping[str, str]) -> dict[str, int]:
    """Per-topic counts (topic -> messages) from the key/values of a recorder status."""
    return {k[len(COUNT_KEY_PREFIX):]: int(v) for k, v in values.items()
            if k.startswith(COUNT_KEY_PREFIX)}


def _number(raw: dict[str, Any], name: str, kind: type, *, minimum: float) -> Any:
    value = raw[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(name, f"expected a number, got {describe(value)}", source="parameter")
    if kind is int and float(value) != int(value):
        raise ConfigError(name, f"expected an integer, got {describe(value)}", source="parameter")
    if value < minimum:
        raise ConfigError(name, f"expected >= {minimum}, got {describe(value)}", source="parameter")
    return kind(value)


def _names(raw: dict[str, Any], name: str) -> tuple[str, ...]:
    value = raw[name]
    if value is None or value == "":
        return ()
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError(name, f"expected a list of topic names, got {describe(value)}",
                          source="parameter")
    return tuple(v for v in value if v)


def validate_parameters(raw: dict[str, Any]) -> RecorderConfig:
    """Check raw parameter values; :class:`ConfigError` names the bad one."""
    compression = raw["compression"]
    if compression not in COMPRESSIONS:
        raise ConfigError("compression", f"expected one of {', '.join(COMPRESSIONS)}, "
                          f"got {describe(compression)}", source="parameter")
    for key in ("bag_dir", "run_name", "ready_topic"):
        if not isinstance(raw[key], str):
            raise ConfigError(key, f"expected a string, got {describe(raw[key])}",
                              source="parameter")
    bag_dir = Path(raw["bag_dir"]) if raw["bag_dir"] else default_bag_dir(raw["run_name"])
    if bag_dir.exists() and (not bag_dir.is_dir() or any(bag_dir.iterdir())):
        raise ConfigError("bag_dir", f"expected a new or empty directory, '{bag_dir}' "
                          "exists with content", source="parameter")
    untyped, typed = split_topics(_names(raw, "topics"))
    return RecorderConfig(
        topics=untyped,
        typed_topics=typed,
        exclude_topics=_names(raw, "exclude_topics"),
        bag_dir=bag_dir,
        compression=compression,
        max_bag_size_bytes=_number(raw, "max_bag_size_bytes", int, minimum=0),
        max_bag_duration_s=_number(raw, "max_bag_duration_s", float, minimum=0.0),
        chunk_size_bytes=_number(raw, "chunk_size_bytes", int, minimum=1),
        queue_depth=_number(raw, "queue_depth", int, minimum=1),
        discovery_period_s=_number(raw, "discovery_period_s", float, minimum=0.01),
        stats_period_s=_number(raw, "stats_period_s", float, minimum=0.01),
        ready_topic=raw["ready_topic"],
    )


def split_topics(entries: Sequence[str]) -> tuple[tuple[str, ...], tuple[tuple[str, str], ...]]:
    """``topics`` entries -> (bare names, ``(name, pkg/msg/Type)`` pairs in order)."""
    bare, typed = [], []
    for entry in entries:
        name, sep, msg_type = entry.partition(":")
        if not sep:
            bare.append(entry)
        elif not name or msg_type.count("/") != 2:
            raise ConfigError("topics", f"expected NAME or NAME:pkg/msg/Type, got {entry!r}",
                              source="parameter")
        else:
            typed.append((name, msg_type))
    return tuple(bare), tuple(typed)


def header_stamp_ns(data: bytes) -> int:
    """Stamp of a CDR message whose first field is ``std_msgs/Header`` (0 if unreadable)."""
    if len(data) < 12:
        return 0
    fmt = "<iI" if data[1] & 1 else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec if sec >= 0 else 0


# --------------------------------------------------------------------- rclpy side
import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402

from structctl_ros.nodes.common import (  # noqa: E402
    NS_PER_S,
    ParamSpec,
    StructNode,
    format_usage,
    split_ros_args,
    steady_clock,
)


def _rmw_time(duration: Any) -> tuple[int, int]:
    ns = int(duration.nanoseconds)
    return ns // 1_000_000_000, ns % 1_000_000_000


def qos_to_bag(qos: QoSProfile) -> QosProfile:
    """rclpy QoS profile -> bag :class:`QosProfile` (rosbag2 v9 vocabulary)."""
    def name(policy: Any) -> str:
        return policy.name.lower()

    return QosProfile(
        history=name(qos.history),
        depth=int(qos.depth),
        reliability=name(qos.reliability),
        durability=name(qos.durability),
        deadline=_rmw_time(qos.deadline),
        lifespan=_rmw_time(qos.lifespan),
        liveliness=name(qos.liveliness),
        liveliness_lease_duration=_rmw_time(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def qos_for_playback(profiles: Sequence[QosProfile], *, depth: int) -> QoSProfile:
    """Publisher QoS reproducing recorded offers: reliability and durability of the
    first profile (reliable / volatile if none), keep_last ``depth``."""
    reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
    if profiles:
        if profiles[0].reliability == "best_effort":
            reliability = ReliabilityPolicy.BEST_EFFORT
        if profiles[0].durability == "transient_local":
            durability = DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=reliability, durability=durability)


def message_class(msg_type: str) -> Any:
    """Import the Python class of ``pkg/msg/Type``."""
    pkg, _, name = msg_type.replace("/msg/", "/").partition("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise ConfigError("topic type", f"expected an importable message type, got {msg_type!r}",
                          source="ros") from None


def _has_header(cls: Any) -> bool:
    fields = list(cls.get_fields_and_field_types().items())
    return bool(fields) and fields[0] == ("header", "std_msgs/Header")


class RecorderNode(StructNode):
    """Lifecycle node recording topics to a bag (see module docstring)."""

    NODE_NAME = NODE_NAME
    DESCRIPTION = ("Recorder: writes the listed (or every discovered) topic into a "
                   "rosbag2-compatible MCAP bag; counts per topic on /diagnostics.")
    PARAMETERS = tuple(ParamSpec(key, default, PARAMETER_DESCRIPTIONS[key])
                       for key, default in PARAMETER_DEFAULTS.items()) + (
        ParamSpec("autostart", True, "configure and activate at process start (false: wait for a "
                                     "lifecycle manager, e.g. the supervisor)"),
    )

    def __init__(self, *, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        self.NODE_NAME = node_name  # StructNode names the node after NODE_NAME
        super().__init__(**kwargs)
        self.config: RecorderConfig | None = None
        self.writer: BagWriter | None = None
        self._typed: list[tuple[str, Any, str]] = []
        self._subs: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._registered: set[str] = set()
        self._stamped: dict[str, bool] = {}
        self._skipped: set[str] = set()
        self._errors = 0
        self._discovery_timer: Any = None
        self._recording = False
        self._apply_stats_period()

    def declare_parameter(self, name: str, value: Any = None, descriptor: Any = None,
                          ignore_override: bool = False) -> Any:
        """The recorder's own parameters take any type (:func:`validate_parameters` checks
        them in configure, so a wrong type fails the transition instead of the process)."""
        if descriptor is None and name in PARAMETER_DEFAULTS:
            descriptor = ParameterDescriptor(dynamic_typing=True)
        return super().declare_parameter(name, value, descriptor, ignore_override)

    def _apply_stats_period(self) -> None:
        """Report the counts every ``stats_period_s`` when that is shorter than the common
        ``diagnostics_period_s`` (an invalid value is left to configure to reject)."""
        period = self.get_parameter("stats_period_s").value
        if isinstance(period, bool) or not isinstance(period, (int, float)):
            return
        if math.isfinite(period) and period > 0:
            period_ns = int(round(period * NS_PER_S))
            if period_ns < self._diag_timer.timer_period_ns:
                self._diag_timer.timer_period_ns = period_ns

    # ------------------------------------------------------------- parameters
    def _raw_parameters(self) -> dict[str, Any]:
        raw = {}
        for key, default in PARAMETER_DEFAULTS.items():
            value = self.get_parameter(key).value
            raw[key] = default if value is None else value
        return raw

    # ------------------------------------------------------------- transitions
    def configure_node(self) -> None:
        config = validate_parameters(self._raw_parameters())
        typed = [(self.resolve_topic_name(n), message_class(t), t) for n, t in config.typed_topics]
        self.writer = BagWriter(
            config.bag_dir,
            compression=config.compression,
            chunk_size_bytes=config.chunk_size_bytes,
            max_bag_size_bytes=config.max_bag_size_bytes,
            max_bag_duration_s=config.max_bag_duration_s,
            custom_data={"recorder_node": self.get_fully_qualified_name()},
        )
        self.config, self._typed = config, typed
        self._registered, self._stamped, self._types, self._skipped = set(), {}, {}, set()
        self._errors = 0
        self.get_logger().info(f"recording into {config.bag_dir}")

    def activate_node(self) -> None:
        assert self.config is not None
        self._recording = True
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.config.queue_depth,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        for name, cls, msg_type in self._typed:
            self._add_subscription(name, cls, msg_type, qos)
        if self.config.ready_topic:
            self.announce_ready_when(lambda: True)  # the typed subscriptions exist now
        self.discover()
        if self.config.topics or not self._typed:
            self._discovery_timer = self.create_timer(self.config.discovery_period_s, self.discover,
                                                      clock=steady_clock())

    def deactivate_node(self) -> None:
        self._stop_recording()

    def cleanup_node(self) -> None:
        self.close_bag()

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._stop_recording()
        result = super().on_shutdown(state)  # final stats with everything taken
        self.close_bag()
        return result

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._stop_recording()
        self.close_bag()
        return super().on_error(state)

    # ---------------------------------------------------------------- recording
    def _stop_recording(self) -> None:
        """Stop the hot loop, take every message still queued, unsubscribe, flush."""
        self._recording = False
        if self._discovery_timer is not None:
            self.destroy_timer(self._discovery_timer)
            self._discovery_timer = None
        self.hot_loop.stop()
        self.drain()
        for sub in self._subs.values():
            self.hot_loop.unsubscribe(sub)
        self._subs = {}
        if self.writer is not None:
            for name, _, msg_type in self._typed:
                self._register(name, msg_type)  # a silent typed topic is listed with 0 messages
            self.writer.flush()

    def drain(self) -> int:
        """Take every queued message of every subscription (hot loop stopped); returns the count."""
        taken = 0
        for sub in list(self._subs.values()):
            callback = functools.partial(self._on_message, sub.topic_name)
            while self.hot_loop._take(sub, callback):  # noqa: SLF001 - same take as the loop
                taken += 1
        return taken

    def close_bag(self) -> None:
        """Finish the bag (summary, metadata.yaml). Needs no running ROS context."""
        if self.writer is not None:
            summary = self.writer.close()
            self.writer = None
            if self.context.ok():
                self.get_logger().info(
                    f"bag closed: {summary.message_count} messages in {len(summary.files)} file(s)"
                )

    def finish(self) -> dict[str, int]:
        """End of the process: take what is queued, write the final stats, close the bag;
        returns the counts per topic."""
        self.active = False
        self._stop_recording()
        counts = self.counts()
        self.write_final_stats()
        self.close_bag()
        return counts

    def _wanted(self, name: str) -> bool:
        assert self.config is not None
        own = name.startswith(self.get_fully_qualified_name() + "/")
        if own or name in self.config.exclude_topics:
            return False
        if not self.config.topics:
            return not self._typed
        return name in {self.resolve_topic_name(t) for t in self.config.topics}

    def _others(self, pubs: Sequence[Any]) -> list[Any]:
        """The publishers that are not this node (its own ``/diagnostics``, ready topic)."""
        me = (self.get_name(), self.get_namespace())
        return [p for p in pubs if (p.node_name, p.node_namespace) != me]

    def discover(self) -> None:
        """Subscribe to every wanted untyped topic that has appeared since the last call."""
        if not self._recording or self.writer is None:
            return
        new = []
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or name in self._skipped or not self._wanted(name):
                continue
            pubs = self._others(self.get_publishers_info_by_topic(name))
            if pubs:
                new.append((name, types[0], pubs))
        if not new:
            return
        self.hot_loop.stop()  # its wait set is sized at start: restart with the new subscriptions
        try:
            for name, msg_type, pubs in new:
                self._subscribe_discovered(name, msg_type, pubs)
        finally:
            self.hot_loop.start()

    def _subscribe_discovered(self, name: str, msg_type: str, pubs: Sequence[Any]) -> None:
        assert self.config is not None and self.writer is not None
        try:
            cls = message_class(msg_type)
        except StructCtlError as exc:
            self.get_logger().warning(f"not recording '{name}': {exc}")
            self._skipped.add(name)
            return
        all_reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        all_latched = all(
            p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs
        )
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.config.queue_depth,
            reliability=ReliabilityPolicy.RELIABLE if all_reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(
                DurabilityPolicy.TRANSIENT_LOCAL if all_latched else DurabilityPolicy.VOLATILE
            ),
        )
        self._add_subscription(name, cls, msg_type, qos)

    def _add_subscription(self, name: str, cls: Any, msg_type: str, qos: QoSProfile) -> None:
        self._stamped[name] = _has_header(cls)
        self._types[name] = msg_type
        self._subs[name] = self.hot_loop.subscribe(
            cls, name, functools.partial(self._on_message, name), qos, raw=True)
        self.get_logger().info(f"recording '{name}' ({msg_type})")

    def _register(self, name: str, msg_type: str, pubs: Sequence[Any] | None = None) -> None:
        """Add the topic to the bag once, with the publishers' offered QoS."""
        if name in self._registered or self.writer is None:
            return
        if pubs is None:
            pubs = self.get_publishers_info_by_topic(name)
        self.writer.add_topic(name, msg_type, qos_profiles=[qos_to_bag(p.qos_profile) for p in pubs])
        self._registered.add(name)

    def _on_message(self, topic: str, data: bytes) -> None:
        if self.writer is None:
            return
        now = self.get_clock().now().nanoseconds
        # publish_time = the header stamp (sample time k dt, so 0 is a valid stamp);
        # receive time for messages without a header
        publish_ns = header_stamp_ns(data) if self._stamped.get(topic) else now
        try:
            if topic not in self._registered:  # its first message
                self._register(topic, self._types[topic])
            self.writer.write(topic, data, log_time_ns=now, publish_time_ns=publish_ns)
        except (StructCtlError, OSError) as exc:
            self._errors += 1
            self.get_logger().error(f"dropped a message on '{topic}': {exc}")

    # -------------------------------------------------------------------- stats
    def counts(self) -> dict[str, int]:
        """Messages recorded per topic so far."""
        with self.hot_loop.lock:
            return dict(self.writer.counts) if self.writer is not None else {}

    def stats(self) -> dict[str, Any]:
        counts = self.counts()
        out: dict[str, Any] = {
            "bag_dir": str(self.config.bag_dir) if self.config else "",
            "total": sum(counts.values()),
            "write_errors": self._errors,
        }
        return out | {count_key(topic): n for topic, n in sorted(counts.items())}

    def health(self) -> tuple[int, str]:
        if self._errors:
            return 1, f"recording; {self._errors} message(s) could not be written (missing from the bag)"
        return 0, "recording"


# ------------------------------------------------------------------------ CLI
def build_parser(prog: str = "recorder") -> argparse.ArgumentParser:
    """The ``recorder`` command line; ``--help`` also lists the node's parameters."""
    usage = format_usage(NODE_NAME, RecorderNode.DESCRIPTION, RecorderNode.all_parameters())
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Record ROS 2 topics into a rosbag2-compatible MCAP bag (lifecycle node\n"
                    "'recorder', configured and activated at start unless parameter autostart\n"
                    "is false; Ctrl-C / SIGTERM closes the bag). Options override the parameters\n"
                    "given with --ros-args (--params-file FILE, -p name:=value).",
        epilog=usage[usage.index("parameters (ros__parameters):"):],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_record_arguments(parser)
    parser.add_argument("--autostart", action="store_true",
                        help="configure and activate at start (the default: parameter autostart)")
    return parser


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``recorder`` and ``structctl bag record``.

    Every option defaults to ``None`` (= not given): only options given explicitly
    override the node's parameters (``--ros-args --params-file``, ``-p``); the
    parameter defaults are :data:`PARAMETER_DEFAULTS`.
    """
    d = PARAMETER_DEFAULTS
    parser.add_argument("--topics", nargs="*", default=None, metavar="TOPIC",
                        help="topics to record (default: all discovered topics)")
    parser.add_argument("-o", "--output", "--bag-dir", dest="bag_dir", default=None,
                        help="bag directory (default: bags/<run-name or timestamp>)")
    parser.add_argument("--run-name", default=None, help="names the default bag directory")
    parser.add_argument("--compression", choices=COMPRESSIONS, default=None,
                        help=f"chunk compression (default: {d['compression']})")
    parser.add_argument("--max-bag-size", type=int, default=None, metavar="BYTES",
                        help="split files at this size (default: 0 = never)")
    parser.add_argument("--max-bag-duration", type=float, default=None, metavar="S",
                        help="split files after this many seconds (default: 0 = never)")
    parser.add_argument("--chunk-size", type=int, default=None, metavar="BYTES",
                        help=f"MCAP chunk size, each chunk is flushed (default: {d['chunk_size_bytes']})")
    parser.add_argument("--queue-depth", type=int, default=None,
                        help=f"subscription depth (default: {d['queue_depth']})")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop after this many seconds (0 = until Ctrl-C/SIGTERM)")


OVERRIDES = {"topics": "topics", "bag_dir": "bag_dir", "run_name": "run_name",
             "compression": "compression", "max_bag_size": "max_bag_size_bytes",
             "max_bag_duration": "max_bag_duration_s", "chunk_size": "chunk_size_bytes",
             "queue_depth": "queue_depth"}


def overrides_from_args(args: argparse.Namespace) -> list[Parameter]:
    """Parameter overrides for the options given explicitly (not None; ``--topics``
    with no names counts as not given)."""
    out = []
    for attr, key in OVERRIDES.items():
        value = getattr(args, attr, None)
        if value is None or (key == "topics" and not value):
            continue
        if key == "topics":
            value = list(value)
        elif key == "max_bag_duration_s":
            value = float(value)
        out.append(Parameter(key, value=value))
    return out


def run_recorder(args: argparse.Namespace, ros_args: Sequence[str] = ()) -> int:
    """Run the recorder until shutdown (or ``args.duration``); returns a process exit code.

    Configures and activates the node itself when ``--autostart`` or parameter
    ``autostart`` (default true); a failed transition exits 1 after writing the final
    stats. At exit (SIGINT, SIGTERM, duration) it takes what is queued, writes
    ``<run_dir>/recorder.json``, closes the bag and prints ``{"bag_dir", "topics"}`` as JSON.
    """
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=["recorder", *ros_args], signal_handler_options=SignalHandlerOptions.ALL)
    node = RecorderNode(parameter_overrides=overrides_from_args(args))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    code = 0
    try:
        if getattr(args, "autostart", False) or bool(node.p("autostart")):
            for trigger in (node.trigger_configure, node.trigger_activate):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    code = 1
                    return code
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        while rclpy.ok() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # a second Ctrl-C (a terminal signals the process group, and ros2 launch forwards one
        # more) must not interrupt the orderly stop: what is queued is still taken and stored
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        counts = node.finish()
        if node.config is not None and code == 0:
            print(json.dumps({"bag_dir": str(node.config.bag_dir), "topics": counts}))
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``recorder [options] [--autostart] [--ros-args ...]``."""
    argv, ros_args = split_ros_args(argv)
    args = build_parser().parse_args([a for a in argv if a])  # launch may pass an empty argument
    return run_recorder(args, ros_args)


if __name__ == "__main__":
    sys.exit(main())
