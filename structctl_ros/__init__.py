"""structctl_ros: active control of flexible structures as ROS 2 nodes.

The numerical core lives in :mod:`structctl_ros.core` and never imports rclpy.
"""

__version__ = "0.1.0"
