"""The fault suite's verdicts on records made up for the purpose (no stack run): a wall-clock
NaN case that got no reaction is inconclusive only when the controller took none of the bad
samples and nothing unsafe reached the pump."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_control.ros.record import FlightRecord
from ehs_sim.tools import faults

PLANT_FIELDS = ("tick", "stamp_ns", "wall_ns", "y_meas", "u_received", "u", "state")
K0, N = 10_000, 20_001  # the case injects 50 NaN samples at 1.0 s


def _case() -> faults.FaultCase:
    return next(c for c in faults.CASES if c.name == "angle NaN for 50 ticks" and c.mode == "wall")


def _run(tmp_path: Path, invalid_samples: int, u_applied_nan: bool = False) -> faults.FaultRun:
    case = _case()
    cfg = load_config([], list(case.settings))
    plant = FlightRecord(PLANT_FIELDS)
    for k in range(N):
        y = np.nan if K0 <= k < K0 + 50 else 0.1  # published, never answered by a fault
        u = np.nan if u_applied_nan and k == 5 else 1.0
        plant.next_row()[:] = (k, k * 100_000, k * 100_000, y, 1.0, u, faults.ARMED)
    plant.save(tmp_path / "plant.npz", {"counters": {"catch_up_steps": 0}})
    counters = {"invalid_samples": invalid_samples, "missed_deadlines": 7482}
    FlightRecord(("tick",)).save(tmp_path / "controller.npz", {"counters": counters})
    run = faults.FaultRun(case, tmp_path, {})
    run.cfg = cfg
    return run


@pytest.mark.parametrize(
    ("invalid", "unsafe", "inconclusive"), [(0, False, True), (20, False, False), (0, True, False)]
)
def test_no_reaction_is_inconclusive_only_when_no_bad_sample_was_taken(
    tmp_path: Path, invalid: int, unsafe: bool, inconclusive: bool
) -> None:
    outcome = _case().check(_run(tmp_path, invalid, unsafe))
    assert not outcome.passed and outcome.reaction == "no reaction"
    assert outcome.inconclusive is inconclusive
    if inconclusive:
        assert "took none of the bad samples (it missed 7482 periods" in outcome.detail


def _silence_run(tmp_path: Path, fault: str) -> faults.FaultRun:
    """The wall-clock "angle stream silent" case's records: the plant goes silent at 1.0 s
    and the commands it receives are 0 V from 50 ms later to the end; the controller's
    record says which fault (if any) it latched."""
    case = next(c for c in faults.CASES if c.check is faults.check_silence)
    cfg = load_config([], list(case.settings))
    plant = FlightRecord(PLANT_FIELDS)
    zero_from = K0 + 500  # 50 ms after the silence began, within the 30 ms + timeout bound
    for k in range(N):
        u = 0.0 if k >= zero_from else 1.0
        y = np.nan if K0 <= k < K0 + 5000 else 0.1
        plant.next_row()[:] = (k, k * 100_000, k * 100_000, y, u, u, faults.ARMED)
    plant.save(tmp_path / "plant.npz", {"counters": {"catch_up_steps": 0}})
    counters = {"fault": fault, "invalid_samples": 0, "missed_deadlines": 0}
    FlightRecord(("tick",)).save(tmp_path / "controller.npz", {"counters": counters})
    run = faults.FaultRun(case, tmp_path, {})
    run.cfg = cfg
    return run


@pytest.mark.parametrize(
    ("fault", "passed"),
    [("measurement_stale", True), ("", False), ("reference_stale", False)],
)
def test_the_stale_angle_case_needs_its_own_fault(tmp_path: Path, fault: str, passed: bool) -> None:
    """0 V at the right time is not enough: a broken stale-angle watchdog whose 0 V came from
    elsewhere (another watchdog, or none latched) fails the case."""
    outcome = faults.check_silence(_silence_run(tmp_path, fault))
    assert outcome.passed is passed, outcome.detail
    if not passed:
        assert "not the expected 'measurement_stale' fault" in outcome.detail


def test_a_fault_the_log_shows_counts_after_a_reset(tmp_path: Path) -> None:
    """The controller's log keeps its first fault after ~/reset cleared the counters."""
    run = _silence_run(tmp_path, "")
    (tmp_path / "logs").mkdir()
    line = "[ERROR] [1.0] [controller]: FAULT measurement_stale at tick 12500: newest angle"
    (tmp_path / "logs" / "controller.log").write_text(line + "\n")
    assert faults.check_silence(run).passed


def _row(passed: bool, inconclusive: bool = False) -> dict:
    return {"fault": "f", "mode": "wall", "expected": "e", "measured": "m", "detail": "d",
            "passed": passed,
            "inconclusive": inconclusive}  # fmt: skip


def test_the_suite_fails_when_it_cannot_judge() -> None:
    limit = faults.MAX_INCONCLUSIVE
    ok, problems = faults.suite_verdict([_row(True), *[_row(False, True)] * limit])
    assert ok and len(problems) == limit  # each inconclusive case is reported
    ok, problems = faults.suite_verdict([_row(True), *[_row(False, True)] * (limit + 1)])
    assert not ok and "more than the" in problems[-1]
    ok, _ = faults.suite_verdict([_row(True), _row(False)])
    assert not ok
    assert "suite: FAIL" in faults.table([_row(False, True)] * (limit + 1))
