"""The points of a ``trajectory_msgs/JointTrajectory`` for one joint, checked: one reader for
rclpy's message objects (:func:`ehs_control.ros.messages.joint_trajectory_points`) and for
serialized bytes (:func:`joint_trajectory_points_from_bytes`, what the trajectory planner's
worker process reads). Plain Python and numpy: the worker imports nothing else."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ehs_control.core.errors import TrajectoryError
from ehs_control.ros.wire import WireError, decode_joint_trajectory

__all__ = ["POINT_FIELDS", "joint_trajectory_points_from_bytes", "trajectory_points"]

#: The per-point arrays a reference reads (effort is ignored).
POINT_FIELDS = ("positions", "velocities", "accelerations")


def joint_trajectory_points_from_bytes(data: bytes, joint: str) -> dict[str, Any]:
    """:func:`trajectory_points` of a serialized message (a raw subscription's bytes)."""
    try:
        msg = decode_joint_trajectory(data)
    except WireError as err:
        raise TrajectoryError(str(err)) from None
    return trajectory_points(msg.stamp_ns, list(msg.joint_names), msg.times, msg.fields, joint)


def trajectory_points(
    stamp_ns: int,
    names: list[str],
    times: Sequence[tuple[int, int]],
    fields: Mapping[str, Sequence[Sequence[float]]],
    joint: str,
) -> dict[str, Any]:
    """``start_ns`` (header stamp, run clock; 0 = at once), ``times`` [s from the start, from
    (sec, nanosec)], ``positions``, and ``velocities`` / ``accelerations`` (None when the points
    carry none) of a trajectory for the one joint ``joint``; ``TrajectoryError`` names what
    is malformed."""
    if names != [joint]:
        raise TrajectoryError(f"joint_names must be [{joint!r}], got {names}")
    if not times:
        raise TrajectoryError("the trajectory has no point")
    out: dict[str, Any] = {"start_ns": int(stamp_ns), "times": [s + ns * 1e-9 for s, ns in times]}
    for field in POINT_FIELDS:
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
