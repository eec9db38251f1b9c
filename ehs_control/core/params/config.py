"""A validated configuration (:class:`Config`) and how one is built: the schema's defaults, then
ROS 2 parameter files, then ``section.key=value`` overrides."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ehs_control.core.errors import ConfigError
from ehs_control.core.params.loader import yaml_load, yaml_problem
from ehs_control.core.params.registry import SCHEMA
from ehs_control.core.params.ros_yaml import read_param_file, to_ros_yaml
from ehs_control.core.params.validate import validate_value

__all__ = ["Config", "defaults", "load_config", "parse_override"]


class Config:
    """A validated, complete set of parameters: ``cfg['controller']['bsmc.k']``.

    Build one with :func:`load_config`; it is never half-valid.
    """

    def __init__(self, values: Mapping[str, Mapping[str, Any]]) -> None:
        self._values = {s: dict(v) for s, v in values.items()}

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self._values[section]

    def get(self, dotted: str) -> Any:
        """Value of ``section.name``."""
        section, _, name = dotted.partition(".")
        return self._values[section][name]

    def replace(self, overrides: Iterable[str] | Mapping[str, Any]) -> Config:
        """A new Config with ``section.key=value`` strings or a ``{dotted: value}`` map applied."""
        values = {s: dict(v) for s, v in self._values.items()}
        items = (
            overrides.items() if isinstance(overrides, Mapping) else map(parse_override, overrides)
        )
        for dotted, value in items:
            section, _, name = dotted.partition(".")
            values.setdefault(section, {})
            values[section][name] = validate_value(section, name, value)
        return Config(values)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """Copy of all values, flat per section."""
        return {s: dict(v) for s, v in self._values.items()}

    def to_ros_yaml(self, comments: bool = True, namespace: str = "/") -> str:
        """The values as a ROS 2 parameter file (:func:`.ros_yaml.to_ros_yaml`): each key
        commented with unit, range and meaning, the sections keyed under ``namespace``."""
        return to_ros_yaml(self._values, comments, namespace)


def defaults() -> Config:
    """The schema's defaults (equal to ``config/ehs.yaml``)."""
    return Config({s: {n: p.default for n, p in ps.items()} for s, ps in SCHEMA.items()})


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``section.key=value``; the value is read as YAML (``1e-3``, ``true``, ``[1, 2]``)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    dotted, _, raw = text.partition("=")
    dotted = dotted.strip()
    if dotted.endswith(":"):  # tolerate the ROS ``key:=value`` spelling
        dotted = dotted[:-1]
    if "." not in dotted:
        raise ConfigError(
            f"override {text!r}: the key must start with a section "
            f"({', '.join(SCHEMA)}), e.g. controller.bsmc.k=200"
        )
    try:
        value = yaml_load(raw) if raw.strip() else ""
    except yaml.YAMLError as err:
        msg = f"override {text!r}: cannot read the value as YAML: {yaml_problem(err)}"
        raise ConfigError(msg) from err
    return dotted, value


def load_config(
    paths: Sequence[str | Path] = (),
    overrides: Iterable[str] = (),
    base: Config | None = None,
) -> Config:
    """Defaults (or ``base``), then each parameter file in order, then ``section.key=value``
    overrides.

    Raises :class:`ConfigError` naming the first offending key; nothing is half-applied.
    """
    values = (base or defaults()).as_dict()
    for path in paths:
        for section, flat in read_param_file(path).items():
            for name, raw in flat.items():
                try:
                    values[section][name] = validate_value(section, name, raw)
                except ConfigError as err:
                    raise ConfigError(f"{path}: {err}") from None
    return Config(values).replace(list(overrides))
