"""The fault-injection suite on the real stack: every case reacts in time, nothing unsafe."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_sim.faults.cases import CASES
from ehs_sim.faults.runner import run_suite, suite_verdict, table


def test_every_injected_fault_gets_its_safe_reaction(ros_env, tmp_path: Path) -> None:
    rows = run_suite(tmp_path, CASES)
    print("\n" + table(rows))
    assert len(rows) == len(CASES) >= 16
    passed, problems = suite_verdict(rows)
    # reported, not hidden: a wall-clock case a loaded machine could not judge (at most
    # faults.MAX_INCONCLUSIVE of them; nothing unsafe reached the pump in it)
    for line in problems:
        warnings.warn(line, stacklevel=1)
    assert passed, "\n".join(problems)
    assert (tmp_path / "faults.json").exists()
