"""Golden regression test of the reproduction (the README's headline): on the session's full
20 s study (conftest.py ``reproduction``), C4 < C3 < C2 < C1 on each trajectory, C4's RMSE and
L2 norm within a few % of the values stored with the commit they were measured at, every check
``ehs reproduce --strict`` makes passed, every run valid."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

GOLDEN = json.loads((Path(__file__).parent / "data" / "reproduction_golden.json").read_text())
ORDER = ("ofnbsmc", "dual-eso-bsmc", "eso-bsmc", "pid")  # C4 < C3 < C2 < C1


@pytest.mark.slow
@pytest.mark.parametrize("noise", ["noise-off", "noise-on"])
@pytest.mark.parametrize("trajectory", ["low", "high"])
def test_the_paper_order_holds(reproduction: dict, trajectory: str, noise: str) -> None:
    rmse = [reproduction["runs"][f"{noise}/{trajectory}/{law}"]["rmse_deg"] for law in ORDER]
    assert rmse == sorted(rmse) and len(set(rmse)) == len(rmse), dict(zip(ORDER, rmse, strict=True))


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["low", "high"])
@pytest.mark.parametrize("metric", ["rmse_deg", "l2_e1_deg"])
def test_c4_matches_its_stored_values(reproduction: dict, trajectory: str, metric: str) -> None:
    stored = GOLDEN["ofnbsmc"][trajectory][metric]
    got = reproduction["runs"][f"{GOLDEN['noise']}/{trajectory}/ofnbsmc"][metric]
    assert got == pytest.approx(stored, rel=GOLDEN["rtol"]), (
        f"C4 {trajectory} {metric} {got:.6g}, stored {stored:.6g} at {GOLDEN['commit']}"
    )


@pytest.mark.slow
def test_every_strict_check_passed_and_every_run_is_valid(reproduction: dict) -> None:
    checks = reproduction["summary"]["checks"]
    assert len(checks) == 14  # 7 per noise setting
    failed = [f"[{c['noise']}] {c['check']}: {c['detail']}" for c in checks if not c["passed"]]
    assert failed == []
    assert reproduction["summary"]["invalid_runs"] == {}
    assert reproduction["summary"]["did_not_run"] == []
    report = reproduction["report"]
    assert "Every one of the 20 runs is valid and stable." in report
    assert "FAIL" not in report and "UNSTABLE" not in report
