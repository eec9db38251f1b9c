"""The reproduction driver end to end on short runs (the full study is `ehs reproduce`)."""

import json
from pathlib import Path

from ehs_control.core.params import load_config
from ehs_sim.tools.reproduce import load_paper_tables, reproduce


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
