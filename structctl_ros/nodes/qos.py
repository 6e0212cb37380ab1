"""QoS profiles of the suite's topics, and the ``/diagnostics`` topic name.

``sensor_qos`` (``sensors``, ``applied``, ``command``, ``command_array``, ``estimate``, ``truth``)
    RELIABLE, KEEP_LAST, depth ``qos_depth`` (default 100, at least 10), VOLATILE.
    Reliable because every sample matters: the recorder must store every sample of
    the run (a best-effort sample dropped by DDS under load is simply gone), and in
    lockstep the plant waits for the command answering ``y_k`` before it steps --
    a single lost ``sensors``, ``estimate`` or ``command`` message would stall the
    chain until ``lockstep_timeout_s`` and force a zero command. The depth of 100
    (0.1 s at 1 kHz) lets a briefly descheduled subscriber catch up instead of
    having reliable history overwritten. Volatile: a late-joining node must not act
    on stale samples. ``qos_reliability: best_effort`` is accepted for real-time
    experiments with hardware-like lossy links (never use it with lockstep).
``diagnostics_qos`` (``/diagnostics``)
    RELIABLE, KEEP_LAST depth 10, VOLATILE (the usual ``diagnostic_aggregator`` profile).
``clock_qos`` (``/clock``, lockstep only)
    RELIABLE, KEEP_LAST depth 10, VOLATILE: every simulated time step is delivered.
``latched_qos`` (``plant_done``, ``structctl/ready``, ``command_authority``)
    RELIABLE, KEEP_LAST depth 1, TRANSIENT_LOCAL: a late subscriber still learns that
    the plant is done / a node is ready.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .params import QOS_DEPTH, QOS_RELIABILITY

#: relative: a suite under a namespace reports on ``<ns>/diagnostics`` (the root: ``/diagnostics``)
DIAGNOSTICS_TOPIC = "diagnostics"
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}


def sensor_qos(depth: int = 100, reliability: str = "reliable") -> QoSProfile:
    """QoS of the data topics (see the module docstring).

    Raises
    ------
    ConfigError
        ``depth`` or ``reliability`` outside the ranges of the parameters ``qos_depth`` and
        ``qos_reliability`` (:data:`~structctl_ros.nodes.params.QOS_DEPTH`, ``QOS_RELIABILITY``).
    """
    depth = QOS_DEPTH.check(depth)
    reliability = QOS_RELIABILITY.check(reliability)
    return QoSProfile(reliability=_RELIABILITY[reliability], history=HistoryPolicy.KEEP_LAST,
                      depth=depth, durability=DurabilityPolicy.VOLATILE)


def diagnostics_qos() -> QoSProfile:
    """QoS of ``/diagnostics``: reliable, keep_last 10, volatile."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=10, durability=DurabilityPolicy.VOLATILE)


def clock_qos() -> QoSProfile:
    """QoS of ``/clock`` in lockstep: reliable, keep_last 10, volatile."""
    return diagnostics_qos()


def latched_qos(depth: int = 1) -> QoSProfile:
    """QoS of ``plant_done`` / ``structctl/ready``: reliable, keep_last, transient_local.

    Publishers keep their one latest message (depth 1). A subscriber that hears several
    publishers on one latched topic (the plant on ``structctl/ready``) needs a deeper queue:
    with depth 1 the latched messages of nodes that became ready together overwrite each
    other before the callback takes them."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=depth, durability=DurabilityPolicy.TRANSIENT_LOCAL)
