"""ROS-free numerical core: structural models, modal analysis, state space,
discretization, control design and simulation.

Nothing in this package may import ``rclpy`` (enforced by ``test/test_core_is_ros_free.py``).
"""
