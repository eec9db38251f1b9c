"""Parameter schema: loading, overrides and the errors a user sees."""

from pathlib import Path

import pytest
import yaml

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import SCHEMA, defaults, load_config, parse_override

ROOT = Path(__file__).resolve().parents[2]


def test_default_file_equals_schema_defaults() -> None:
    assert load_config([ROOT / "config" / "ehs.yaml"]).as_dict() == defaults().as_dict()


def test_default_file_is_the_generated_one() -> None:
    text = (ROOT / "config" / "ehs.yaml").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#")) + "\n"
    assert body == defaults().to_ros_yaml()


def test_paper_gains_are_the_defaults() -> None:
    c = defaults()["controller"]
    assert (c["bsmc.k"], c["bsmc.eta"], c["bsmc.lambda"], c["eso.alpha"]) == (300, 1500, 2, 800)
    assert (c["pid.kp"], c["pid.ki"], c["pid.kd"]) == (1000, 1000, 0.01)
    assert (c["do.omega"], c["rbf.gamma"], c["rbf.zeta"], c["rbf.sigma"]) == (50, 1.25e4, 0.1, 2)


def test_overrides_read_yaml_values_including_bare_exponents() -> None:
    cfg = load_config(
        [],
        [
            "plant.noise.power=1e-13",
            "controller.saturation.enabled=true",
            "trajectory.multisine.periods=[2, 1]",
        ],
    )
    assert cfg.get("plant.noise.power") == pytest.approx(1e-13)
    assert cfg.get("controller.saturation.enabled") is True
    assert cfg.get("trajectory.multisine.periods") == [2.0, 1.0]


def test_ros_style_override_spelling_is_accepted() -> None:
    assert parse_override("controller.bsmc.k:=200") == ("controller.bsmc.k", 200)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("controller.bsmc.kk=1", r"unknown parameter 'controller\.bsmc\.kk'"),
        (
            "controller.bsmc.k=-5",
            r"controller\.bsmc\.k = -5 is outside the allowed range \[0, inf\)",
        ),
        ("controller.law=lqr", r"controller\.law must be one of 'ofnbsmc'"),
        ("controller.eso.alpha=fast", r"controller\.eso\.alpha must be a number"),
        ("plant.integrator.substeps=2.5", r"plant\.integrator\.substeps must be an integer"),
        ("plant.noise.enabled=1", r"plant\.noise\.enabled must be a bool"),
        ("pump.beta=1", r"unknown section 'pump'"),
        ("controller.eso.alpha=.nan", r"controller\.eso\.alpha must be finite"),
        ("beta=1", r"must start with a section"),
    ],
)
def test_invalid_overrides_name_the_key(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config([], [override])


def test_invalid_file_names_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("controller:\n  ros__parameters:\n    bsmc: {k: 300, etta: 3}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: unknown parameter 'controller\.bsmc\.etta'"):
        load_config([path])


def test_a_key_given_twice_is_refused_with_its_lines(tmp_path: Path) -> None:
    path = tmp_path / "twice.yaml"
    path.write_text(
        "plant:\n  ros__parameters:\n    ros:\n      clock_every: 10\n"
        "    period: 1.0e-4\n    ros:\n      clock_every: 7\n"
    )
    with pytest.raises(ConfigError, match=r"twice\.yaml: .*line 6.*'ros' given twice.*line 3"):
        load_config([path])


def _mappings(node: yaml.Node):  # noqa: ANN202 - a generator of yaml nodes
    if isinstance(node, yaml.MappingNode):
        yield node
        for key, value in node.value:
            yield from _mappings(key)
            yield from _mappings(value)
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            yield from _mappings(item)


def test_generated_files_have_each_key_once() -> None:
    """Read with PyYAML's composer (not the project's loader): rcl merges repeated blocks and
    PyYAML keeps the last, so a repeated key would make a node and ``ehs`` disagree."""
    text = defaults().to_ros_yaml()
    for mapping in _mappings(yaml.compose(text)):
        keys = [key.value for key, _ in mapping.value]
        assert len(keys) == len(set(keys)), sorted(k for k in keys if keys.count(k) > 1)


def test_wildcard_section_applies_to_every_owner(tmp_path: Path) -> None:
    path = tmp_path / "w.yaml"
    path.write_text("/**:\n  ros__parameters:\n    period: 2.0e-4\n")
    cfg = load_config([path])
    assert cfg.get("plant.period") == cfg.get("controller.period") == 2e-4


def test_every_parameter_has_a_description_and_a_valid_default() -> None:
    for section, params in SCHEMA.items():
        for name, spec in params.items():
            assert spec.description, f"{section}.{name}"
    defaults()  # validated on construction through load_config
    load_config([], [])


def test_a_namespaced_parameter_file_reads_the_same(tmp_path: Path) -> None:
    """rcl gives a node in /ehs1 only entries keyed /ehs1/<node> (or /**/<node>); the
    project's reader maps them back to the sections."""
    cfg = load_config([], ["controller.law=pid", "plant.noise.power=2e-13"])
    path = tmp_path / "ns.yaml"
    path.write_text(cfg.to_ros_yaml(namespace="ehs1"))
    assert "/ehs1/plant:\n" in path.read_text() and "\nplant:" not in path.read_text()
    assert load_config([path]).as_dict() == cfg.as_dict()
    path.write_text("/**/controller:\n  ros__parameters:\n    law: eso-bsmc\n")
    assert load_config([path])["controller"]["law"] == "eso-bsmc"


def test_merge_keys_stay_allowed_and_flow_duplicates_are_refused() -> None:
    from ehs_control.core.params import yaml_load

    assert yaml_load("b: &b {x: 1, y: 2}\nd:\n  <<: *b\n  y: 3\n")["d"] == {"x": 1, "y": 3}
    with pytest.raises(yaml.YAMLError, match="given twice"):
        yaml_load("{a: 1, a: 2}")
