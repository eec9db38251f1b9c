"""The reference as the controller receives it: a whole trajectory, sampled at its own rate.

As ros2_control's joint_trajectory_controller takes a whole trajectory and samples it each
control period, the controller takes the *definition* of the reference once (a ``trajectory``
parameter section plus a start time, :func:`spec_to_text`) and evaluates y_d and its three
derivatives analytically at every tick (:class:`TickSampler`). Nothing at 10 kHz depends on the
trajectory node, and the samples are the very numbers the offline engine uses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import yaml

from ehs_control.core.errors import TrajectoryError
from ehs_control.core.params import SCHEMA, validate_value, yaml_load
from ehs_control.core.trajectories import Trajectory, Waypoints, trajectory_from_config

__all__ = [
    "ReferenceSpec",
    "SourceLock",
    "TickSampler",
    "checked_waypoints",
    "spec_from_text",
    "spec_to_text",
]

BLOCK_TICKS = 4096


class ReferenceSpec:
    """A validated ``trajectory`` section and the run-clock time [ns] where its t = 0 lies."""

    def __init__(self, section: Mapping[str, Any], start_ns: int, source: str = "") -> None:
        values = {}
        for name in SCHEMA["trajectory"]:
            if name.startswith("ros."):
                continue
            if name not in section:
                raise TrajectoryError(f"reference spec lacks trajectory.{name}")
            values[name] = validate_value("trajectory", name, section[name])
        self.section = values
        self.start_ns = int(start_ns)
        #: the publishing node's session token ("" in a spec written by hand): a controller
        #: follows the references of one source until it is reset (one publisher per stream)
        self.source = str(source)
        self.trajectory: Trajectory = trajectory_from_config(values)


def spec_to_text(section: Mapping[str, Any], start_ns: int, source: str = "") -> str:
    """YAML text of a reference spec (the ``std_msgs/String`` payload)."""
    body = {k: v for k, v in section.items() if not k.startswith("ros.")}
    doc: dict[str, Any] = {"start_ns": int(start_ns), "trajectory": body}
    if source:
        doc["source"] = source
    return yaml.safe_dump(doc, sort_keys=True)


def spec_from_text(text: str) -> ReferenceSpec:
    """Parse and validate a spec; raises :class:`TrajectoryError` or ``ConfigError``."""
    try:
        doc = yaml_load(text)
    except yaml.YAMLError as err:
        raise TrajectoryError(f"reference spec is not YAML: {err}") from err
    if not isinstance(doc, Mapping) or not isinstance(doc.get("trajectory"), Mapping):
        raise TrajectoryError("reference spec must map 'trajectory' to a parameter section")
    start = doc.get("start_ns", 0)
    if isinstance(start, bool) or not isinstance(start, int):
        raise TrajectoryError(f"reference spec start_ns must be an integer, got {start!r}")
    source = doc.get("source", "")
    if not isinstance(source, str):
        raise TrajectoryError(f"reference spec source must be a string, got {source!r}")
    return ReferenceSpec(doc["trajectory"], start, source)


class SourceLock:
    """One publisher per stream, for the reference: the first source seen is followed, any
    other is refused (counted) until :meth:`release` (the controller's ``~/reset``)."""

    def __init__(self) -> None:
        self.source: str | None = None
        self.refused = 0

    def accept(self, source: str) -> bool:
        """Whether a spec from ``source`` is followed (locks on the first one)."""
        if self.source is None:
            self.source = source
        if source == self.source:
            return True
        self.refused += 1
        return False

    def release(self) -> None:
        self.source = None


class TickSampler:
    """[yd, yd', yd'', yd'''] at tick k of a grid t_k = epoch + k h, in blocks of ticks.

    The reference time of tick k is ``k * h - offset`` with ``offset = (start - epoch) / 1e9``,
    which is exactly the offline engine's ``k * h`` when the reference starts at the epoch.
    Before the start the reference holds its initial position at rest.
    """

    def __init__(
        self, trajectory: Trajectory, period: float, offset_s: float, block: int = BLOCK_TICKS
    ) -> None:
        self.trajectory, self.period, self.offset = trajectory, float(period), float(offset_s)
        self._block = block
        self._k0 = 0
        self._rows = np.zeros((0, 4))
        self._initial = np.array([float(trajectory.sample(np.zeros(1))[0, 0]), 0.0, 0.0, 0.0])

    def table(self, n: int) -> np.ndarray:
        """The rows of ticks 0 .. n-1 at once (n x 4), the values :meth:`at_tick` gives: a
        real-time loop of known length reads them without computing inside a period."""
        t = np.arange(0, n) * self.period
        if self.offset != 0.0:
            t = t - self.offset
        rows = np.ascontiguousarray(self.trajectory.sample(t))
        rows[t < 0.0] = self._initial
        return rows

    def state_at(self, k: int) -> np.ndarray:
        """The row of tick ``k`` computed on its own (the block in use is kept): where a
        reference planned to take over at tick ``k`` must begin."""
        t = k * self.period - self.offset
        if t < 0.0:
            return self._initial.copy()
        return self.trajectory.sample(np.array([t]))[0]

    def at_tick(self, k: int) -> np.ndarray:
        """The reference row for tick ``k`` (a view; do not modify)."""
        i = k - self._k0
        if not 0 <= i < self._rows.shape[0]:
            self._k0 = k
            t = np.arange(k, k + self._block) * self.period
            if self.offset != 0.0:
                t = t - self.offset
            rows = np.ascontiguousarray(self.trajectory.sample(t))
            rows[t < 0.0] = self._initial
            self._rows = rows
            i = 0
        return self._rows[i]


#: A joint trajectory whose first point is at its start must begin where the reference is,
#: to within this [rad] (a step in y_d is a step the law is asked to follow in one period).
START_JUMP_RAD = 1e-3


def checked_waypoints(
    points: Mapping[str, Any],
    state: Sequence[float],
    angle_limit: float,
    design_speed: float,
) -> Waypoints:
    """The reference a controller switches to for a joint trajectory's ``points`` (``times``
    [s from its start], ``positions``, optional ``velocities`` / ``accelerations``), reached
    from ``state`` = (y_d, y_d', y_d'') in force at the start
    (:meth:`~ehs_control.core.trajectories.Waypoints.continuing`).

    ``TrajectoryError`` with the reason: what :class:`Waypoints` refuses, a position beyond
    ``angle_limit`` [rad], or a peak speed above twice ``design_speed`` [rad/s], the speed the
    law was built for (C4's RBF centres)."""
    times, positions = list(points["times"]), list(points["positions"])
    if times and times[0] <= 0.0 and abs(positions[0] - state[0]) > START_JUMP_RAD:
        raise TrajectoryError(
            f"its first point, at its start, is {positions[0] - state[0]:+.4g} rad from the "
            f"reference in force (a step; at most {START_JUMP_RAD:g} rad): give it a later time"
        )
    traj = Waypoints.continuing(
        state, times, positions, points.get("velocities"), points.get("accelerations")
    )
    grid = np.concatenate(
        [np.linspace(a, b, 65) for a, b in zip(traj.times[:-1], traj.times[1:], strict=True)]
    )  # every segment sampled alike (an overshoot between two points is seen)
    peak_angle = float(np.max(np.abs(traj.sample(grid)[:, 0])))
    if peak_angle > angle_limit:
        raise TrajectoryError(
            f"it reaches {peak_angle:.4g} rad, beyond safety.angle_limit ({angle_limit:g} rad)"
        )
    speed, allowed = traj.peak_speed(), 2.0 * max(design_speed, 1e-3)
    if speed > allowed:
        raise TrajectoryError(
            f"peak speed {speed:.4g} rad/s: more than twice the {design_speed:.4g} rad/s the "
            "law was built for (restart the controller on a spec this fast)"
        )
    return traj
