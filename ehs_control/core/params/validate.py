"""Validation of one value against its declaration: type, range, finiteness."""

from __future__ import annotations

import math
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.params.registry import SCHEMA
from ehs_control.core.params.schema import Param

__all__ = ["validate_value"]

#: ROS 2 integer parameters are 64-bit.
_INT64 = (-(2**63), 2**63 - 1)
_INF_HINT = " (a number beyond 1.8e308 reads as inf)"


def _as_float(value: int | float) -> float:
    """``float(value)``; an integer beyond the float range becomes +-inf (not OverflowError)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _in_range(spec: Param, x: float) -> bool:
    if spec.low is not None and (x < spec.low or (spec.low_open and x == spec.low)):
        return False
    return not (spec.high is not None and (x > spec.high or (spec.high_open and x == spec.high)))


def _declaration(section: str, name: str) -> Param:
    """The declared ``section.name``; :class:`ConfigError` names an unknown one."""
    try:
        return SCHEMA[section][name]
    except KeyError:
        known = SCHEMA.get(section)
        if known is None:
            raise ConfigError(f"unknown section {section!r} (known: {', '.join(SCHEMA)})") from None
        close = [k for k in known if k.split(".")[-1] == name.split(".")[-1]]
        hint = f"; did you mean {section}.{close[0]}?" if close else ""
        key = f"{section}.{name}"
        raise ConfigError(f"unknown parameter {key!r}{hint}") from None


def _number(key: str, spec: Param, value: Any) -> Any:
    """An ``int`` or ``float`` parameter's value, checked."""
    allowed = spec.range_text()
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer in {allowed}, got {value!r}")
        if not _INT64[0] <= value <= _INT64[1]:
            raise ConfigError(f"{key} = {value!r} does not fit a 64-bit integer")
        if not _in_range(spec, value):
            raise ConfigError(f"{key} = {value!r} is outside the allowed range {allowed}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key} must be a number in {allowed} [{spec.unit}], got {value!r}")
    x = _as_float(value)
    if not math.isfinite(x) and not (spec.allow_inf and x == math.inf):
        hint = _INF_HINT if math.isinf(x) else ""
        raise ConfigError(f"{key} must be finite, in {allowed}, got {x!r}{hint}")
    if not _in_range(spec, x):
        raise ConfigError(f"{key} = {x:g} is outside the allowed range {allowed} [{spec.unit}]")
    return x


def _float_list(key: str, spec: Param, value: Any) -> list[float]:
    """A ``float_list`` parameter's value: non-empty, every item finite and in range."""
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(f"{key} must be a non-empty list of numbers, got {value!r}")
    out = []
    for i, item in enumerate(value):
        x = math.nan if isinstance(item, bool) or not isinstance(item, (int, float)) else item
        x = _as_float(x)
        if not math.isfinite(x):
            raise ConfigError(f"{key}[{i}] must be a finite number, got {item!r}")
        if not _in_range(spec, x):
            raise ConfigError(
                f"{key}[{i}] = {x:g} is outside the allowed range {spec.range_text()}"
            )
        out.append(x)
    return out


def validate_value(section: str, name: str, value: Any) -> Any:
    """Return ``value`` coerced to the declared type, or raise :class:`ConfigError`.

    Integers are accepted for float parameters; everything else must match the declared type.
    Numbers must be finite, except ``+inf`` where the parameter declares ``allow_inf`` (a limit
    at ``.inf`` is off, a scenario switch at ``.inf`` never happens); integers must fit 64 bits.
    """
    key = f"{section}.{name}"
    spec = _declaration(section, name)
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be a bool (true/false), got {value!r}")
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise ConfigError(f"{key} must be {spec.range_text()}, got {value!r}")
        return value
    if spec.kind in ("int", "float"):
        return _number(key, spec, value)
    return _float_list(key, spec, value)
