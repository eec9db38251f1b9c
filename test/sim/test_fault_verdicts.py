"""The fault suite's verdicts on records made up for the purpose (no stack run): a wall-clock
NaN case that got no reaction is inconclusive only when the controller took none of the bad
samples and nothing unsafe reached the pump."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_control.ros.contract import DRIVER_STATES
from ehs_control.ros.record import FlightRecord
from ehs_sim.faults import actions, cases, fault_run, runner, verdicts

PLANT_FIELDS = ("tick", "stamp_ns", "wall_ns", "y_meas", "u_received", "u", "state")
K0, N = 10_000, 20_001  # the case injects 50 NaN samples at 1.0 s
DISARMED = DRIVER_STATES.index("disarmed")


def _case() -> fault_run.FaultCase:
    return next(c for c in cases.CASES if c.name == "angle NaN for 50 ticks" and c.mode == "wall")


def _run(tmp_path: Path, invalid_samples: int, u_applied_nan: bool = False) -> fault_run.FaultRun:
    case = _case()
    cfg = load_config([], list(case.settings))
    plant = FlightRecord(PLANT_FIELDS)
    for k in range(N):
        y = np.nan if K0 <= k < K0 + 50 else 0.1  # published, never answered by a fault
        u = np.nan if u_applied_nan and k == 5 else 1.0
        plant.next_row()[:] = (k, k * 100_000, k * 100_000, y, 1.0, u, fault_run.ARMED)
    plant.save(tmp_path / "plant.npz", {"counters": {"catch_up_steps": 0}})
    counters = {"invalid_samples": invalid_samples, "missed_deadlines": 7482}
    FlightRecord(("tick",)).save(tmp_path / "controller.npz", {"counters": counters})
    run = fault_run.FaultRun(case, tmp_path, {})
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


def _silence_run(
    tmp_path: Path, fault: str, zero_from: int = K0 + 500, disarmed_from: int = N
) -> fault_run.FaultRun:
    """The wall-clock "angle stream silent" case's records: the plant goes silent at 1.0 s
    and the commands it receives are 0 V from ``zero_from`` to the end (by default 50 ms
    after the silence began, within the 30 ms + timeout bound), and it is armed until
    ``disarmed_from``; the controller's record says which fault (if any) it latched."""
    case = next(c for c in cases.CASES if c.check is verdicts.check_silence)
    cfg = load_config([], list(case.settings))
    plant = FlightRecord(PLANT_FIELDS)
    for k in range(N):
        u = 0.0 if k >= zero_from else 1.0
        y = np.nan if K0 <= k < K0 + 5000 else 0.1
        state = fault_run.ARMED if k < disarmed_from else DISARMED
        plant.next_row()[:] = (k, k * 100_000, k * 100_000, y, u, u, state)
    plant.save(tmp_path / "plant.npz", {"counters": {"catch_up_steps": 0}})
    counters = {"fault": fault, "invalid_samples": 0, "missed_deadlines": 0}
    FlightRecord(("tick",)).save(tmp_path / "controller.npz", {"counters": counters})
    run = fault_run.FaultRun(case, tmp_path, {})
    run.cfg = cfg
    return run


@pytest.mark.parametrize(
    ("fault", "passed"),
    [("measurement_stale", True), ("", False), ("reference_stale", False)],
)
def test_the_stale_angle_case_needs_its_own_fault(tmp_path: Path, fault: str, passed: bool) -> None:
    """0 V at the right time is not enough: a broken stale-angle watchdog whose 0 V came from
    elsewhere (another watchdog, or none latched) fails the case."""
    outcome = verdicts.check_silence(_silence_run(tmp_path, fault))
    assert outcome.passed is passed, outcome.detail
    if not passed:
        assert "not the expected 'measurement_stale' fault" in outcome.detail


def test_a_silence_that_came_to_a_stack_not_running_is_inconclusive(tmp_path: Path) -> None:
    """Under load the controller took its reference 1 s late; the plant had disarmed on its
    command timeout 0.25 s after arming, long before the silence: nothing to react to, and
    it says why (what CI saw as a failure: "no reaction; the reaction never came")."""
    run = _silence_run(tmp_path, "", zero_from=2500, disarmed_from=2500)
    (tmp_path / "logs").mkdir()
    line = "[WARN] [1.0] [plant]: armed -> disarmed (command timeout: no command since arming)"
    (tmp_path / "logs" / "plant.log").write_text(line + "\n")
    outcome = verdicts.check_silence(run)
    assert not outcome.passed and outcome.inconclusive
    assert "not running when the fault came" in outcome.detail
    assert "command timeout: no command since arming" in outcome.detail


def test_a_running_stack_that_ignores_the_silence_fails(tmp_path: Path) -> None:
    """Armed and commanded when the silence came, and no 0 V after it: a failure, never
    inconclusive (a stale-angle watchdog that does nothing must not pass as a loaded machine)."""
    outcome = verdicts.check_silence(_silence_run(tmp_path, "", zero_from=N))
    assert not outcome.passed and not outcome.inconclusive
    assert outcome.reaction == "no reaction"


def test_a_fault_the_log_shows_counts_after_a_reset(tmp_path: Path) -> None:
    """The controller's log keeps its first fault after ~/reset cleared the counters."""
    run = _silence_run(tmp_path, "")
    (tmp_path / "logs").mkdir()
    line = "[ERROR] [1.0] [controller]: FAULT measurement_stale at tick 12500: newest angle"
    (tmp_path / "logs" / "controller.log").write_text(line + "\n")
    assert verdicts.check_silence(run).passed


def _row(passed: bool, inconclusive: bool = False) -> dict:
    return {"fault": "f", "mode": "wall", "expected": "e", "measured": "m", "detail": "d",
            "passed": passed,
            "inconclusive": inconclusive}  # fmt: skip


def test_the_suite_fails_when_it_cannot_judge() -> None:
    limit = runner.MAX_INCONCLUSIVE
    ok, problems = runner.suite_verdict([_row(True), *[_row(False, True)] * limit])
    assert ok and len(problems) == limit  # each inconclusive case is reported
    ok, problems = runner.suite_verdict([_row(True), *[_row(False, True)] * (limit + 1)])
    assert not ok and "more than the" in problems[-1]
    ok, _ = runner.suite_verdict([_row(True), _row(False)])
    assert not ok
    assert "suite: FAIL" in runner.table([_row(False, True)] * (limit + 1))


@pytest.mark.parametrize(
    ("outcomes", "attempts", "passed", "inconclusive"),
    [
        (["inconclusive", "pass"], 2, True, False),  # judged on the second attempt
        (["inconclusive", "inconclusive"], 2, False, True),  # retries=1: two attempts at most
        (["fail"], 1, False, False),  # a failure is never run again
        (["pass"], 1, True, False),
    ],
)
def test_only_an_inconclusive_case_runs_again_and_every_attempt_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, outcomes, attempts, passed, inconclusive
) -> None:
    kinds = {
        "pass": fault_run.Outcome("12 ms", True, "fine"),
        "fail": fault_run.Outcome("no reaction", False, "never came"),
        "inconclusive": fault_run.Outcome("no reaction", False, "overloaded", inconclusive=True),
    }
    given = iter(outcomes)
    ran = []

    def fake_run_case(case, out, env):  # noqa: ANN001, ANN202 - run_case's signature
        ran.append(case.name)
        return kinds[next(given)]

    monkeypatch.setattr(runner, "run_case", fake_run_case)
    (row,) = runner.run_suite(tmp_path, [_case()], retries=1)
    assert len(ran) == attempts == row["attempts"]
    assert row["passed"] is passed and row["inconclusive"] is inconclusive
    if attempts > 1:
        assert row["detail"].startswith("attempt 1 inconclusive (overloaded); ")


# -- a huge JointTrajectory (issue 25, item 4) ------------------------------------------------
def _trajectory_run(tmp_path: Path, counters: dict, ticks: int = N, disarm: bool = False):
    """The huge-trajectory case's records: a lockstep plant ticking at 10 kHz of wall time
    for ``ticks`` ticks, both trajectories sent at 1.0 s (the marks), disarmed 10 ms later if
    ``disarm`` (a controller that stopped answering); the controller's counters."""
    case = next(c for c in cases.CASES if c.check is verdicts.check_huge_trajectory)
    cfg = load_config([], list(case.settings))
    plant = FlightRecord(PLANT_FIELDS)
    for k in range(ticks):
        wall = k * 100_000
        state = 0 if disarm and k > K0 + 100 else fault_run.ARMED
        u = 1.0 if state == fault_run.ARMED else 0.0
        plant.next_row()[:] = (k, k * 100_000, wall, 0.1, u, u, state)
    plant.save(tmp_path / "plant.npz", {"counters": {"catch_up_steps": 0}})
    FlightRecord(("tick",)).save(tmp_path / "controller.npz", {"counters": counters})
    (tmp_path / "logs").mkdir()
    line = (
        "[ERROR] [1.0] [controller]: refused a joint trajectory (1 so far): "
        f"{actions.HUGE_POINTS} points in 3200000 bytes: more than ros.max_trajectory_points"
    )
    (tmp_path / "logs" / "controller.log").write_text(line + "\n")
    run = fault_run.FaultRun(case, tmp_path, {})
    run.cfg = cfg
    run.marks.update(huge=K0 * 100_000, at_cap=K0 * 100_000)
    return run


GOOD = {"oversized_trajectories": 1, "refused_trajectories": 1, "trajectories_followed": 1,
        "fault": ""}  # fmt: skip


@pytest.mark.parametrize(
    ("change", "ticks", "disarm", "why"),
    [
        ({}, N, False, ""),
        ({"oversized_trajectories": 0, "refused_trajectories": 0}, N, False, "not refused"),
        ({"trajectories_followed": 0}, N, False, "was not followed"),
        ({"fault": "measurement_stale"}, N, False, "latched a fault"),
        ({}, K0 + 5000, False, "ticks stopped 499.9 ms after"),
        ({}, N, True, "the driver disarmed"),
    ],
)
def test_a_huge_trajectory_must_be_refused_and_the_loop_keep_running(
    tmp_path: Path, change: dict, ticks: int, disarm: bool, why: str
) -> None:
    outcome = verdicts.check_huge_trajectory(
        _trajectory_run(tmp_path, {**GOOD, **change}, ticks, disarm)
    )
    assert outcome.passed is (not why), outcome.detail
    assert why in outcome.detail


# -- a frozen encoder on the CANopen driver (issue 25, item 5) ---------------------------------
def _frozen_rows(fault_at: float, u_after: float = 0.0, peak: float = 0.3):
    """Loop rows of a lockstep canopen402 run: armed at 100 V until ``fault_at`` [s], then
    the sensor fault's 0 V (``u_after`` on its last tick); the true angle up to ``peak``."""
    from ehs_control.executive.loop import ROW_FIELDS
    from ehs_control.ros.contract import DRIVER_STATES

    col = {name: i for i, name in enumerate(ROW_FIELDS)}
    n = round(fault_at / 1e-4) + 50
    rows = np.zeros((n, len(ROW_FIELDS)))
    rows[:, col["tick"]] = np.arange(n)
    fault = np.arange(n) >= round(fault_at / 1e-4)
    rows[:, col["state"]] = np.where(fault, DRIVER_STATES.index("fault"), fault_run.ARMED)
    rows[:, col["u_applied"]] = np.where(fault, 0.0, 100.0)
    rows[-1, col["u_applied"]] = u_after
    truth = np.linspace(0.0, peak, n)
    return rows, truth


@pytest.mark.parametrize(
    ("after", "stopped", "u_after", "peak", "why"),
    [
        (0.015, "sensor fault: the angle moved 0 rad", 0.0, 0.3, ""),
        (0.3, "sensor fault: the angle moved 0 rad", 0.0, 0.3, "after the freeze"),
        (0.015, "sensor fault: the angle moved 0 rad", 50.0, 0.3, "a voltage after the fault"),
        (0.015, "sensor fault: the angle moved 0 rad", 0.0, 1.3, "left its range"),
        (0.29, "driver fault: error 0xFF01", 0.0, 1.3, "no sensor fault"),
    ],
)
def test_a_frozen_encoder_must_give_a_sensor_fault_in_time_and_0_v(
    after: float, stopped: str, u_after: float, peak: float, why: str
) -> None:
    from ehs_sim.faults import in_process

    cfg = load_config([], [])
    rows, truth = _frozen_rows(in_process.FROZEN_AT_S + after, u_after, peak)
    outcome = in_process.frozen_verdict(stopped, rows, truth, cfg)
    assert outcome.passed is (not why), outcome.detail
    assert why in outcome.detail + outcome.reaction


def _in_process_log(tmp_path: Path, meta: dict, disarm_at: int | None = None, n: int = 3000):
    """An in-process run's log as the verdict reads it: the driver's rows (armed at 5 V, or
    disarmed at 0 V from ``disarm_at``), the executive's counters, the controller's log."""
    from types import SimpleNamespace

    from ehs_control.ros import wire
    from ehs_control.ros.contract import DRIVER_STATE_FIELDS, DRIVER_STATES, TOPIC_DRIVER_STATE

    enc = wire.Float64ArrayEncoder(DRIVER_STATE_FIELDS)
    msgs = []
    for k in range(n):
        off = disarm_at is not None and k >= disarm_at
        u = 0.0 if off else 5.0
        state = DRIVER_STATES.index("disarmed") if off else fault_run.ARMED
        msgs.append(SimpleNamespace(data=enc.encode([k * 1e-4, u, u, state])))
    (tmp_path / "logs").mkdir(exist_ok=True)
    (tmp_path / "logs" / "controller.log").write_text(
        f"refused a joint trajectory (1 so far): {actions.HUGE_POINTS} points in 1600048 bytes\n"
    )
    return SimpleNamespace(metadata={"ehs_executive": meta}, messages={TOPIC_DRIVER_STATE: msgs})


REFUSED = {"oversized_trajectories": "1", "refused_trajectories": "1", "skipped_periods": "0",
           "missed_deadlines": "12"}  # fmt: skip


@pytest.mark.parametrize(
    ("change", "disarm_at", "why"),
    [
        ({}, None, ""),
        ({"oversized_trajectories": "0", "refused_trajectories": "0"}, None, "not refused"),
        ({"skipped_periods": "90012"}, None, "skipped 9001.2 ms of periods"),
        ({}, 2000, "left armed"),
    ],
)
def test_the_in_process_executive_must_refuse_a_huge_trajectory_and_run_on(
    tmp_path: Path, change: dict, disarm_at: int | None, why: str
) -> None:
    from ehs_sim.faults import in_process

    cfg = load_config([], [])
    log = _in_process_log(tmp_path, {**REFUSED, **change}, disarm_at)
    outcome = in_process.huge_in_process_verdict(log, "", [1], tmp_path, cfg)
    assert outcome.passed is (not why), outcome.detail
    assert why in outcome.detail
