"""The conformance suite fails a driver that ignores its safety gate (the suite can fail)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

# the inner suite's reaction bounds are on the system clock: which of its tests fail is
# asserted exactly, so a loaded machine must not add one
pytestmark = pytest.mark.realtime

RECKLESS = """
import sys
from ehs_control.core.safety import DriverSafety
from ehs_sim.nodes.plant import main

# a driver that applies whatever command came last: armed or not, stale or not, e-stop or not
DriverSafety.output = lambda self, now_ns, check_age=True: self.u
sys.exit(main())
"""

SUITE = """
import sys
import pytest
from ehs_control.driver.conformance import *  # noqa

@pytest.fixture
def driver_command():
    return [sys.executable, {script!r}, "--ros-args", "-p", "ros.clock_mode:=wall",
            "-p", "run.duration:=600.0"]
"""


def _run_suite_against(
    tmp_path: Path, name: str, driver: str, selection: str
) -> tuple[str, set[str]]:
    """The conformance suite's ``selection`` against the ``driver`` script: it must fail;
    returns (pytest's output, the names of the failed tests)."""
    script = tmp_path / f"{name}_driver.py"
    script.write_text(driver)
    (tmp_path / f"test_{name}.py").write_text(SUITE.format(script=str(script)))
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path),
         "-k", selection],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    out = done.stdout
    assert done.returncode == 1, out[-3000:]
    failed = {
        line.split("::")[1].split()[0] for line in out.splitlines() if line.startswith("FAILED")
    }
    return out, failed


def test_a_driver_without_its_safety_gate_fails(tmp_path: Path) -> None:
    out, failed = _run_suite_against(
        tmp_path, "reckless", RECKLESS, "disarmed or watchdog or e_stop_stops or angle_contract"
    )
    assert failed == {
        "test_starts_disarmed_and_moves_nothing",
        "test_watchdog_zeroes_a_stale_command",
        "test_e_stop_stops_at_once_and_blocks_arming",
    }, out[-3000:]
    assert "1 passed" in out  # the angle contract still holds: only the gate is broken


TRUSTING = """
import sys
from ehs_control.ros import auth

def take(self, data):
    # a driver that reads the code but never checks it (nor the sequence numbers)
    s = self.codec.decode(data)
    return s.stamp_ns, s.value, s.token

auth.StreamReceiver.take = take
from ehs_sim.nodes.plant import main
sys.exit(main())
"""


def test_a_driver_that_does_not_check_the_codes_fails(tmp_path: Path) -> None:
    """Token-copying, wrongly keyed, unsigned and replayed command streams are the suite's
    impostors: a driver that follows them fails it."""
    out, failed = _run_suite_against(
        tmp_path, "trusting", TRUSTING, "commands_must or unauthenticated"
    )
    assert failed == {
        "test_commands_must_answer_the_drivers_own_samples",
        "test_unauthenticated_commands_are_counted_and_raise_a_diagnostic",
    }, out[-3000:]
    assert "a forged command reached the pump" in out or "kept it armed" in out, out[-3000:]
