"""Process entry point of the node executables: ``--help``, ``--autostart``, composition, signals."""
from __future__ import annotations

import argparse
import signal
import sys
import traceback
from typing import Callable, Iterable, Sequence

from rclpy.lifecycle import TransitionCallbackReturn

from .base import StructNode
from .params import ParamSpec


def format_usage(node_name: str, description: str, params: Iterable[ParamSpec]) -> str:
    """The ``--help`` text of a node (no ROS needed)."""
    lines = [
        f"usage: python -m structctl_ros.nodes.{node_name} [--autostart] [--ros-args ...]",
        "",
        description,
        "",
        "options:",
        "  -h, --help     show this help and exit (does not start ROS)",
        "  --autostart    configure and activate the node itself (no lifecycle manager)",
        "  --ros-args     ROS arguments, e.g. --params-file FILE, -p name:=value, -r from:=to",
        "",
        "parameters (ros__parameters):",
    ]
    for spec in params:
        constraints = spec.constraint_text()
        lines.append(f"  {spec.name} ({spec.type_name}, default {spec.default!r}"
                     + (f"; {constraints})" if constraints else ")"))
        lines.append(f"      {spec.description}")
    return "\n".join(lines)


def split_ros_args(argv: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """``(own arguments, ["--ros-args", ...])`` of ``argv`` (default ``sys.argv[1:]``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" not in argv:
        return argv, []
    cut = argv.index("--ros-args")
    return argv[:cut], argv[cut:]


def main(node_cls: type | Sequence[type], argv: Sequence[str] | None = None, *,
         name: str | None = None, wire: Callable[[list], None] | None = None) -> int:
    """Run one node (or several: a sequence of classes, composed in one executor) here.

    ``--help`` prints the usage with all parameters and exits 0 without
    initialising ROS. ``--autostart`` configures and activates the node(s) itself.
    Everything from ``--ros-args`` on is passed to rclpy. SIGINT/SIGTERM stop the
    node(s) cleanly: the final statistics are written to ``run_dir`` before exit.
    Composed nodes keep their own names (parameters ``<node>: ros__parameters:``) and
    hot loops; topics between them stay in the process (DDS intra-process delivery)
    unless ``wire`` connects them by direct calls.
    ``wire(nodes)``, when given, is called once the nodes exist and before they are
    configured (composition: connect one node's output directly to another's input).
    """
    classes = tuple(node_cls) if isinstance(node_cls, (tuple, list)) else (node_cls,)
    name = name or classes[0].NODE_NAME
    own, ros = split_ros_args(argv)
    own = [a for a in own if a]  # launch may pass an empty argument (autostart off)
    parser = argparse.ArgumentParser(prog=f"structctl_ros.nodes.{name}", add_help=False)
    parser.add_argument("-h", "--help", action="store_true")
    parser.add_argument("--autostart", action="store_true")
    opts, unknown = parser.parse_known_args(own)
    if opts.help:
        print("\n\n".join(format_usage(name, cls.DESCRIPTION, cls.all_parameters()) for cls in classes))
        return 0
    if unknown:
        print(f"structctl_ros.nodes.{name}: unknown arguments {unknown} (use --help)", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=[f"structctl_ros.nodes.{name}"] + ros, signal_handler_options=SignalHandlerOptions.ALL)
    nodes: list[StructNode] = []
    code = 0
    try:
        # services, parameters and slow timers; the data path runs on each node's HotLoop
        executor = SingleThreadedExecutor()
        for cls in classes:
            nodes.append(cls())
            executor.add_node(nodes[-1])
        if wire is not None:
            wire(nodes)
        if opts.autostart:
            for node in nodes:
                for trigger in (node.trigger_configure, node.trigger_activate):
                    if trigger() != TransitionCallbackReturn.SUCCESS:
                        node.write_final_stats()
                        return 1
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001
        if rclpy.ok():
            traceback.print_exc()
            code = 1
        # else: an rclpy call raced with the signal-triggered shutdown; that is a clean stop
    finally:
        # a second Ctrl-C (a terminal signals the process group, and ros2 launch forwards one
        # more) must not interrupt the orderly stop: the final statistics are written once
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        for node in nodes:
            node.active = False
            node.hot_loop.stop()
            node.on_process_exit()
            node.write_final_stats()
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown()
    return code
