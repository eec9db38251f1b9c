"""Serialized messages of the stack's low-rate topics, built in one place for every writer.

The trajectory node publishes these bytes; the offline engine writes the same bytes into
``run.mcap``, so both logs carry identical reference previews.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ehs_control.core.errors import TrajectoryError
from ehs_control.core.trajectories import Trajectory
from ehs_control.ros.contract import JOINT_NAME
from ehs_control.ros.wire import WireError, decode_joint_trajectory, encode_joint_trajectory

__all__ = [
    "PREVIEW_SECONDS",
    "joint_trajectory_points",
    "joint_trajectory_points_from_bytes",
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
    fields = {f: [tuple(getattr(p, f)) for p in msg.points] for f in _FIELDS}
    return _points(stamp, list(msg.joint_names), times, fields, joint)


def joint_trajectory_points_from_bytes(data: bytes, joint: str = JOINT_NAME) -> dict[str, Any]:
    """:func:`joint_trajectory_points` of a serialized message (a raw subscription's bytes)."""
    try:
        msg = decode_joint_trajectory(data)
    except WireError as err:
        raise TrajectoryError(str(err)) from None
    return _points(msg.stamp_ns, list(msg.joint_names), msg.times, msg.fields, joint)


_FIELDS = ("positions", "velocities", "accelerations")


def _points(
    stamp_ns: int,
    names: list[str],
    times: Sequence[tuple[int, int]],
    fields: Mapping[str, Sequence[Sequence[float]]],
    joint: str,
) -> dict[str, Any]:
    if names != [joint]:
        raise TrajectoryError(f"joint_names must be [{joint!r}], got {names}")
    if not times:
        raise TrajectoryError("the trajectory has no point")
    out: dict[str, Any] = {"start_ns": int(stamp_ns), "times": [s + ns * 1e-9 for s, ns in times]}
    for field in _FIELDS:
        sizes = {len(v) for v in fields[field]}
        if sizes == {0} and field != "positions":
            out[field] = None
            continue
        if sizes != {1}:
            raise TrajectoryError(
                f"every point needs one value in {field} (one joint)"
                + ("" if field == "positions" else ", or none in every point")
            )
        out[field] = [float(v[0]) for v in fields[field]]
    return out
