"""Node parameters the way rclpy and its tools see them: typed, ranged, and read-only while the
node runs (issue 14, item 4; issue 25, item 2: no limit can be lifted at run time). The nodes'
own declaration code, on a real rclpy node."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy")

from ehs_control.core.errors import ConfigError  # noqa: E402
from ehs_control.core.params import SCHEMA  # noqa: E402
from ehs_control.ros.node_params import declare_sections  # noqa: E402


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
    declare_sections(node, "controller")
    limit = node.describe_parameter("safety.voltage_limit")
    assert limit.type == ParameterType.PARAMETER_DOUBLE
    assert not limit.dynamic_typing and limit.read_only
    (rng,) = limit.floating_point_range
    assert (rng.from_value, rng.to_value) == (0.0, math.inf)
    hold = node.describe_parameter("safety.hold_ticks")
    assert hold.type == ParameterType.PARAMETER_INTEGER
    assert hold.integer_range[0].from_value == 0
    assert node.describe_parameter("law").read_only
    assert node.describe_parameter("bsmc.k").read_only


#: Values that lift a limit or a watchdog, per type (what an attacker on the domain sends).
_LIFTING = {float: math.inf, int: 10**9, bool: True}


@pytest.mark.parametrize(
    ("own", "extra"), [("controller", ()), ("plant", ("run",)), ("canopen", ())]
)
def test_no_parameter_can_change_at_run_time(make_node, own: str, extra: tuple) -> None:
    from rclpy.parameter import Parameter

    node = make_node(own)
    cfg = declare_sections(node, own, extra)
    events: list[object] = []
    node.add_post_set_parameters_callback(events.append)
    names = [*SCHEMA[own], *(f"{s}.{n}" for s in extra for n in SCHEMA[s])]
    assert all(node.describe_parameter(n).read_only for n in names)
    safety = [n for n in SCHEMA[own] if n.startswith("safety.")]
    assert "safety.voltage_limit" in safety
    for name in safety:
        value = cfg[own][name]
        (result,) = node.set_parameters([Parameter(name, value=_LIFTING[type(value)])])
        assert not result.successful and name in result.reason, name
        assert node.get_parameter(name).value == value
    atomic = node.set_parameters_atomically([Parameter("safety.voltage_limit", value=1.0)])
    assert not atomic.successful and "read-only" in atomic.reason
    assert not events, "a refused change ran the post-set callbacks"


def test_command_line_integer_for_a_double_is_the_number(make_node) -> None:
    node = make_node("controller", **{"safety.voltage_limit": 12, "safety.measurement_timeout": 1})
    cfg = declare_sections(node, "controller")["controller"]
    assert cfg["safety.voltage_limit"] == 12.0 and isinstance(cfg["safety.voltage_limit"], float)
    assert node.get_parameter("safety.measurement_timeout").value == 1.0


def test_command_line_value_out_of_range_names_the_key(make_node) -> None:
    node = make_node("controller", **{"safety.voltage_limit": -1.0})
    with pytest.raises(ConfigError, match=r"controller\.safety\.voltage_limit .*outside"):
        declare_sections(node, "controller")
