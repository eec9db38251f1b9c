"""The fault-injection suite on the real stack: every case reacts in time, nothing unsafe.

Two tests, one table each: the cases judged on simulated time alone run beside other tests
(ROS tests too: marked ``lockstep``); those with a wall-clock bound (wall-clock cases, and the
lockstep watchdogs and e-stop timed on the system clock) are marked ``realtime``, which
``scripts/test.sh`` runs alone."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_sim.faults.cases import CASES
from ehs_sim.faults.fault_run import FaultCase
from ehs_sim.faults.runner import run_suite, suite_verdict, table

NOT_REALTIME = [c for c in CASES if not c.realtime]
REALTIME = [c for c in CASES if c.realtime]


def test_the_cases_split_into_the_two_runs() -> None:
    assert len(NOT_REALTIME) >= 10 and len(REALTIME) >= 10
    assert len(NOT_REALTIME) + len(REALTIME) == len(CASES)
    # every case that measures a time on the system clock is in the realtime run
    assert {c.name for c in REALTIME if c.mode == "sim"} >= {"e-stop", "trajectory killed"}


def _suite(out: Path, cases: Sequence[FaultCase]) -> None:
    rows = run_suite(out, cases)
    print("\n" + table(rows))
    assert len(rows) == len(cases)
    passed, problems = suite_verdict(rows)
    # reported, not hidden: a wall-clock case a loaded machine could not judge (at most
    # faults.MAX_INCONCLUSIVE of them; nothing unsafe reached the pump in it)
    for line in problems:
        warnings.warn(line, stacklevel=2)
    assert passed, "\n".join(problems)
    assert (out / "faults.json").exists()


@pytest.mark.lockstep  # no recorder, no wall-clock bound: beside the other ROS tests
def test_every_injected_fault_judged_on_simulated_time_gets_its_safe_reaction(
    ros_env,  # the suite's nodes run in the test's domain
    tmp_path: Path,
) -> None:
    _suite(tmp_path, NOT_REALTIME)


@pytest.mark.realtime
def test_every_injected_fault_with_a_wall_clock_bound_gets_its_safe_reaction(
    ros_env,  # the suite's nodes run in the test's domain
    tmp_path: Path,
) -> None:
    _suite(tmp_path, REALTIME)
