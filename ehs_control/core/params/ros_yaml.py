"""ROS 2 parameter files: writing a configuration as one (commented), reading one back, and the
``{section: {key: value}}`` text nodes publish their settings in.

Parameter files use the ROS 2 layout: ``<node name>: {ros__parameters: {...}}`` with nested
mappings flattened to dotted names, so ``plant: {ros__parameters: {noise: {power: 1e-13}}}`` sets
``plant.noise.power``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from ehs_control.core.errors import ConfigError
from ehs_control.core.params.loader import yaml_load, yaml_problem
from ehs_control.core.params.registry import SCHEMA
from ehs_control.core.params.validate import validate_value

__all__ = [
    "read_param_file",
    "section_of_node_key",
    "sections_from_text",
    "sections_to_text",
    "to_ros_yaml",
]


def to_ros_yaml(
    sections: Mapping[str, Mapping[str, Any]], comments: bool = True, namespace: str = "/"
) -> str:
    """``sections`` as a ROS 2 parameter file, each key commented with unit, range and meaning.

    ``namespace``: the nodes' namespace (``/ehs1``); rcl gives a namespaced node only the
    entries keyed by its full name (``/ehs1/plant``), so the sections are keyed so."""
    lines: list[str] = []
    prefix = "" if namespace.strip("/") == "" else "/" + namespace.strip("/") + "/"
    for section, values in sections.items():
        lines += [f"{prefix}{section}:", "  ros__parameters:"]
        # one block per group, in the order a group first appears: keys of one group that
        # are not adjacent in the schema would otherwise open the same block twice
        tree: dict[str, Any] = {}
        for name in values:
            *parents, leaf = name.split(".")
            node = tree
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = name

        _emit_block(lines, tree, values, section, comments)
    return "\n".join(lines) + "\n"


def _emit_block(
    lines: list[str],
    tree: dict[str, Any],
    values: Mapping[str, Any],
    section: str,
    comments: bool,
    depth: int = 0,
) -> None:
    """Append the YAML lines of ``tree`` (group -> subtree, leaf -> its flat name)."""
    pad = "    " + "  " * depth
    for key, child in tree.items():
        if isinstance(child, dict):
            lines.append(f"{pad}{key}:")
            _emit_block(lines, child, values, section, comments, depth + 1)
            continue
        text = f"{pad}{key}: {_yaml_scalar(values[child])}"
        spec = SCHEMA.get(section, {}).get(child)
        if comments and spec is not None:
            unit = f" [{spec.unit}]" if spec.unit else ""
            rng = "" if spec.kind == "bool" else f" {spec.range_text()}"
            text = f"{text:<44} # {spec.description}{unit}{rng}"
        lines.append(text)


_READ_AS_OTHER = re.compile(
    r"^(?:[-+]?\.?(?:nan|inf|infinity)|true|false|yes|no|on|off|y|n|null|~|"
    r"[-+]?(?:\d[\d_]*\.?\d*|\.\d+)(?:e[-+]?\d+)?)$",
    re.IGNORECASE,
)


def _yaml_scalar(value: Any) -> str:
    """A YAML literal that every YAML 1.1 reader (PyYAML, rcl) parses back to the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        text = repr(value)
        if "e" in text and "." not in text.split("e")[0]:
            mantissa, exp = text.split("e")
            text = f"{mantissa}.0e{exp}"
        return text
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    if isinstance(value, str):
        if _READ_AS_OTHER.match(value):  # rcl's YAML reads `nan`, `yes`, `1e3` as non-strings
            return "'" + value.replace("'", "''") + "'"
        return yaml.safe_dump(value, default_style=None).splitlines()[0].removesuffix(" ...")
    return str(value)


def sections_to_text(sections: Mapping[str, Mapping[str, Any]]) -> str:
    """YAML ``{section: {dotted key: value}}``: how nodes publish (and logs keep) their settings."""
    return yaml.safe_dump({s: dict(v) for s, v in sections.items()}, sort_keys=False)


def sections_from_text(text: str) -> dict[str, dict[str, Any]]:
    """Parse and validate :func:`sections_to_text` output; ``ConfigError`` names the bad key."""
    try:
        doc = yaml_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"parameter text is not YAML: {yaml_problem(err)}") from err
    if not isinstance(doc, Mapping):
        raise ConfigError("parameter text must map section names to {key: value}")
    out: dict[str, dict[str, Any]] = {}
    for section, values in doc.items():
        if section not in SCHEMA or not isinstance(values, Mapping):
            raise ConfigError(f"unknown section {section!r} (known: {', '.join(SCHEMA)})")
        out[section] = {str(k): validate_value(section, str(k), v) for k, v in values.items()}
    return out


def section_of_node_key(key: Any) -> str:
    """The schema section a node key of a ROS 2 parameter file names: ``plant``, ``/plant``,
    ``/ehs1/plant`` and ``/**/plant`` -> ``plant``; ``/**`` (or ``/ehs1/**``) -> ``**``."""
    return str(key).rstrip("/").rsplit("/", 1)[-1]


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _read_yaml_file(path: Path) -> Any:
    """The parsed YAML document of ``path``; :class:`ConfigError` says why it cannot be read."""
    try:
        return yaml_load(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read parameter file {path}: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not a text (UTF-8) parameter file: {err.reason}") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {yaml_problem(err)}") from err


def read_param_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read one ROS 2 parameter file into ``{section: {dotted name: raw value}}``.

    Node names may carry a leading ``/`` and a namespace (``/ehs1/plant``, ``/**/plant``: a
    file for a namespaced stack reads the same); the ``/**`` wildcard applies to every section
    that declares the key. Unknown sections and keys are errors naming the file and the key.
    """
    path = Path(path)
    doc = _read_yaml_file(path)
    if doc is None:
        return {}
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{path}: top level must map node names to {{ros__parameters: ...}}")
    out: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        name = section_of_node_key(node)
        if name != "**" and name not in SCHEMA:
            raise ConfigError(f"{path}: unknown section {node!r} (known: {', '.join(SCHEMA)})")
        flat = _node_parameters(path, node, body)
        if name == "**":
            for key, value in flat.items():
                owners = [s for s in SCHEMA if key in SCHEMA[s]]
                if not owners:
                    raise ConfigError(f"{path}: unknown parameter '/**.{key}'")
                for s in owners:
                    out.setdefault(s, {})[key] = value
            continue
        out.setdefault(name, {}).update(flat)
    return out


def _node_parameters(path: Path, node: Any, body: Any) -> dict[str, Any]:
    """The flattened ``ros__parameters`` of one node entry of a parameter file."""
    if not isinstance(body, Mapping) or set(body) - {"ros__parameters"}:
        raise ConfigError(
            f"{path}: {node!r} must map to {{ros__parameters: {{key: value}}}}, got {body!r:.80}"
        )
    params = body.get("ros__parameters") or {}
    if not isinstance(params, Mapping):
        raise ConfigError(
            f"{path}: {node}.ros__parameters must map parameter names to values, got {params!r:.80}"
        )
    try:
        return _flatten(params)
    except RecursionError:
        raise ConfigError(f"{path}: {node}: nested too deeply (a recursive YAML alias?)") from None
