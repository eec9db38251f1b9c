"""Node parameters the way rclpy and its tools see them: typed, ranged, read-only where only the
start value matters (issue 14, item 4). The nodes' own declaration code, on a real rclpy node."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy")

from ehs_control.core.errors import ConfigError  # noqa: E402
from ehs_control.ros.node_params import declare_sections, on_change  # noqa: E402


@pytest.fixture
def make_node(ros_env):
    import rclpy
    from rclpy.parameter import Parameter

    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []

    def make(name: str, **overrides):
        params = [Parameter(k, value=v) for k, v in overrides.items()]
        node = rclpy.create_node(
            name,
            context=context,
            parameter_overrides=params,
            start_parameter_services=False,
            enable_rosout=False,
        )
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.destroy_node()
    context.try_shutdown()


def test_descriptors_carry_type_and_range(make_node) -> None:
    from rcl_interfaces.msg import ParameterType

    node = make_node("controller")
    declare_sections(node, "controller", dynamic=("safety.",))
    limit = node.describe_parameter("safety.voltage_limit")
    assert limit.type == ParameterType.PARAMETER_DOUBLE
    assert not limit.dynamic_typing and not limit.read_only
    (rng,) = limit.floating_point_range
    assert (rng.from_value, rng.to_value) == (0.0, math.inf)
    hold = node.describe_parameter("safety.hold_ticks")
    assert hold.type == ParameterType.PARAMETER_INTEGER
    assert hold.integer_range[0].from_value == 0
    assert node.describe_parameter("law").read_only
    assert node.describe_parameter("bsmc.k").read_only


def test_a_run_time_change_keeps_the_type_and_the_range(make_node) -> None:
    from rclpy.parameter import Parameter

    node = make_node("controller")
    cfg = declare_sections(node, "controller", dynamic=("safety.",))["controller"]
    on_change(node, "controller", cfg, lambda new: None)
    # `ros2 param set /controller safety.voltage_limit 12` sends an integer
    (as_int,) = node.set_parameters([Parameter("safety.voltage_limit", value=12)])
    assert not as_int.successful
    assert node.get_parameter("safety.voltage_limit").type_ == Parameter.Type.DOUBLE
    (below,) = node.set_parameters([Parameter("safety.voltage_limit", value=-1.0)])
    assert not below.successful
    (zero,) = node.set_parameters([Parameter("safety.voltage_limit", value=0.0)])
    assert not zero.successful, "the schema's open end (0, inf) is refused by its own check"
    (good,) = node.set_parameters([Parameter("safety.voltage_limit", value=12.0)])
    assert good.successful and cfg["safety.voltage_limit"] == 12.0


def test_start_only_parameter_is_read_only_in_a_writable_group(make_node) -> None:
    from rclpy.parameter import Parameter

    node = make_node("plant")
    declare_sections(node, "plant", dynamic=("safety.",))
    assert node.describe_parameter("safety.arm_on_start").read_only
    assert not node.describe_parameter("safety.command_timeout").read_only
    (result,) = node.set_parameters([Parameter("safety.arm_on_start", value=True)])
    assert not result.successful


def test_command_line_integer_for_a_double_is_the_number(make_node) -> None:
    node = make_node("controller", **{"safety.voltage_limit": 12, "safety.measurement_timeout": 1})
    cfg = declare_sections(node, "controller")["controller"]
    assert cfg["safety.voltage_limit"] == 12.0 and isinstance(cfg["safety.voltage_limit"], float)
    assert node.get_parameter("safety.measurement_timeout").value == 1.0


def test_command_line_value_out_of_range_names_the_key(make_node) -> None:
    node = make_node("controller", **{"safety.voltage_limit": -1.0})
    with pytest.raises(ConfigError, match=r"controller\.safety\.voltage_limit .*outside"):
        declare_sections(node, "controller")
