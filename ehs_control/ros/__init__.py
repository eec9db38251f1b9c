"""The ROS 2 layer shared by every node: topic contract, wire codec, loop, parameters.

Imports rclpy (except :mod:`.wire` and :mod:`.contract`, which are plain Python); the math lives
in :mod:`ehs_control.core`.
"""
