"""``ehs montecarlo`` and ``ehs sweep``: draws, reproducibility, resume after a kill, the Dask
path, the summary. Small studies: short runs, few draws. References: ``ehs simulate``'s engine
run directly with a row's parameters, hand-made rows for the summary, the distributions'
bounds."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")

from ehs_control.core.errors import ConfigError  # noqa: E402
from ehs_control.core.params import load_config  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.studies.montecarlo import (  # noqa: E402
    Draw,
    default_draws_path,
    load_draws,
    montecarlo_tasks,
    run_montecarlo,
    summarize,
)
from ehs_sim.studies.runner import read_rows  # noqa: E402
from ehs_sim.studies.sweep import parse_sweep, run_sweep  # noqa: E402

LAWS = ["pid", "ofnbsmc"]


def _base(duration: float = 0.3):
    return load_config([], [f"run.duration={duration}"])


def _frame(out: Path) -> pd.DataFrame:
    df = pd.read_parquet(out / "runs.parquet")
    return df.drop(columns=["wall_time_s"]).sort_values(["run_id", "law"]).reset_index(drop=True)


def test_the_default_draws_are_the_issues_set_and_inside_their_bounds() -> None:
    draws = {d.key: d for d in load_draws(default_draws_path())}
    assert draws["plant.beta"].relative and (draws["plant.beta"].a, draws["plant.beta"].b) == (
        0.7,
        1.3,
    )
    assert (draws["plant.inertia"].a, draws["plant.inertia"].b) == (0.5, 1.5)
    assert (draws["plant.leak_coefficient"].a, draws["plant.leak_coefficient"].b) == (0.0, 3.0)
    base = _base()
    tasks = montecarlo_tasks(base, list(draws.values()), 200, 7, LAWS)
    beta = np.array([t.overrides["plant.beta"] for t in tasks]) / base["plant"]["beta"]
    assert 0.7 <= beta.min() < 0.75 and 1.25 < beta.max() <= 1.3
    power = np.array([t.overrides["plant.noise.power"] for t in tasks])
    assert 1e-15 <= power.min() and power.max() <= 1e-12
    assert abs(np.median(np.log10(power)) + 13.5) < 0.3  # log-uniform: the median decade
    load = np.array([t.overrides["plant.load_torque"] for t in tasks])
    assert 10.0 <= load.min() and load.max() <= 30.0
    assert len({t.overrides["plant.noise.seed"] for t in tasks}) == 200


def test_a_runs_draw_depends_on_its_seed_and_id_only() -> None:
    draws = load_draws(default_draws_path())
    base = _base()
    a = montecarlo_tasks(base, draws, 10, 3, LAWS)
    b = montecarlo_tasks(base, draws, 50, 3, LAWS)[:10]
    c = montecarlo_tasks(base, draws, 10, 3, LAWS, only=[4])
    assert [t.overrides for t in a] == [t.overrides for t in b]
    assert c[0].overrides == a[4].overrides and c[0].run_id == 4
    assert montecarlo_tasks(base, draws, 1, 4, LAWS)[0].overrides != a[0].overrides


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"plant.nope": {"uniform": [0, 1]}}, "unknown parameter 'plant.nope'"),
        ({"controller.law": {"uniform": [0, 1]}}, "not a number"),
        ({"plant.beta": {"uniform": [2, 1]}}, "low > high"),
        ({"plant.beta": {"gauss": [0, 1]}}, "exactly one of"),
        ({"plant.beta": {"log_uniform": [0, 1]}}, "positive bounds"),
        ({"plant.beta": {"normal": [1]}}, "two numbers"),
    ],
)
def test_a_bad_draws_file_is_refused_with_the_key_named(tmp_path: Path, spec, match) -> None:
    path = tmp_path / "draws.yaml"
    path.write_text(json.dumps({"draws": spec}))
    with pytest.raises(ConfigError, match=match):
        load_draws(path)


def test_a_normal_draw_is_truncated_to_the_range_only_when_5_sigma_fit() -> None:
    with pytest.raises(ConfigError, match="plant.inertia.*5 standard deviations"):
        montecarlo_tasks(_base(), [Draw("plant.inertia", {"normal": [0.0, 1.0]})], 5, 0, ["pid"])
    draws = [Draw("plant.inertia", {"normal": [1.0, 0.19], "relative": True})]  # 1 - 5.3 sigma > 0
    tasks = montecarlo_tasks(_base(), draws, 200, 0, ["pid"])
    x = np.array([t.overrides["plant.inertia"] for t in tasks]) / _base()["plant"]["inertia"]
    assert x.min() > 0 and abs(np.mean(x) - 1.0) < 0.05 and abs(np.std(x) - 0.19) < 0.03


def test_montecarlo_rows_are_the_engines_runs_and_reproducible(tmp_path: Path) -> None:
    base = _base()
    draws = load_draws(default_draws_path())
    rows, summary = run_montecarlo(
        base, tmp_path / "a", draws=draws, runs=4, seed=11, laws=LAWS, jobs=2, plots=True
    )
    assert len(rows) == 8 and summary["laws"]["pid"]["runs"] == 4
    for name in ("runs.parquet", "summary.json", "rmse_hist.png", "rmse_vs_params.png"):
        assert (tmp_path / "a" / name).exists(), name
    row = next(r for r in rows if r["run_id"] == 2 and r["law"] == "ofnbsmc")
    params = {k.removeprefix("param:"): v for k, v in row.items() if k.startswith("param:")}
    direct = simulate(base.replace({**params, "controller.law": "ofnbsmc"})).metrics()
    assert row["rmse_deg"] == direct["rmse_deg"] and row["max_abs_u_v"] == direct["max_abs_u_v"]
    run_montecarlo(base, tmp_path / "b", draws=draws, runs=4, seed=11, laws=LAWS, jobs=1,
                   plots=False)  # fmt: skip
    pd.testing.assert_frame_equal(_frame(tmp_path / "a"), _frame(tmp_path / "b"))
    run_montecarlo(base, tmp_path / "c", draws=draws, runs=4, seed=11, laws=LAWS, only=[2],
                   plots=False)  # fmt: skip
    alone = _frame(tmp_path / "c")
    pd.testing.assert_frame_equal(
        alone, _frame(tmp_path / "a").query("run_id == 2").reset_index(drop=True)
    )


def test_a_killed_study_resumes_where_it_stopped(tmp_path: Path) -> None:
    RUNS = 40  # noqa: N806
    out = tmp_path / "mc"
    # runs long and many enough that the kill lands mid-study however fast the machine
    cmd = [sys.executable, "-m", "ehs_sim.cli.main", "montecarlo", "--runs", str(RUNS), "--seed",
           "5", "--duration", "2", "--law", "pid", "--jobs", "1", "--out", str(out), "--quiet",
           "--no-plots"]  # fmt: skip
    proc = subprocess.Popen(cmd, start_new_session=True)
    log = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (
        not log.exists() or len(log.read_text().splitlines()) < 3
    ):
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = len(log.read_text().splitlines())
    assert 3 <= first < RUNS and not (out / "runs.parquet").exists()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    df = pd.read_parquet(out / "runs.parquet")
    assert sorted(df["run_id"]) == list(range(RUNS))  # each once: the finished ones not again
    assert len(log.read_text().splitlines()) == RUNS
    subprocess.run([*cmd[:-4], "--out", str(tmp_path / "fresh"), "--quiet", "--no-plots"],
                   check=True, timeout=300)  # fmt: skip
    pd.testing.assert_frame_equal(_frame(out), _frame(tmp_path / "fresh"))


def test_the_dask_cluster_gives_the_rows_of_the_local_pool(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    base = _base(0.2)
    draws = load_draws(default_draws_path())
    run_montecarlo(base, tmp_path / "local", draws=draws, runs=4, seed=2, laws=LAWS, jobs=2,
                   plots=False)  # fmt: skip
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
        host="127.0.0.1",
    ) as cluster:  # fmt: skip
        run_montecarlo(base, tmp_path / "dask", draws=draws, runs=4, seed=2, laws=LAWS,
                       scheduler=cluster.scheduler_address, plots=False)  # fmt: skip
    pd.testing.assert_frame_equal(_frame(tmp_path / "local"), _frame(tmp_path / "dask"))


def test_sweep_grids_and_heat_map(tmp_path: Path) -> None:
    key, values = parse_sweep("controller.bsmc.k=100:400:3")
    assert key == "controller.bsmc.k" and values == [100.0, 250.0, 400.0]
    assert parse_sweep("plant.noise.power=1e-15:1e-11:5:log")[1] == pytest.approx(
        [1e-15, 1e-14, 1e-13, 1e-12, 1e-11]
    )
    assert parse_sweep("controller.pid.kp=500,1000")[1] == [500.0, 1000.0]
    for bad in ("controller.bsmc.k", "nope.k=1:2:3", "controller.bsmc.k=1:2", "plant.beta=-1,2"):
        with pytest.raises(ConfigError):
            parse_sweep(bad)
    grids = [("controller.pid.kp", [500.0, 2000.0]), ("controller.pid.kd", [0.0, 0.02])]
    rows, summary = run_sweep(_base(), tmp_path, grids=grids, laws=["pid"], jobs=2)
    assert (tmp_path / "sweep.png").exists() and len(rows) == 4
    cells = {(r["param:controller.pid.kp"], r["param:controller.pid.kd"]) for r in rows}
    assert cells == {(500.0, 0.0), (500.0, 0.02), (2000.0, 0.0), (2000.0, 0.02)}
    assert summary["grid"]["controller.pid.kp"] == [500.0, 2000.0]


def test_summary_quantiles_worst_cases_and_the_papers_order() -> None:
    laws = ["pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc"]

    def row(run, law, rmse, stable=True):
        return {"run_id": run, "law": law, "rmse_deg": rmse, "stable": stable, "t_end_s": 1.0}

    rows = [row(0, "pid", 4.0), row(0, "eso-bsmc", 3.0), row(0, "dual-eso-bsmc", 2.0),
            row(0, "ofnbsmc", 1.0),  # the paper's order holds
            row(1, "pid", 4.0), row(1, "eso-bsmc", 1.0), row(1, "dual-eso-bsmc", 2.0),
            row(1, "ofnbsmc", 0.5),  # C2 beats C3: it does not
            row(2, "pid", 4.0), row(2, "eso-bsmc", 3.0), row(2, "dual-eso-bsmc", 2.0),
            row(2, "ofnbsmc", math.nan, stable=False)]  # fmt: skip
    s = summarize(rows, laws)
    assert s["paper_order"] == {
        "claim": s["paper_order"]["claim"], "draws": 3, "held": 1, "share": pytest.approx(1 / 3)
    }  # fmt: skip
    c4 = s["laws"]["ofnbsmc"]
    assert c4["runs"] == 3 and c4["stable"] == 2 and c4["stability_rate"] == pytest.approx(2 / 3)
    assert c4["worst"][0]["run_id"] == 2 and not c4["worst"][0]["stable"]
    assert c4["rmse_deg"]["p50"] == pytest.approx(0.75) and c4["rmse_deg"]["max"] == 1.0


def test_a_changed_setting_runs_again_instead_of_reusing_old_rows(tmp_path: Path) -> None:
    draws = load_draws(default_draws_path())
    rows, _ = run_montecarlo(_base(0.3), tmp_path, draws=draws, runs=2, seed=1, laws=["pid"],
                             jobs=1, plots=False)  # fmt: skip
    assert [r["t_end_s"] for r in rows] == pytest.approx([0.3, 0.3])
    rows, _ = run_montecarlo(_base(0.4), tmp_path, draws=draws, runs=2, seed=1, laws=["pid"],
                             jobs=1, plots=False)  # fmt: skip
    assert [r["t_end_s"] for r in rows] == pytest.approx([0.4, 0.4])
    assert len(pd.read_parquet(tmp_path / "runs.parquet")) == 2


def test_the_draws_files_settings_are_the_studys_defaults_under_params_and_set(tmp_path):
    """``settings:`` of the draws file over the schema's defaults; a ``--params`` file and
    ``--set`` override them; a bad key is named with the file."""
    import argparse

    from ehs_control.core.errors import ConfigError
    from ehs_control.core.params import defaults
    from ehs_sim.cli.studies import _study_config
    from ehs_sim.studies.montecarlo import default_draws_path, load_settings

    base = load_settings(default_draws_path())
    assert base["plant"]["integrator.error_tol"] == 1e-7
    assert defaults()["plant"]["integrator.error_tol"] == 3e-9  # a single run keeps its own

    def cfg(params=(), overrides=()):
        args = argparse.Namespace(params=list(params), overrides=list(overrides), duration=0.5)
        return _study_config(args, base)

    assert cfg()["plant"]["integrator.error_tol"] == 1e-7
    assert cfg()["run"]["duration"] == 0.5
    assert cfg(overrides=["plant.integrator.error_tol=0"])["plant"]["integrator.error_tol"] == 0
    own = tmp_path / "mine.yaml"
    own.write_text("plant:\n  ros__parameters:\n    integrator:\n      error_tol: 2.0e-9\n")
    assert cfg(params=[own])["plant"]["integrator.error_tol"] == 2e-9
    bad = tmp_path / "draws.yaml"
    bad.write_text("settings:\n  plant.integrator.eror_tol: 1.0\ndraws: {}\n")
    with pytest.raises(ConfigError, match=r"draws\.yaml: settings: .*eror_tol"):
        load_settings(bad)


def test_a_sweep_starts_from_the_studies_settings_and_writes_them(tmp_path: Path) -> None:
    """``ehs sweep`` takes the shipped draws file's ``settings:`` (as montecarlo and tune do),
    ``--set`` over them, and every study leaves its base configuration in ``params.yaml``."""
    from ehs_sim.cli.main import main

    common = ["sweep", "--param", "controller.pid.kp=500,1000", "--law", "pid",
              "--duration", "0.05", "--jobs", "1", "--no-plots", "--quiet"]  # fmt: skip
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    cfg = load_config([tmp_path / "a" / "params.yaml"], [])
    assert cfg["plant"]["integrator.error_tol"] == 1e-7
    assert cfg["run"]["duration"] == 0.05
    assert len(pd.read_parquet(tmp_path / "a" / "runs.parquet")) == 2
    own = ["--set", "plant.integrator.error_tol=3e-9", "--out", str(tmp_path / "b")]
    assert main([*common, *own]) == 0
    cfg = load_config([tmp_path / "b" / "params.yaml"], [])
    assert cfg["plant"]["integrator.error_tol"] == 3e-9


def test_traces_keep_every_nth_tick_of_each_run_and_resume_fills_them_in(tmp_path: Path) -> None:
    """``--traces N``: each run's columns at every N-th tick, equal to ``ehs simulate``'s own
    record there; a study first run without traces gets them when run again with them, its
    rows replaced, not doubled."""
    base = _base()
    draws = load_draws(default_draws_path())
    kw = dict(draws=draws, runs=2, seed=3, laws=["pid", "ofnbsmc"], jobs=1, plots=False)
    rows, _ = run_montecarlo(base, tmp_path, **kw)
    assert not (tmp_path / "traces").exists()
    rows2, summary = run_montecarlo(base, tmp_path, **{**kw, "plots": True}, traces=50)
    assert summary["traces_every"] == 50 and len(rows2) == 4
    assert (tmp_path / "worst.png").exists()  # each law's worst and median run
    assert [r["rmse_deg"] for r in rows2] == [r["rmse_deg"] for r in rows]
    table = pd.read_parquet(tmp_path / "traces" / "run-000001.parquet")
    assert set(table["law"]) == {"pid", "ofnbsmc"}
    c4 = table[table["law"] == "ofnbsmc"]
    task = montecarlo_tasks(base, draws, 2, 3, ["ofnbsmc"])[1]
    full = simulate(base.replace({**task.overrides, "controller.law": "ofnbsmc"})).columns()
    n = full["t"].size
    assert len(c4) == (n + 49) // 50
    for name in ("t", "phi", "y_meas", "u", "x2h", "w00"):
        np.testing.assert_array_equal(c4[name].to_numpy(), full[name][::50], err_msg=name)
    assert table[table["law"] == "pid"]["w00"].isna().all()  # C4's weights only
    assert len(read_rows(tmp_path / "runs.jsonl")) == 8  # the first rows, then the re-run's
    assert len(pd.read_parquet(tmp_path / "runs.parquet")) == 4


def test_traces_of_another_interval_or_other_settings_are_made_again(tmp_path: Path) -> None:
    """A trace file counts only for the task and interval that wrote it (tagged in its
    metadata): asked at another interval, or left by a study of other settings in the same
    directory, it is made again."""
    from ehs_sim.studies.runner import has_traces, task_key, trace_path

    base = _base(0.2)
    kw = dict(draws=load_draws(default_draws_path()), runs=1, seed=3, laws=["pid"], jobs=1,
              plots=False)  # fmt: skip
    path = trace_path(tmp_path, 0)
    run_montecarlo(base, tmp_path, **kw, traces=50)
    assert len(pd.read_parquet(path)) == 2001 // 50 + 1
    run_montecarlo(base, tmp_path, **kw, traces=10)
    assert len(pd.read_parquet(path)) == 2001 // 10 + 1
    other = base.replace({"controller.pid.kp": 900.0})
    run_montecarlo(other, tmp_path, **kw, traces=10)  # writes its own trace over it
    rows, _ = run_montecarlo(base, tmp_path, **kw, traces=10)  # base again: made again
    task = montecarlo_tasks(base, kw["draws"], 1, 3, ["pid"])[0]
    assert has_traces(path, task_key(base, task), 10)
    assert not has_traces(path, task_key(other, task), 10)
    u = simulate(base.replace({**task.overrides, "controller.law": "pid"})).u[::10]
    np.testing.assert_array_equal(pd.read_parquet(path)["u"].to_numpy(), u)


def test_resume_keeps_every_task_that_shares_its_settings(tmp_path: Path) -> None:
    """Two cells of a sweep with the same value are two tasks of one key: both rows come back
    on resume (de-duplication is per run id, key and law)."""
    grids = [("controller.pid.kp", [500.0, 500.0])]
    kw = dict(grids=grids, laws=["pid"], jobs=1, plots=False)
    first, _ = run_sweep(_base(0.05), tmp_path, **kw)
    again, _ = run_sweep(_base(0.05), tmp_path, **kw)
    assert len(first) == len(again) == 2
    assert len(read_rows(tmp_path / "runs.jsonl")) == 2  # nothing ran twice
