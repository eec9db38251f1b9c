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
