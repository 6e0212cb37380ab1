"""``composed``: the estimator and the controller in ONE process (one executor).

Same nodes, names, parameters and topics as ``python -m structctl_ros.nodes.estimator``
plus ``... .controller`` (each keeps its lifecycle services and its own hot loop
thread); ``estimate`` travels inside the process. ``structctl run`` starts separate
processes; this entry is the composition experiment measured by ``bench/p1_latency.py``.
"""
from __future__ import annotations

from .common import main as node_main
from .controller import ControllerNode
from .estimator import EstimatorNode


def main(argv=None) -> int:
    """Entry point: ``python -m structctl_ros.nodes.composed [--autostart] --ros-args ...``."""
    return node_main((EstimatorNode, ControllerNode), argv, name="composed")


if __name__ == "__main__":
    raise SystemExit(main())
