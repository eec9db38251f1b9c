"""rclpy message objects of the stack's low-rate topics, built in one place for every writer.

The trajectory node publishes these; the offline engine serializes the same objects into
``run.mcap``, so both logs carry identical reference previews.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ehs_control.core.trajectories import Trajectory
from ehs_control.ros.contract import JOINT_NAME
from ehs_control.ros.wire import split_ns

__all__ = ["PREVIEW_SECONDS", "message_class", "reference_preview"]

#: Length of the reference preview [s].
PREVIEW_SECONDS = 60.0


def message_class(type_name: str) -> Any:
    """The rclpy class of ``pkg/msg/Type`` (ImportError/AttributeError/ValueError if unknown)."""
    import importlib

    pkg, kind, name = type_name.split("/")
    if kind != "msg":
        raise ValueError(f"{type_name!r} is not a message type")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def reference_preview(
    trajectory: Trajectory, start_ns: int, rate_hz: float, seconds: float = PREVIEW_SECONDS
) -> Any:
    """``trajectory_msgs/JointTrajectory`` of y_d, y_d', y_d'' at ``rate_hz`` from ``start_ns``.

    Header stamp = the reference's t = 0 in the run's clock; ``time_from_start`` per point.
    """
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    rows = trajectory.sample(t)
    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(start_ns)
    msg.joint_names = [JOINT_NAME]
    points = []
    for ti, row in zip(t.tolist(), rows.tolist(), strict=True):
        p = JointTrajectoryPoint(positions=[row[0]], velocities=[row[1]], accelerations=[row[2]])
        p.time_from_start.sec, p.time_from_start.nanosec = split_ns(round(ti * 1e9))
        points.append(p)
    msg.points = points
    return msg
