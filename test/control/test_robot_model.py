"""The actuator's URDF (issue 31): generated from the controller's parameters, read back by a
URDF parser written by others (yourdfpy), its forward kinematics checked against the geometry
derived by hand, and the view's transforms against the parser's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_control.core.params import defaults
from ehs_control.ros.contract import JOINT_NAME
from ehs_control.ros.robot import (
    BASE_FRAME,
    LINK_FRAME,
    PIVOT_HEIGHT,
    REFERENCE_FRAME,
    REFERENCE_JOINT,
    RobotModel,
    joint_state_every,
    joint_state_message,
    urdf_joints,
)
from ehs_control.ros.wire import decode_joint_state

yourdfpy = pytest.importorskip("yourdfpy")


def _load(text: str, tmp_path) -> yourdfpy.URDF:
    path = tmp_path / "ehs.urdf"
    path.write_text(text)
    return yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)


@pytest.mark.parametrize("overrides", [[], ["controller.safety.angle_limit=0.9",
                                            "controller.nominal.link_length=0.8",
                                            "controller.nominal.link_mass=2.5"]])  # fmt: skip
def test_the_urdf_is_the_parameters(tmp_path, overrides: list[str]) -> None:
    cfg = defaults().replace(overrides)["controller"]
    robot = _load(RobotModel.from_controller(cfg).urdf(), tmp_path)
    limit, length = cfg["safety.angle_limit"], cfg["nominal.link_length"]
    assert robot.base_link == BASE_FRAME
    assert set(robot.actuated_joint_names) == {JOINT_NAME, REFERENCE_JOINT}
    for name in (JOINT_NAME, REFERENCE_JOINT):
        joint = robot.joint_map[name]
        assert joint.type == "revolute"
        assert (joint.limit.lower, joint.limit.upper) == (-limit, limit)
    link = robot.link_map[LINK_FRAME]
    assert link.inertial.mass == cfg["nominal.link_mass"]
    # a uniform rod about its centre: M L^2 / 12, its centre of mass half-way down
    assert link.inertial.inertia[0, 0] == pytest.approx(cfg["nominal.link_mass"] * length**2 / 12)
    assert link.inertial.origin[2, 3] == pytest.approx(-length / 2)
    assert robot.link_map[LINK_FRAME].visuals[0].geometry.cylinder.length == pytest.approx(length)


def test_forward_kinematics_swing_the_tip_as_derived_by_hand(tmp_path) -> None:
    """The tip of the rod (0, 0, -L in ehs_link) at angle a is (0, L sin a, h - L cos a) in
    base_link, h = PIVOT_HEIGHT L: hanging down at 0, towards +y (REP 103: left) for a > 0."""
    cfg = defaults()["controller"]
    L = cfg["nominal.link_length"]
    robot = _load(RobotModel.from_controller(cfg).urdf(), tmp_path)
    for a in (-1.0, 0.0, 0.3, 1.2):
        robot.update_cfg({JOINT_NAME: a, REFERENCE_JOINT: -a})
        tip = robot.get_transform(LINK_FRAME, BASE_FRAME) @ np.array([0, 0, -L, 1])
        want = [0, L * math.sin(a), PIVOT_HEIGHT * L - L * math.cos(a), 1]
        assert tip == pytest.approx(want, abs=1e-12)
        ghost = robot.get_transform(REFERENCE_FRAME, BASE_FRAME) @ np.array([0, 0, -L, 1])
        assert ghost[1] == pytest.approx(-want[1], abs=1e-12)


def test_the_transforms_are_the_parsers(tmp_path) -> None:
    """The /tf the view and the logs send (tf2_msgs/TFMessage, decoded by rosbags' own
    definition of it) poses every frame as yourdfpy's forward kinematics do."""
    from rosbags.typesys import Stores, get_typestore

    from ehs_control.ros.robot import tf_message

    cfg = defaults()["controller"]
    text = RobotModel.from_controller(cfg).urdf()
    robot = _load(text, tmp_path)
    a, ad = 0.7, -0.2
    robot.update_cfg({JOINT_NAME: a, REFERENCE_JOINT: ad})
    sample = decode_joint_state(joint_state_message(1_500_000_000, a, ad, 0.1, 0.2))
    at = dict(zip(sample.names, sample.position, strict=True))
    raw = tf_message(urdf_joints(text), at, sample.stamp_ns)
    tf = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(raw, "tf2_msgs/msg/TFMessage")
    assert {t.child_frame_id for t in tf.transforms} == {LINK_FRAME, REFERENCE_FRAME, "ehs_housing"}
    for t in tf.transforms:
        assert t.header.frame_id == BASE_FRAME
        assert (t.header.stamp.sec, t.header.stamp.nanosec) == (1, 500_000_000)
        q, v = t.transform.rotation, t.transform.translation
        x, y, z, w = q.x, q.y, q.z, q.w
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        want = robot.get_transform(t.child_frame_id, BASE_FRAME)
        assert rot == pytest.approx(want[:3, :3], abs=1e-12)
        assert [v.x, v.y, v.z] == pytest.approx(want[:3, 3], abs=1e-12)


def test_joint_states_carry_both_joints_in_si_and_no_nan_velocity() -> None:
    s = decode_joint_state(joint_state_message(7, 0.1, 0.2, 0.3, 0.4))
    assert s.names == (JOINT_NAME, REFERENCE_JOINT) and s.stamp_ns == 7
    assert s.position == (0.1, 0.2) and s.velocity == (0.3, 0.4) and s.effort == ()
    # a law without a velocity estimate (PID: x2h NaN): no velocities rather than NaN
    assert decode_joint_state(joint_state_message(7, 0.1, 0.2, math.nan, 0.4)).velocity == ()
    assert joint_state_every(1e-4) == 200 and joint_state_every(0.05) == 1


def test_a_model_that_cannot_be_drawn_is_refused() -> None:
    with pytest.raises(ValueError, match="link_length"):
        RobotModel(0.0, 0.1, 1.2)
