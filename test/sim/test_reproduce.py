"""The reproduction driver end to end on short runs (the full study is `ehs reproduce`)."""

import json
from pathlib import Path

from ehs_control.core.params import load_config
from ehs_sim.data.paper import PAPER_LAWS, load_paper_tables
from ehs_sim.report.reproduction import check_outcomes, report_text
from ehs_sim.studies.reproduce import reproduce


def test_paper_tables_ship_with_the_package() -> None:
    paper = load_paper_tables()
    assert paper[("low", "ofnbsmc")]["scenarios"]["S2"]["max_abs_e1_deg"] == 0.1371
    assert paper[("high", "pid")]["paper_first_column"] == 48.2949
    assert len(paper) == 8


def test_reproduce_writes_report_tables_runs_and_figures(tmp_path: Path) -> None:
    cfg = load_config(
        [],
        [
            "run.duration=1.6",
            "plant.scenario.leak_start=0.6",
            "plant.scenario.load_start=1.1",
            "run.metrics.transient=0.2",
        ],
    )
    summary = reproduce(cfg, tmp_path, jobs=2, noise_modes=("noise-on",))
    report = (tmp_path / "report.md").read_text()
    assert "Table 4" in report and "Table 5" in report and "ours / paper" in report
    tables = json.loads((tmp_path / "tables.json").read_text())
    assert len(tables["runs"]) == 10
    assert {c["check"] for c in summary["checks"]} >= {"every law stable on both trajectories"}
    assert (tmp_path / "runs/noise-on/high/ofnbsmc/metrics.json").exists()
    figures = sorted(p.name for p in (tmp_path / "figures/noise-on").glob("*.png"))
    assert "fig10_l2.png" in figures and "fig3_e1_low.png" in figures and len(figures) == 17
    assert "fig8_f2_xe1_high.png" in figures


def _made_up_results(paper: dict) -> dict:
    """Results of one noise setting on made-up windows, every law near the paper's cells but
    C4 unstable at 10 deg on both trajectories (a run that contradicts every fixed sentence)."""
    windows = {"S1": [0.5, 5.0], "S2": [5.0, 11.0], "S3": [11.0, 20.0]}
    results = {}
    for tj in ("low", "high"):
        for law in ("model-bsc", *PAPER_LAWS):
            pr = paper.get((tj, law), paper[(tj, "pid")])
            bad = law == "ofnbsmc"
            scale = 5.0 if bad else 1.0
            sc = {
                name: {
                    "window_s": w,
                    "max_abs_e1_deg": scale * pr["scenarios"][name]["max_abs_e1_deg"],
                    "max_abs_e2_deg_s": scale * pr["scenarios"][name]["max_abs_e2_deg_s"],
                    "max_abs_e2_deg_s_steady": scale * pr["scenarios"][name]["max_abs_e2_deg_s"],
                    "rmse_deg": 10.0 if bad else 0.2,
                }
                for name, w in windows.items()
            }
            results[("noise-on", tj, law)] = {
                "stable": not bad,
                "valid": not bad,
                "verdict_reasons": ["diverged: plant left its range at t = 7.2 s"] if bad else [],
                "rmse_deg": 10.0 if bad else pr["paper_first_column"] / 4.5,
                "l2_e1_deg": 45.0 if bad else pr["paper_first_column"],
                "max_abs_u_v": 9000.0 if bad else 300.0,
                "scenarios": sc,
                "trajectory_params": {"period": 4.0 if tj == "low" else 2.0},
            }
    return results


def test_the_report_says_only_what_its_run_measured(tmp_path: Path) -> None:
    """Fed a run where C4 is unstable at 10 deg, no fixed sentence survives: every phrase that
    run contradicts is gone, and what it measured is said (windows, settle, Ct from the config)."""
    paper = load_paper_tables()
    results = _made_up_results(paper)
    cfg = load_config([], ["run.metrics.switch_settle=0.25", "plant.leak_coefficient=2e-12"])
    checks = check_outcomes(results, paper, ("noise-on",))
    assert not any(c["passed"] for c in checks if "C4" in c["check"] or "stable" in c["check"])
    text = report_text(results, paper, checks, ("noise-on",), cfg, [], tmp_path, 1.0)
    false = [
        "every law is stable",
        "noise-on: every law stable",
        "stays stable",
        "593 V",
        "within a factor of about 2",
        "within a factor of 2 of the paper",
        "S1 [1, 6) s",
        "first 0.5 s",
        "0.059",
        "0.1471",
        "4.267e-12",
        "3.5-6x",
        "Every one of the",
        "consistent with it being the paper's metric",
    ]
    assert [p for p in false if p in text] == []
    true = [
        "S1 [0.5, 5) s, S2 [5, 11) s, S3 [11, 20] s",
        "leaves out its first 0.25 s",
        "Ct = 2e-12",
        "switches on at t = 6 s",  # the config's leak start (the windows are made up)
        "2 of the 10 runs are INVALID",
        "noise-on/low/ofnbsmc: diverged",
        "UNSTABLE: low/ofnbsmc, high/ofnbsmc",
        "NOT within a factor of 2 of them",
        "C4 max |u| 9000 V",
        "in this run not within 0.5-2x of every cell",
        "Plant step: RODAS3 (Rosenbrock, analytic Jacobian, step-size control inside each "
        "0.0001 s period), error control 3e-09 rad per step;",
    ]
    assert [p for p in true if p not in text] == []
    assert "SDIRK3" not in text  # the former integrator, named once whatever ran
    cfg = cfg.replace({"plant.integrator.method": "sdirk3", "plant.integrator.substeps": 3})
    text = report_text(results, paper, checks, ("noise-on",), cfg, [], tmp_path, 1.0)
    assert "Plant step: SDIRK3, 3 substeps per 0.0001 s period" in text and "RODAS3" not in text
