"""The run verdict (docs/verdict.md) on runs and records made up for the purpose: a run that did
not control what it reports is invalid and says why; "stable" keeps its narrow meaning."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_control.ros.contract import DRIVER_STATES
from ehs_sim.cli.studies import _study_status
from ehs_sim.core import verdict as v
from ehs_sim.core.engine import RunResult, simulate

ARMED = DRIVER_STATES.index("armed")
N = 3001  # 0.3 s at 10 kHz


@pytest.fixture(scope="module")
def run() -> RunResult:
    """A short offline PID run: valid, stable."""
    return simulate(load_config([], ["run.duration=0.3", "controller.law=pid"]))


def _codes(m: dict) -> list[str]:
    return [r.split(":")[0] for r in m["verdict_reasons"]]


def _with(run: RunResult, **changes: object) -> dict:
    """The metrics of ``run`` with its loop evidence / stop message changed."""
    saved = (run.loop, run.stopped_early)
    for k, value in changes.items():
        setattr(run, k, value)
    try:
        return run.metrics()
    finally:
        run.loop, run.stopped_early = saved


def test_an_offline_run_is_valid_and_stable(run: RunResult) -> None:
    m = run.metrics()
    assert m["valid"] is True and m["verdict_reasons"] == [] and m["stable"] is True


def test_the_issue_case_a_frozen_controller_and_a_disarmed_plant(run: RunResult) -> None:
    """'controller ticks 0, missed deadlines 37004', the plant disarmed on the command timeout:
    RMSE finite, stable true, and yet invalid on both counts."""
    loop = v.LoopEvidence("wall", N, 0, N - 2500, "command timeout: no command since arming")
    m = _with(run, loop=loop)
    assert m["stable"] is True and m["valid"] is False
    assert _codes(m) == ["controller idle", "disarmed"]
    assert "command timeout" in m["verdict_reasons"][1]


@pytest.mark.parametrize(
    ("commanded", "valid"),
    [(N, True), (N - int(0.05 * N), True), (N - int(0.05 * N) - 1, False), (N // 2, False)],
)
def test_the_missed_period_share_of_a_wall_clock_run(
    run: RunResult, commanded: int, valid: bool
) -> None:
    m = _with(run, loop=v.LoopEvidence("wall", N, commanded))
    assert m["valid"] is valid
    if not valid:
        assert _codes(m) == ["missed periods"] and "> 5 %" in m["verdict_reasons"][0]


def test_lockstep_allows_no_unanswered_tick(run: RunResult) -> None:
    assert _codes(_with(run, loop=v.LoopEvidence("sim", N, N - 1))) == ["missed periods"]
    assert _with(run, loop=v.LoopEvidence("sim", N, N))["valid"] is True


def test_a_latched_watchdog_and_an_interruption(run: RunResult) -> None:
    m = _with(run, loop=v.LoopEvidence("wall", N, N, fault="measurement_stale"))
    assert _codes(m) == ["fault"] and "measurement_stale" in m["verdict_reasons"][0]
    m = _with(run, stopped_early="interrupted at t = 0.1000 s")
    assert m["stable"] is True and _codes(m) == ["stopped early"]


def test_a_diverged_run_is_unstable_invalid_and_still_a_result() -> None:
    cfg = load_config([], ["run.duration=0.3", "controller.law=pid", "controller.pid.kp=1e6"])
    m = simulate(cfg).metrics()
    assert m["stable"] is False and m["valid"] is False and _codes(m) == ["diverged"]
    assert v.ran(m)  # a study's result
    idle = {"valid": False, "stable": True, "verdict_reasons": ["controller idle: x"]}
    assert not v.ran(idle)
    assert _study_status([m | {"law": "pid"}]) == 0
    assert _study_status([idle | {"law": "pid"}]) == v.EXIT_INVALID_RUN


def test_a_short_record_and_a_missing_rmse(run: RunResult) -> None:
    m = v.verdict({"rmse_deg": None}, is_diverged=False, ticks=10, expected=N)
    assert [r.split(":")[0] for r in m["verdict_reasons"]] == ["short", "rmse not finite"]


def _plant(states: np.ndarray) -> dict[str, np.ndarray]:
    k = np.arange(states.size)
    return {"tick": k, "stamp_ns": k * 100_000, "state": states}


def test_stack_evidence_from_the_nodes_records() -> None:
    """Wall clock: the controller's rows stamped inside the plant's span count, one per tick;
    a fault counts only when a row of the run was computed under it."""
    states = np.full(N, float(ARMED))
    states[2000:] = DRIVER_STATES.index("disarmed")
    ck = np.arange(-500, 1500)  # it ran before the plant started, then stopped
    ctl = {"tick": ck, "stamp_ns": ck * 100_000, "faulted": np.zeros(ck.size)}
    ev = v.stack_evidence("wall", _plant(states), ctl, {"disarm_reason": "x"}, {}, ARMED, 100_000)
    assert (ev.periods, ev.commanded, ev.disarmed, ev.fault) == (N, 1500, N - 2000, "")
    ctl["faulted"][-1] = 1
    counters = {"fault": "measurement_stale"}
    ev = v.stack_evidence("wall", _plant(states), ctl, {}, counters, ARMED, 100_000)
    assert ev.fault == "measurement_stale"
    ev = v.stack_evidence("sim", _plant(np.full(N, float(ARMED))), None, {}, {}, ARMED, 100_000)
    assert ev.commanded == 0 and ev.disarmed == 0


def test_the_commands_print_the_verdict_and_exit_5_on_an_invalid_run(tmp_path, capsys) -> None:
    """``ehs simulate`` of a valid run prints VALID and exits 0; ``ehs report`` of its log
    under a longer run.duration (the log then holds a third of the run) says INVALID with the
    reason and exits 5, as ``ehs rerun`` of it does (it judges the recorded run)."""
    pytest.importorskip("rclpy")
    from ehs_sim.cli.main import main

    out = tmp_path / "sim"
    argv = ["simulate", "--duration", "0.3", "--law", "pid", "--no-plots", "--out", str(out)]
    assert main(argv) == 0
    assert "verdict: VALID (stable True)" in capsys.readouterr().out
    log, longer = str(out / "run.mcap"), ["--set", "run.duration=0.9", "--no-plots"]
    assert main(["report", log, *longer, "--out", str(tmp_path / "rep")]) == v.EXIT_INVALID_RUN
    err = capsys.readouterr().err
    assert "verdict: INVALID (stopped early: the log holds 3001 of the run's 9001 ticks" in err
    assert main(["rerun", log, *longer, "--out", str(tmp_path / "re")]) == v.EXIT_INVALID_RUN


def test_a_command_pinned_at_the_voltage_limit_is_not_control() -> None:
    """A stack's run whose applied voltage sits at the limit in more than 5 % of its ticks
    (C4 through a 1 ms CANopen cycle: 4.7 deg, |u| pinned at 1,000 V) is invalid; the same
    ticks in the offline engine, which has no limit, are not judged."""
    cfg = load_config([], ["run.duration=0.3", "controller.law=pid"])
    run = simulate(cfg)
    u_max = float(np.max(np.abs(run.u)))
    pinned = run.config.replace({"controller.safety.voltage_limit": 0.5 * u_max})
    run.config = pinned
    n = run.t.size
    share = np.count_nonzero(np.abs(run.u) >= 0.5 * u_max) / n
    assert share > 0.05  # the made-up limit is below most of the run's commands
    m = _with(run, loop=v.LoopEvidence("sim", n, n))
    assert _codes(m) == ["saturated"] and f"{0.5 * u_max:g} V limit" in m["verdict_reasons"][0]
    assert _with(run, loop=None)["valid"] is True
    run.config = cfg
    assert _with(run, loop=v.LoopEvidence("sim", n, n))["valid"] is True
