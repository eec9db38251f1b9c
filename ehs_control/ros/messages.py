"""Serialized messages of the stack's low-rate topics, built in one place for every writer.

The trajectory node publishes these bytes; the offline engine writes the same bytes into
``run.mcap``, so both logs carry identical reference previews.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ehs_control.core.trajectories import Trajectory
from ehs_control.ros.contract import JOINT_NAME
from ehs_control.ros.trajectory_points import POINT_FIELDS, trajectory_points
from ehs_control.ros.wire import encode_joint_trajectory

__all__ = [
    "PREVIEW_SECONDS",
    "joint_trajectory_points",
    "message_class",
    "reference_preview",
]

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
) -> bytes:
    """Serialized ``trajectory_msgs/JointTrajectory``: y_d, y_d', y_d'' at ``rate_hz``.

    Header stamp = the reference's t = 0 in the run's clock; ``time_from_start`` per point.
    """
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    rows = trajectory.sample(t)
    times = [round(ti * 1e9) for ti in t.tolist()]
    return encode_joint_trajectory(
        start_ns, [JOINT_NAME], times, rows[:, 0:1], rows[:, 1:2], rows[:, 2:3]
    )


def joint_trajectory_points(msg: Any, joint: str = JOINT_NAME) -> dict[str, Any]:
    """The points of a ``trajectory_msgs/JointTrajectory`` for the one joint ``joint``:
    ``start_ns`` (header stamp, run clock; 0 = at once), ``times`` [s from the start],
    ``positions``, and ``velocities`` / ``accelerations`` (None when the points carry none).
    ``TrajectoryError`` names what is malformed."""
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    times = [(p.time_from_start.sec, p.time_from_start.nanosec) for p in msg.points]
    fields = {f: [tuple(getattr(p, f)) for p in msg.points] for f in POINT_FIELDS}
    return trajectory_points(stamp, list(msg.joint_names), times, fields, joint)
