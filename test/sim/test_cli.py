"""The ehs command as a user runs it: outputs that standard tools open, and clear errors."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ehs_sim.cli.main import main


def test_simulate_writes_metrics_timeseries_params_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert (
        main(
            [
                "simulate",
                "--law",
                "ofnbsmc",
                "--trajectory",
                "high",
                "--duration",
                "1.5",
                "--seed",
                "3",
                "--out",
                str(out),
                "--quiet",
                "--set",
                "run.metrics.transient=0.5",
            ]
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    assert m["law"] == "ofnbsmc" and m["trajectory"] == "high" and m["seed"] == 3
    assert set(m["scenarios"]) == {"S1", "S2", "S3"}
    for key in ("max_abs_e1_deg", "max_abs_e2_deg_s"):
        assert m["scenarios"]["S1"][key] > 0
    assert m["rmse_deg"] > 0 and m["max_abs_u_v"] > 0
    df = pd.read_csv(out / "timeseries.csv")
    assert len(df) == 15001 // 10 + 1  # 1.5 s at 10 kHz, every 10th tick
    for col in (
        "t",
        "phi",
        "w",
        "p1",
        "p2",
        "y_meas",
        "yd",
        "u",
        "x1h",
        "x2h",
        "x3h",
        "xe1h",
        "xe2h",
        "f2h",
        "s",
        "eps1",
        "eps2",
        "eps3",
        "w00",
        "w20",
    ):
        assert col in df.columns
    np.testing.assert_allclose(df["t"].diff().dropna(), 1e-3, rtol=1e-6)
    assert (out / "tracking.png").stat().st_size > 10_000
    assert (out / "estimates.png").exists()
    assert "ros__parameters" in (out / "params.yaml").read_text()


def test_open_loop_voltage_profile(tmp_path: Path) -> None:
    csv = tmp_path / "u.csv"
    csv.write_text("t,u\n0,0\n0.1,5\n0.2,-5\n")
    out = tmp_path / "ol"
    assert (
        main(
            [
                "simulate",
                "--voltage-profile",
                str(csv),
                "--duration",
                "0.3",
                "--no-plots",
                "--quiet",
                "--out",
                str(out),
                "--every",
                "1",
            ]
        )
        == 0
    )
    df = pd.read_csv(out / "timeseries.csv")
    assert df["u"].iloc[0] == 0 and df["u"].iloc[1500] == 5 and df["u"].iloc[-1] == -5
    assert json.loads((out / "metrics.json").read_text())["law"] == "open-loop"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "controller.bsmc.k=-1"], "controller.bsmc.k = -1 is outside"),
        (["--set", "controller.nope=1"], "unknown parameter 'controller.nope'"),
        (["--params", "/nonexistent.yaml"], "cannot read parameter file"),
    ],
)
def test_bad_input_exits_2_naming_the_problem(tmp_path: Path, capsys, args, message) -> None:
    assert main(["simulate", "--out", str(tmp_path / "x"), "--quiet", *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_bad_voltage_profile_is_rejected(tmp_path: Path, capsys) -> None:
    csv = tmp_path / "u.csv"
    csv.write_text("t,u\n0,1\n0.1,abc\n")
    assert (
        main(["simulate", "--voltage-profile", str(csv), "--out", str(tmp_path / "o"), "--quiet"])
        == 2
    )
    assert "row 2" in capsys.readouterr().err


def test_config_prints_a_loadable_parameter_file(tmp_path: Path, capsys) -> None:
    assert main(["config", "--set", "controller.law=pid"]) == 0
    path = tmp_path / "p.yaml"
    path.write_text(capsys.readouterr().out)
    from ehs_control.core.params import load_config

    assert load_config([path]).get("controller.law") == "pid"
