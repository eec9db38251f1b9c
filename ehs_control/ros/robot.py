"""The actuator as ROS tools see a robot: its URDF, ``/joint_states`` and the joint's transform.

One source of truth: the URDF is generated from the controller's parameters (the nominal
model's ``nominal.link_length`` and ``nominal.link_mass``, the joint limits from
``safety.angle_limit``), and the transforms from the same joint geometry
(:func:`urdf_joints`, :func:`rotation`). Frames follow REP 103 (x forward, y left, z up, SI units,
right-handed) and REP 105 (``base_link`` is the robot's base, fixed here):

- ``base_link``: the actuator's mounting, on the floor; ``ehs_housing`` sits on it.
- ``ehs_joint`` (revolute, axis +x, origin :data:`PIVOT_HEIGHT` ``* L`` above ``base_link``):
  the rotary vane actuator's shaft; angle 0 = the linkage hanging straight down (the gravity
  torque is 0.5 M g L sin(phi), control-spec section 1), positive swings its tip to +y.
- ``ehs_link``: the linkage, a uniform rod of length L and mass M along its -z axis.
- ``ehs_reference_joint`` / ``ehs_reference_link``: a massless ghost of the linkage at the
  reference angle y_d, for display beside the measured one.

``/joint_states`` (sensor_msgs/JointState, SI): both joints' position [rad] (the measured angle
and the reference) and velocity [rad/s] (the observer's x2h and y_d'; empty when the law has
no velocity estimate), stamped with the tick's time, at :data:`JOINT_STATES_RATE_HZ` of the
run's clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from ehs_control.ros.contract import JOINT_NAME
from ehs_control.ros.wire import TransformStamped, encode_joint_state, encode_tf_message

__all__ = [
    "BASE_FRAME",
    "JOINT_STATES_RATE_HZ",
    "LINK_FRAME",
    "REFERENCE_FRAME",
    "REFERENCE_JOINT",
    "RobotModel",
    "joint_state_every",
    "joint_state_message",
    "joint_state_ticks",
    "joint_transforms",
    "rotation",
    "tf_message",
    "urdf_joints",
]

BASE_FRAME = "base_link"
HOUSING_FRAME = "ehs_housing"
LINK_FRAME = "ehs_link"
REFERENCE_JOINT = "ehs_reference_joint"
REFERENCE_FRAME = "ehs_reference_link"
#: the joint axis in the parent frame (REP 103: x forward)
AXIS = (1.0, 0.0, 0.0)
#: the shaft's height above base_link, in linkage lengths (the hanging arm clears the floor)
PIVOT_HEIGHT = 1.25
#: /joint_states per second of the run's clock (decimated from the control rate)
JOINT_STATES_RATE_HZ = 50.0
_ROD_RADIUS = 0.02  # [m] drawn radius of the linkage


def joint_state_every(period: float, rate_hz: float = JOINT_STATES_RATE_HZ) -> int:
    """Ticks between two ``/joint_states`` at control period ``period`` [s] (>= 1)."""
    return max(1, round(1.0 / (period * rate_hz)))


class UrdfJoint(NamedTuple):
    """A URDF joint: names, its origin's translation [m] and axis (no rpy: all are 0 here)."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    axis: tuple[float, float, float]


def urdf_joints(text: str) -> list[UrdfJoint]:
    """The joints of a URDF as :func:`RobotModel.urdf` writes it (zero ``rpy`` origins)."""
    import xml.etree.ElementTree as ET

    def vec(elem: Any, attr: str, default: str) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in (default if elem is None else elem.get(attr, default)).split())
        return x, y, z

    out = []
    for j in ET.fromstring(text).iter("joint"):
        out.append(
            UrdfJoint(
                j.get("name", ""), j.get("type", ""), j.find("parent").get("link"),
                j.find("child").get("link"), vec(j.find("origin"), "xyz", "0 0 0"),
                vec(j.find("axis"), "xyz", "1 0 0"),
            )
        )  # fmt: skip
    return out


def joint_transforms(
    joints: list[UrdfJoint], positions: Mapping[str, float], stamp_ns: int
) -> list[TransformStamped]:
    """The transform of every joint's child in its parent at ``stamp_ns`` [ns]: a fixed joint
    at its origin, a revolute one rotated about its axis by its position in ``positions``
    [rad] (a movable joint without one is left out)."""
    out = []
    for j in joints:
        if j.kind != "fixed" and j.name not in positions:
            continue
        q = rotation(j.axis, float(positions.get(j.name, 0.0)))
        out.append(TransformStamped(int(stamp_ns), j.parent, j.child, j.xyz, q))
    return out


def tf_message(joints: list[UrdfJoint], positions: Mapping[str, float], stamp_ns: int) -> bytes:
    """Serialized ``tf2_msgs/msg/TFMessage`` of :func:`joint_transforms`."""
    return encode_tf_message(joint_transforms(joints, positions, stamp_ns))


def rotation(axis: tuple[float, float, float], angle: float) -> tuple[float, ...]:
    """The unit quaternion (x, y, z, w) of a rotation by ``angle`` [rad] about ``axis``."""
    n = math.sqrt(sum(a * a for a in axis)) or 1.0
    s = math.sin(0.5 * angle) / n
    return axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle)


class RobotModel:
    """The actuator's geometry: linkage length L [m], mass M [kg], joint limit [rad]."""

    def __init__(self, link_length: float, link_mass: float, angle_limit: float) -> None:
        if not (link_length > 0 and link_mass >= 0 and angle_limit > 0):
            raise ValueError(
                f"robot model: link_length {link_length}, link_mass {link_mass}, "
                f"angle_limit {angle_limit}: need L > 0, M >= 0, limit > 0"
            )
        self.length, self.mass, self.limit = float(link_length), float(link_mass), angle_limit

    @classmethod
    def from_controller(cls, cfg: Mapping[str, Any]) -> RobotModel:
        """The model of a controller section (its nominal model and safety limit)."""
        return cls(
            float(cfg["nominal.link_length"]),
            float(cfg["nominal.link_mass"]),
            float(cfg["safety.angle_limit"]),
        )

    def rod_inertia(self) -> float:
        """A uniform rod's inertia about its centre, perpendicular to it: M L^2 / 12 [kg m^2]."""
        return self.mass * self.length**2 / 12.0

    def _link(self, name: str, colour: str, alpha: float, inertial: bool) -> str:
        L, r = self.length, _ROD_RADIUS
        visual = (
            f'    <visual>\n      <origin xyz="0 0 {-L / 2:.9g}" rpy="0 0 0"/>\n'
            f'      <geometry><cylinder radius="{r}" length="{L:.9g}"/></geometry>\n'
            f'      <material name="{name}_colour"><color rgba="{colour} {alpha}"/></material>\n'
            "    </visual>\n"
        )
        body = visual
        if inertial:
            i = self.rod_inertia()
            body += (
                f'    <inertial>\n      <origin xyz="0 0 {-L / 2:.9g}" rpy="0 0 0"/>\n'
                f'      <mass value="{self.mass:.9g}"/>\n'
                f'      <inertia ixx="{i:.9g}" ixy="0" ixz="0" iyy="{i:.9g}" iyz="0" izz="0"/>\n'
                "    </inertial>\n"
                f'    <collision>\n      <origin xyz="0 0 {-L / 2:.9g}" rpy="0 0 0"/>\n'
                f'      <geometry><cylinder radius="{r}" length="{L:.9g}"/></geometry>\n'
                "    </collision>\n"
            )
        return f'  <link name="{name}">\n{body}  </link>\n'

    def _joint(self, name: str, child: str, velocity: float) -> str:
        z = PIVOT_HEIGHT * self.length
        return (
            f'  <joint name="{name}" type="revolute">\n'
            f'    <parent link="{BASE_FRAME}"/>\n    <child link="{child}"/>\n'
            f'    <origin xyz="0 0 {z:.9g}" rpy="0 0 0"/>\n'
            f'    <axis xyz="{AXIS[0]:g} {AXIS[1]:g} {AXIS[2]:g}"/>\n'
            f'    <limit lower="{-self.limit!r}" upper="{self.limit!r}" effort="0" '
            f'velocity="{velocity:g}"/>\n'
            "  </joint>\n"
        )

    def urdf(self, max_rate: float = 50.0) -> str:
        """The URDF (XML text); ``max_rate`` [rad/s] is the joints' velocity limit."""
        z = PIVOT_HEIGHT * self.length
        housing = (
            f'  <link name="{BASE_FRAME}"/>\n'
            f'  <link name="{HOUSING_FRAME}">\n    <visual>\n'
            f'      <origin xyz="0 0 {z / 2:.9g}" rpy="0 0 0"/>\n'
            f'      <geometry><box size="0.1 0.15 {z:.9g}"/></geometry>\n'
            '      <material name="housing"><color rgba="0.35 0.35 0.4 1"/></material>\n'
            "    </visual>\n  </link>\n"
            f'  <joint name="ehs_housing_mount" type="fixed">\n'
            f'    <parent link="{BASE_FRAME}"/>\n    <child link="{HOUSING_FRAME}"/>\n'
            '    <origin xyz="-0.08 0 0" rpy="0 0 0"/>\n  </joint>\n'
        )
        return (
            '<?xml version="1.0"?>\n<robot name="ehs_actuator">\n'
            + housing
            + self._link(LINK_FRAME, "0.85 0.45 0.1", 1.0, True)
            + self._joint(JOINT_NAME, LINK_FRAME, max_rate)
            + self._link(REFERENCE_FRAME, "0.2 0.6 0.9", 0.35, False)
            + self._joint(REFERENCE_JOINT, REFERENCE_FRAME, max_rate)
            + "</robot>\n"
        )


def joint_state_ticks(ticks: np.ndarray, ok: np.ndarray, y: np.ndarray, every: int) -> np.ndarray:
    """Indices of the rows that get a ``/joint_states``: tick a multiple of ``every``, ``ok``
    (the controller ran and had a sample) and a finite angle ``y``."""
    keep = (np.asarray(ticks, np.int64) % every == 0) & np.asarray(ok, bool)
    return np.flatnonzero(keep & np.isfinite(np.asarray(y, float)))


def joint_state_message(stamp_ns: int, y: float, yd: float, v: float, vd: float) -> bytes:
    """Serialized ``/joint_states`` at ``stamp_ns`` [ns]: the actuator joint at ``y`` [rad],
    ``v`` [rad/s] and the reference ghost at ``yd``, ``vd`` (velocities empty unless both are
    finite)."""
    vel = (float(v), float(vd)) if math.isfinite(v) and math.isfinite(vd) else ()
    return encode_joint_state(
        int(stamp_ns), (JOINT_NAME, REFERENCE_JOINT), (float(y), float(yd)), vel
    )
