"""A third party's driver section on a real rclpy node: ``--params-file`` sets it, an unknown
key or a value out of range is refused naming it, exactly as for the canopen402 driver's."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

#: A node named after the section declares it from a parameter file, as a driver shell does.
NODE = """
import sys

import rclpy

from ehs_control.core.errors import ConfigError
from ehs_control.ros.node_params import declare_sections

section, path = sys.argv[1], sys.argv[2]
args = ["node", "--ros-args", "--params-file", path]
context = rclpy.Context()
rclpy.init(args=args, context=context)
node = rclpy.create_node(
    section, context=context, start_parameter_services=False, enable_rosout=False
)
try:
    cfg = declare_sections(node, section, args=args)[section]
except ConfigError as err:
    print(err, file=sys.stderr)
    sys.exit(2)
print(cfg["safety.voltage_limit"], node.get_parameter("safety.voltage_limit").value)
print(node.describe_parameter("safety.voltage_limit").additional_constraints)
"""


def _declare(env: dict, section: str, body: str, tmp_path: Path) -> subprocess.CompletedProcess:
    path = tmp_path / f"{section}.yaml"
    path.write_text(f"/{section}:\n  ros__parameters:\n{body}")
    return subprocess.run(
        [sys.executable, "-c", NODE, section, str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


@pytest.fixture
def env(ros_env: dict[str, str], acme_pump: Path) -> dict[str, str]:
    out = dict(ros_env)
    out["PYTHONPATH"] = os.pathsep.join(filter(None, [str(acme_pump), out.get("PYTHONPATH")]))
    return out


@pytest.mark.parametrize("section", ["acme", "canopen"])
def test_a_parameter_file_sets_the_section(env: dict, section: str, tmp_path: Path) -> None:
    out = _declare(env, section, "    safety:\n      voltage_limit: 48.0\n", tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["48.0 48.0", "(0, inf)"]


@pytest.mark.parametrize("section", ["acme", "canopen"])
@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("    bogus: 1\n", "unknown parameter {s}.bogus"),
        ("    safety:\n      voltage_limit: -1.0\n", "{s}.safety.voltage_limit = -1 is outside"),
    ],
)
def test_a_bad_key_or_value_is_refused_naming_it(
    env: dict, section: str, body: str, message: str, tmp_path: Path
) -> None:
    out = _declare(env, section, body, tmp_path)
    assert out.returncode == 2, out.stderr
    assert message.format(s=section) in out.stderr
    assert "Traceback" not in out.stderr
