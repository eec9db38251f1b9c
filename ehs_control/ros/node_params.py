"""ROS parameters of a node, declared from the one schema (:mod:`ehs_control.core.params`).

A node named after a schema section (``plant``, ``controller``, ``trajectory``) declares every
parameter of that section, so ``--ros-args --params-file config/ehs.yaml -p noise.power:=1e-13``
works the ROS way and the offline engine reads the very same file. Values are validated with
:func:`ehs_control.core.params.validate_value`: an unknown key, a wrong type or an out-of-range
value stops the node at start with the key named. Sections the node needs but does not own
(the plant needs ``run.duration``) are declared with the section as prefix (``run.duration``)
and also read from the ``run:`` part of the parameter files given on the command line.

Every parameter is read-only once the node runs (``ParameterDescriptor.read_only``): rclpy
refuses ``ros2 param set`` with the reason ("Trying to set a read-only parameter: NAME.")
before anything is applied, so no parameter event is published. The safety limits and
watchdogs are the point: the parameter services answer anyone on the domain, and a limit that
could be lifted at run time is no limit (docs/safety-parameters.md). A change is a restart with
another parameter file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import (
    SCHEMA,
    Param,
    section_of_node_key,
    validate_value,
    yaml_load,
)

__all__ = ["declare_sections", "params_files_in", "usage_text"]

#: Parameters rclpy itself declares or understands on every node.
_RCLPY_OWN = ("use_sim_time", "start_type_description_service", "qos_overrides.")


def params_files_in(args: Sequence[str]) -> list[Path]:
    """The ``--params-file`` paths of a ``--ros-args`` command line, in order."""
    out: list[Path] = []
    in_ros = False
    it = iter(args)
    for a in it:
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file":
            out.append(Path(next(it, "")))
    return out


def _section_from_files(section: str, files: Sequence[Path]) -> dict[str, Any]:
    """Flat ``{name: raw value}`` of ``section`` (and ``/**``) in ROS 2 parameter files."""
    values: dict[str, Any] = {}
    for path in files:
        try:
            doc = yaml_load(path.read_text()) or {}
        except OSError as err:
            raise ConfigError(f"cannot read parameter file {path}: {err.strerror}") from err
        for node, body in doc.items() if isinstance(doc, dict) else ():
            owner = section_of_node_key(node)
            if owner not in (section, "**") or not isinstance(body, dict):
                continue
            stack = [("", body.get("ros__parameters") or {})]
            while stack:
                prefix, tree = stack.pop()
                for key, value in tree.items():
                    if isinstance(value, dict):
                        stack.append((f"{prefix}{key}.", value))
                    elif owner == section or f"{prefix}{key}" in SCHEMA[section]:
                        values[f"{prefix}{key}"] = value
    return values


#: rcl_interfaces' integer ranges are 64-bit; an unbounded side is the type's end.
_INT64_RANGE = (-(2**63), 2**63 - 1)


def _descriptor(spec: Param) -> Any:
    """rclpy's descriptor of ``spec``: typed, ranged where the schema has a range (so ``ros2
    param describe`` and rqt show it), and read-only (see the module docstring).

    rcl_interfaces ranges are closed: an open end of the schema's range (``(0, inf)``) is given
    as its closed hull and the schema's own check, which runs on every change, refuses the end.
    """
    from rcl_interfaces.msg import (
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        ParameterType,
    )

    unit = f" [{spec.unit}]" if spec.unit else ""
    types = {
        "bool": ParameterType.PARAMETER_BOOL,
        "int": ParameterType.PARAMETER_INTEGER,
        "float": ParameterType.PARAMETER_DOUBLE,
        "str": ParameterType.PARAMETER_STRING,
        "float_list": ParameterType.PARAMETER_DOUBLE_ARRAY,
    }
    out = ParameterDescriptor(
        name=spec.name,
        type=types[spec.kind],
        description=f"{spec.description}{unit}",
        additional_constraints="" if spec.kind == "bool" else spec.range_text(),
        read_only=True,
        dynamic_typing=False,
    )
    if spec.kind == "float":
        low = -math.inf if spec.low is None else float(spec.low)
        high = math.inf if spec.high is None else float(spec.high)
        out.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    elif spec.kind == "int":
        low = _INT64_RANGE[0] if spec.low is None else math.ceil(spec.low)
        high = _INT64_RANGE[1] if spec.high is None else math.floor(spec.high)
        out.integer_range = [IntegerRange(from_value=low, to_value=high, step=0)]
    return out


def _as_declared(section: str, name: str, spec: Param, value: Any) -> Any:
    """``value`` validated by the schema and given the declared type, as a command line means
    it: ``-p voltage_limit:=12`` is the number 12.0, ``-p inject.kind:=nan`` the word ``nan``."""
    if spec.kind == "str" and isinstance(value, float) and math.isnan(value):
        value = "nan"  # rcl reads the word as a double
    if spec.kind == "float_list" and isinstance(value, (list, tuple)):
        value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return validate_value(section, name, value)


def declare_sections(
    node: Any,
    own: str,
    extra: Sequence[str] = (),
    args: Sequence[str] = (),
) -> dict[str, dict[str, Any]]:
    """Declare the parameters of section ``own`` (plain names) and of ``extra`` sections
    (prefixed names); return ``{section: {name: validated value}}``.

    Raises :class:`ConfigError` naming the first unknown, mistyped or out-of-range key. Every
    parameter is typed and read-only while the node runs (changing one means restarting it).
    """
    from rclpy.parameter import Parameter

    overrides = getattr(node, "_parameter_overrides", {})
    known = set(SCHEMA[own]) | {f"{s}.{n}" for s in extra for n in SCHEMA[s]}
    for key in overrides:
        if key not in known and not key.startswith(_RCLPY_OWN):
            raise ConfigError(f"unknown parameter {own}.{key} for node '{node.get_name()}'")
    out: dict[str, dict[str, Any]] = {own: {}}
    from_files = {s: _section_from_files(s, params_files_in(args)) for s in extra}
    for section, prefix in [(own, ""), *((s, f"{s}.") for s in extra)]:
        out.setdefault(section, {})
        for name, spec in SCHEMA[section].items():
            ros_name = prefix + name
            default = from_files.get(section, {}).get(name, spec.default)
            value = _as_declared(section, name, spec, default)
            if ros_name in overrides:  # checked here, so the schema's message names the key
                value = _as_declared(section, name, spec, overrides[ros_name].value)
                overrides[ros_name] = Parameter(ros_name, value=value)
            param = node.declare_parameter(ros_name, value, _descriptor(spec))
            out[section][name] = _as_declared(section, name, spec, param.value)
    return out


def usage_text(summary: str, own: str, extra: Sequence[str] = ()) -> str:
    """``--help`` text of a node: what it does and every parameter with default and range."""
    lines = [summary.strip(), "", "Parameters (--ros-args -p name:=value, or --params-file F):"]
    for section, prefix in [(own, ""), *((s, f"{s}.") for s in extra)]:
        for name, spec in SCHEMA[section].items():
            unit = f" [{spec.unit}]" if spec.unit else ""
            rng = "" if spec.kind == "bool" else f" {spec.range_text()}"
            lines.append(f"  {prefix + name} (default {spec.default!r}){unit}{rng}")
            lines.append(f"      {spec.description}")
    return "\n".join(lines)
