"""``composed``: the estimator and the controller in ONE process (one executor), fused.

Same nodes, names, parameters and lifecycle services as ``python -m
structctl_ros.nodes.estimator`` plus ``... .controller``, but the estimate does not travel
over DDS between them: at construction (before configure) the controller is switched to
local estimate input (``ControllerNode.local_estimate_input``: no subscription on
``estimate_topic``) and its ``on_local_estimate`` is registered as a local sink of the
estimator (``EstimatorNode.add_local_sink``). Each estimate ``xhat_k`` is handed to the
controller on the estimator's hot loop thread -- the command ``u_k`` is computed and
published in the same call -- and only then published on ``estimate`` (still read by the
supervisor and the recorder). The controller's own hot loop keeps only its other inputs
(``sensors`` for output-feedback laws, ``/clock`` in lockstep). Stats: the controller's
``estimate_source`` is ``local``, the estimator's ``local_sinks`` is 1.

Started by ``structctl run --composed`` and by ``bench/live_chain.run_composed`` (the
``1000 Hz composed`` case of ``bench/p1_latency.py``).
"""
from __future__ import annotations

from .entry import main as node_main
from .controller import ControllerNode
from .estimator import EstimatorNode


def wire(nodes: list) -> None:
    """Connect the estimator's output directly to the controller (before configure)."""
    estimator, controller = nodes
    if not (isinstance(estimator, EstimatorNode) and isinstance(controller, ControllerNode)):
        raise TypeError(f"composed.wire: expected [EstimatorNode, ControllerNode], got "
                        f"{[type(n).__name__ for n in nodes]}")
    controller.local_estimate_input = True
    estimator.add_local_sink(controller.on_local_estimate)


def main(argv=None) -> int:
    """Entry point: ``python -m structctl_ros.nodes.composed [--autostart] --ros-args ...``."""
    return node_main((EstimatorNode, ControllerNode), argv, name="composed", wire=wire)


if __name__ == "__main__":
    raise SystemExit(main())
