"""The section registry: order, refusals, and a schema complete whatever was imported first."""

import subprocess
import sys
import textwrap

import pytest

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import Param
from ehs_control.core.params.registry import SectionRegistry

STACK = ["plant", "controller", "trajectory", "run", "recorder", "canopen"]


def _sections_after(first_import: str) -> list[str]:
    """The schema's sections in a fresh interpreter that imported ``first_import`` first."""
    code = textwrap.dedent(f"""
        {first_import}
        from ehs_control.core.params import SCHEMA
        print(" ".join(SCHEMA))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pytest.mark.parametrize(
    "first_import",
    [
        "",
        "import ehs_control.driver.canopen402",
        "import ehs_control.nodes.controller_params",
        "from ehs_control.core.law_params import LAW_NAMES",
        "from ehs_control.core.params import TRAJECTORY_KINDS",
        "import ehs_sim.core.plant_params",
    ],
)
def test_every_section_is_known_in_one_order_whatever_was_imported_first(
    first_import: str,
) -> None:
    """A controller process that never loads the canopen402 driver, nor the simulator, knows
    their sections (the entry-point group), listed by order, never by import."""
    assert _sections_after(first_import) == STACK


def test_sections_are_listed_by_order_then_name() -> None:
    reg = SectionRegistry(group="ehs_test.no_such_group")
    reg.register("zeta", [Param("a", 1.0, "")], order=100)
    reg.register("alpha", [Param("a", 1.0, "")], order=100)
    reg.register("first", [Param("a", 1.0, "")], order=10)
    assert list(reg) == ["first", "alpha", "zeta"]
    assert list(reg["first"]) == ["a"] and "zeta" in reg and "nope" not in reg


def test_a_section_registered_twice_or_with_a_repeated_key_is_refused() -> None:
    reg = SectionRegistry(group="ehs_test.no_such_group")
    reg.register("pump", [Param("a", 1.0, "")])
    with pytest.raises(ConfigError, match="'pump' exists already"):
        reg.register("pump", [Param("b", 1.0, "")])
    with pytest.raises(ConfigError, match="declares a twice"):
        reg.register("other", [Param("a", 1.0, ""), Param("a", 2.0, "")])
