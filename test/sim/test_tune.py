"""``ehs tune``: Remark 2's checks, the chatter measure, pruning, the tuned parameter file.
Tiny budgets (short runs, few trials); references: a synthetic two-tone signal, the schema."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_sim.studies.tune import Evaluator, _hf_share, remark2_violations, tune, tune_optuna

PAPER = {"bsmc.k": 300.0, "bsmc.eta": 1500.0, "eso.alpha": 800.0, "do.omega": 50.0,
         "rbf.zeta": 0.1, "rbf.gamma": 1.25e4}  # fmt: skip


def test_remark2_conditions() -> None:
    assert remark2_violations(PAPER, 1e-4) == []
    bad = remark2_violations(PAPER | {"bsmc.k": 0.0, "eso.alpha": 2.5e4}, 1e-4)
    assert len(bad) == 2 and "bsmc.k = 0 must be > 0" in bad[0] and "eso.alpha * h = 2.5" in bad[1]
    # the exact form (any period where auto resolves to it) has no Euler step bound
    assert remark2_violations(PAPER | {"eso.alpha": 2.5e4}, 1e-4, "exact") == []


def test_the_evaluator_pins_the_form_the_papers_gains_get_at_its_period() -> None:
    """At 1 kHz auto resolves to exact and every candidate runs exact (no Euler bound, alpha h
    = 3 admitted); at 10 kHz it stays euler for a fast candidate too (alpha h = 3 pruned)."""
    with CountingPool() as pool:
        slow = load_config([], ["run.duration=0.05", "plant.period=1e-3", "controller.period=1e-3"])
        ev = Evaluator(slow, "ofnbsmc", 0, 0, 0.75, 125.0, pool)
        assert ev.form == "exact" and ev.base["controller"]["discretisation"] == "exact"
        assert remark2_violations(PAPER | {"eso.alpha": 3.0e3}, ev.period, ev.form) == []
        fast = Evaluator(load_config([], ["run.duration=0.05"]), "ofnbsmc", 0, 0, 0.75, 500.0, pool)
        assert fast.form == "euler"
        assert "pruned" in fast(PAPER | {"eso.alpha": 3.0e4}) and pool.calls == 0


def test_the_chatter_measure_is_the_power_share_above_the_cut_off() -> None:
    h = 1e-4
    t = np.arange(20000) * h
    x = 3.0 * np.sin(2 * np.pi * 10 * t) + 1.0 * np.sin(2 * np.pi * 2000 * t)
    assert _hf_share(x, h, 500.0) == pytest.approx(1.0 / 10.0, rel=1e-3)  # 1^2 / (3^2 + 1^2)
    assert _hf_share(3.0 * np.sin(2 * np.pi * 10 * t), h, 500.0) < 1e-6


class CountingPool(ThreadPoolExecutor):
    def __init__(self) -> None:
        super().__init__(2)
        self.calls = 0

    def map(self, fn, *its, **kw):  # noqa: ANN001, ANN201
        self.calls += 1
        return super().map(fn, *its, **kw)


def test_a_pruned_candidate_never_runs() -> None:
    base = load_config(
        [], ["run.duration=0.2", "controller.eso.alpha=15000", "controller.discretisation=euler"]
    )
    with CountingPool() as pool:
        ev = Evaluator(base, "ofnbsmc", 1, 0, 0.75, 500.0, pool)
        r = ev(PAPER | {"eso.alpha": 3.0e4})
        assert "pruned" in r and pool.calls == 0 and ev.runs == 0 and ev.pruned == 1
        # alpha from 3,750 to 60,000: some trials break alpha h < 2 and are pruned unrun
        paper = PAPER | {"eso.alpha": 15000.0}
        _, trials, _ = tune_optuna(ev, paper, trials=12, seed=3, chatter_max=1.0)
        pruned = [t for t in trials if "pruned" in t]
        assert pruned and all(t["gains"]["eso.alpha"] * 1e-4 >= 2 for t in pruned)
        assert all("rmse" not in t for t in pruned)
        assert ev.runs == 2 * (len(trials) - len(pruned)) and pool.calls == len(trials) - len(
            pruned
        )


def test_tune_end_to_end_and_the_tuned_file_loads_in_simulate(tmp_path: Path) -> None:
    base = load_config([], ["run.duration=1.0"])
    report = tune(base, tmp_path, law="ofnbsmc", trials=4, draws=1, held_out=1, jobs=2)
    for name in ("tune.json", "pareto.png", "tuned_remark2.yaml", "tuned_optuna.yaml"):
        assert (tmp_path / name).exists(), name
    saved = json.loads((tmp_path / "tune.json").read_text())
    assert saved["paper_gains"] == PAPER
    assert [p["stage"] for p in saved["remark2"]["path"]][0] == "start"
    assert saved["remark2"]["path"][-1]["stage"] == "4: back off"
    assert len(saved["optuna"]["trials"]) == 4 and saved["optuna"]["pareto_front"]
    assert set(saved["held_out"]) >= {"paper", "remark2", "optuna", "draws"}
    out = tmp_path / "sim"
    done = subprocess.run(
        [sys.executable, "-m", "ehs_sim.cli.main", "simulate", "--params",
         str(tmp_path / "tuned_remark2.yaml"), "--duration", "0.2", "--no-mcap", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    used = load_config([tmp_path / "tuned_remark2.yaml"])["controller"]
    for key, value in report["remark2"]["gains"].items():
        assert math.isclose(used[key], value)
