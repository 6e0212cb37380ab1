"""rclpy lifecycle nodes: thin adapters between ROS messages and the numerical core.

Every node translates messages to arrays (:mod:`structctl_ros.nodes.codecs`), calls ONE
core step and publishes the result. Nodes: ``plant_sim``, ``estimator``, ``controller``.
Run one with ``python -m structctl_ros.nodes.<node> [--autostart] --ros-args ...``.

Shared machinery, one purpose per module: :mod:`.qos` (profiles), :mod:`.stamps` (sample
stamps, input time reference), :mod:`.codecs` (JointState <-> array, drop counters),
:mod:`.timing` (loop statistics), :mod:`.params` (declarative parameter specs),
:mod:`.hotloop` (the data path's thread), :mod:`.base` (:class:`~.base.StructNode`) and
:mod:`.entry` (the process entry point).
"""
