"""rclpy lifecycle nodes: thin adapters between ROS messages and the numerical core.

Every node translates messages to arrays (:mod:`structctl_ros.nodes.common`), calls ONE
core step and publishes the result. Nodes: ``plant_sim``, ``estimator``, ``controller``.
Run one with ``python -m structctl_ros.nodes.<node> [--autostart] --ros-args ...``.
"""
