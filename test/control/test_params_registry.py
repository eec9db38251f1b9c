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


#: Modules of a test distribution: each registers into ``holder.REG`` (the registry under test).
_MODULES = {
    "holder": "REG = None\n",
    "slow_section": (
        "import time\nimport holder\nfrom ehs_control.core.params import Param\n"
        "time.sleep(0.3)\nholder.REG.register('slow', [Param('a', 1.0, '')], order=5)\n"
    ),
    "silent_section": "x = 1\n",
    "broken_section": "raise RuntimeError('no bus here')\n",
}


@pytest.fixture
def distribution(tmp_path, monkeypatch: pytest.MonkeyPatch):
    """A bare .dist-info naming the modules above in the group ``ehs_test.sections_<n>``."""

    def make(group: str, entries: dict[str, str]):
        for name, text in _MODULES.items():
            (tmp_path / f"{name}.py").write_text(text)
        info = tmp_path / f"ehs_test_{group}-1.0.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(
            f"Metadata-Version: 2.1\nName: ehs-test-{group}\nVersion: 1.0\n"
        )
        lines = "".join(f"{k} = {v}\n" for k, v in entries.items())
        (info / "entry_points.txt").write_text(f"[ehs_test.{group}]\n{lines}")
        monkeypatch.syspath_prepend(str(tmp_path))
        import holder

        holder.REG = SectionRegistry(group=f"ehs_test.{group}")
        return holder.REG

    yield make
    for name in _MODULES:
        sys.modules.pop(name, None)


def test_threads_reading_the_schema_first_all_see_it_complete(distribution) -> None:
    """The first look-up imports the modules; a second thread meanwhile waits for them."""
    import threading

    reg = distribution("threads", {"slow": "slow_section"})
    seen: list[list[str]] = []
    threads = [threading.Thread(target=lambda: seen.append(list(reg))) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert seen == [["slow"]] * 4


def test_an_entry_point_that_registers_nothing_or_fails_is_named(distribution) -> None:
    reg = distribution("bad", {"silent": "silent_section"})
    with pytest.raises(ConfigError, match=r"silent_section .*did not register the section"):
        list(reg)
    reg = distribution("broken", {"broken": "broken_section"})
    with pytest.raises(ConfigError, match=r"'broken' \(broken_section\) cannot be loaded: no bus"):
        _ = "x" in reg
