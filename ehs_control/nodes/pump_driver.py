"""Any pump driver plugin as a node on the topic contract (``ros2 run ehs_control pump_driver
--ros-args -p driver:=canopen402``).

The topic shell (:class:`ehs_control.driver.node.ActuatorDriverNode`) around the driver plugin
named by ``-p driver:=NAME`` (group ``ehs_control.drivers``: ``canopen402``, or a third
party's): the actuator side of the design card's three-process stack, for hardware the
controller reaches over DDS. The node is named after the plugin's parameter section (the
``canopen`` section: node ``canopen``, so that a parameter file's ``canopen:`` block is its
own, as ``plant:`` is the plant node's); ``-r __node:=NAME`` renames it.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from ehs_control.core.errors import ConfigError
from ehs_control.driver.interface import available_drivers, driver_class
from ehs_control.driver.node import ActuatorDriverNode
from ehs_control.ros.loop import run_node
from ehs_control.ros.node_params import usage_text

__all__ = ["main", "split_driver_arg"]

USAGE = (
    "ros2 run ehs_control pump_driver --ros-args -p driver:=NAME [-p key:=value ...]\n\n"
    "The pump driver plugin NAME on the topic contract (/ehs/angle out, /ehs/pump_voltage in,\n"
    "~/request: signed arm/reset/e-stop release, ~/disarm, /ehs/estop).\n"
    "Its parameters: pump_driver --help --ros-args -p driver:=NAME"
)


def split_driver_arg(args: Sequence[str]) -> tuple[str | None, list[str]]:
    """``-p driver:=NAME`` out of a command line: (NAME or None, the other arguments)."""
    rest: list[str] = []
    name = None
    i = 0
    while i < len(args):
        if (
            args[i] in ("-p", "--param")
            and i + 1 < len(args)
            and args[i + 1].startswith("driver:=")
        ):
            name = args[i + 1].split(":=", 1)[1]
            i += 2
            continue
        rest.append(args[i])
        i += 1
    return name, rest


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ehs_control pump_driver``."""
    name, args = split_driver_arg(list(sys.argv if argv is None else argv))
    installed = ", ".join(d for d in available_drivers() if d != "sim")
    if name is None or name == "sim":
        if "-h" in args or "--help" in args:
            print(f"{USAGE}\nInstalled plugins: {installed}.")
            return 0
        why = "the simulator has its own node: ros2 run ehs_sim plant" if name else "say which"
        print(f"pump_driver: error: {why}: -p driver:=NAME ({installed})", file=sys.stderr)
        return 2
    try:
        cls = driver_class(name)
    except ConfigError as err:
        print(f"pump_driver: error: {err}", file=sys.stderr)
        return 2
    usage = usage_text(USAGE, cls.section, extra=cls.extra_sections)
    return run_node(cls.section, lambda node: ActuatorDriverNode(node, cls, args), usage, args)


if __name__ == "__main__":
    sys.exit(main())
