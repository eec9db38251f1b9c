"""EHPS controller package: everything that runs against real hardware.

``ehs_control.core`` is pure (numpy/numba, no rclpy); ``ehs_control.nodes`` holds the thin ROS 2
nodes. This package never imports ``ehs_sim``.
"""

__version__ = "0.1.0"
