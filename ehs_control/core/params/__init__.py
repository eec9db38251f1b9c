"""Declarative parameter schema, ROS 2 parameter-file loading and validation.

Every tunable number of the stack is declared exactly once, beside the code that reads it, with
its type, default, unit, allowed range and a one-line description (the ros2_control
``generate_parameter_library`` idea, in Python). The same schema serves three readers:

- the offline engine, which loads ``config/*.yaml`` files and ``--set section.key=value`` overrides;
- the ROS nodes, which declare their parameters from it (descriptors carry the ranges) and validate
  every runtime change with :func:`validate_value`;
- ``config/ehs.yaml``, which is the schema's defaults written out (a test keeps them in sync).

This package is the machinery, in one module each: the declaration type (:mod:`.schema`), the
section registry (:mod:`.registry`), the YAML reader (:mod:`.loader`), validation
(:mod:`.validate`), ROS 2 parameter files (:mod:`.ros_yaml`) and :class:`Config`
(:mod:`.config`). The sections themselves are declared by their owners and registered with
:func:`register_section`; docs/parameters.md lists where each one lives and the rule that makes
the schema complete whatever a process imported first.

The names below stay importable from here; the owners' constants (``LAW_NAMES``,
``TRAJECTORY_KINDS``, ``DRIVER_SAFETY``, ...) are looked up in their modules on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

# re-exported (``X as X``, and no ``__all__``: the API reference documents each name once, in
# the module that defines it)
from ehs_control.core.params.config import Config as Config
from ehs_control.core.params.config import defaults as defaults
from ehs_control.core.params.config import load_config as load_config
from ehs_control.core.params.config import parse_override as parse_override
from ehs_control.core.params.loader import yaml_load as yaml_load
from ehs_control.core.params.registry import DRIVER_ORDER as DRIVER_ORDER
from ehs_control.core.params.registry import PARAMETER_GROUP as PARAMETER_GROUP
from ehs_control.core.params.registry import SCHEMA as SCHEMA
from ehs_control.core.params.registry import register_section as register_section
from ehs_control.core.params.ros_yaml import read_param_file as read_param_file
from ehs_control.core.params.ros_yaml import section_of_node_key as section_of_node_key
from ehs_control.core.params.ros_yaml import sections_from_text as sections_from_text
from ehs_control.core.params.ros_yaml import sections_to_text as sections_to_text
from ehs_control.core.params.schema import CLOCK_MODES as CLOCK_MODES
from ehs_control.core.params.schema import Param as Param
from ehs_control.core.params.schema import ros_params as ros_params
from ehs_control.core.params.schema import wait_for_recorders as wait_for_recorders
from ehs_control.core.params.validate import validate_value as validate_value

#: Constants declared by the sections' owners, re-exported here for the callers that know them
#: from this module (imported on first use: an owner imports this package to declare its Params).
_OWNED = {
    "LAW_NAMES": "ehs_control.core.law_params",
    "F2H_MODES": "ehs_control.core.law_params",
    "DISCRETISATIONS": "ehs_control.core.law_params",
    "TRAJECTORY_KINDS": "ehs_control.core.trajectory_params",
    "VOLTAGE_LIMIT_V": "ehs_control.core.safety_params",
    "SLEW_LIMIT_V_PER_S": "ehs_control.core.safety_params",
    "AUTH": "ehs_control.core.safety_params",
    "DRIVER_SAFETY": "ehs_control.core.safety_params",
    "CONTROLLER_SAFETY": "ehs_control.core.safety_params",
}


def __getattr__(name: str) -> Any:
    if name in _OWNED:
        return getattr(importlib.import_module(_OWNED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
