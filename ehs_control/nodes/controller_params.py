"""The ``controller`` section: everything the controller node reads, in file order. The laws'
gains (:mod:`ehs_control.core.law_params`), the nominal model
(:mod:`ehs_control.core.model_params`), the node's own ROS settings (declared here, read by
:mod:`ehs_control.nodes.controller`), the controller side's safety layer and authentication
(:mod:`ehs_control.core.safety_params`) and the in-process executive
(:mod:`ehs_control.executive.params`). Registered on import (order 20)."""

from __future__ import annotations

from ehs_control.core.law_params import LAW_PARAMS
from ehs_control.core.model_params import physical_params
from ehs_control.core.params.registry import register_section
from ehs_control.core.params.schema import Param, ros_params, wait_for_recorders
from ehs_control.core.safety_params import AUTH, CONTROLLER_SAFETY
from ehs_control.executive.params import EXECUTIVE_PARAMS

__all__ = ["CONTROLLER_NODE_PARAMS", "CONTROLLER_PARAMS"]

#: The controller node's ``ros.*`` settings.
CONTROLLER_NODE_PARAMS: list[Param] = [
    *ros_params("controller node"),
    Param(
        "ros.state_every",
        1,
        "controller node: publish /ehs/controller/state every N ticks (0 = never)",
        "",
        0,
    ),
    wait_for_recorders("controller node"),
    Param(
        "ros.max_trajectory_points",
        5000,
        "controller node: a JointTrajectory on ~/joint_trajectory with more points is refused "
        "(counted, the reason logged); one within it is checked and tabulated in a worker "
        "process, never on the loop's thread",
        "",
        2,
        1_000_000,
    ),
]

CONTROLLER_PARAMS: list[Param] = [
    *LAW_PARAMS,
    *physical_params("nominal.", "controller's nominal model"),
    *CONTROLLER_NODE_PARAMS,
    *CONTROLLER_SAFETY,
    *AUTH,
    *EXECUTIVE_PARAMS,
]

register_section("controller", CONTROLLER_PARAMS, order=20)
