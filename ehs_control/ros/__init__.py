"""The ROS 2 layer shared by every node: topic contract, wire codec, loop, parameters.

Imports rclpy (except :mod:`.wire`, :mod:`.contract`, :mod:`.trajectory_points` and
:mod:`.trajectory_planner`, which are plain Python); the math lives in :mod:`ehs_control.core`.
"""
