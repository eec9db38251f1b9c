"""``ehs reproduce``: the paper's simulation study (Tables 4-5, Figures 3-10) from the core.

Runs C0-C4 on both trajectories, with measurement noise off and on, in parallel worker processes,
and writes ``report.md`` (tables side by side with the paper's, ratios, checks), ``tables.json``,
per-run ``metrics.json`` and the figures.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core import model
from ehs_control.core.params import Config
from ehs_sim.core.engine import simulate
from ehs_sim.core.verdict import ran
from ehs_sim.data.paper import ALL_LAWS, TRAJECTORIES, load_paper_tables
from ehs_sim.output.writers import write_json
from ehs_sim.report.reproduction import check_outcomes, report_text
from ehs_sim.studies.runner import pool_context

__all__ = ["reproduce"]

NOISE = {"noise-off": False, "noise-on": True}

TRACE_EVERY = 20

TRACE_COLUMNS = ("t", "u", "xe2h", "x3h", "xe1h", "f2h")


def _job(
    args: tuple[Config, str, str, str],
) -> tuple[tuple[str, str, str], dict[str, Any], dict[str, np.ndarray]]:
    base, noise, traj, law = args
    cfg = base.replace(
        {"controller.law": law, "trajectory.kind": traj, "plant.noise.enabled": NOISE[noise]}
    )
    result = simulate(cfg)
    cols = result.columns()
    trace = {k: cols[k][::TRACE_EVERY].copy() for k in TRACE_COLUMNS}
    trace["e1_deg"] = np.degrees(cols["phi"] - cols["yd"])[::TRACE_EVERY]
    trace["e2_deg_s"] = np.degrees(cols["w"] - cols["yd_dot"])[::TRACE_EVERY]
    # what the observers can estimate (docs/eso-study.md): the velocity channel's total
    # x3 + f2 + d2, and f2 + d2 (C4's f2h + xe1h), from this run's truth
    physical = model.physical_vector(cfg["plant"])
    f2d2 = model.f2(np.ascontiguousarray(cols["w"]), physical) + model.d2(
        np.ascontiguousarray(cols["phi"]), np.ascontiguousarray(cols["tau_load"]), physical
    )
    trace["f2d2"] = f2d2[::TRACE_EVERY]
    trace["acc_total"] = (cols["x3"] + f2d2)[::TRACE_EVERY]
    trace["f2h_xe1h"] = (cols["f2h"] + cols["xe1h"])[::TRACE_EVERY]
    return (noise, traj, law), result.metrics(), trace


def _plot(*args: Any, **kwargs: Any) -> list[Path]:
    from ehs_sim.report.figures import plot_reproduction  # matplotlib only in the workers that plot

    return plot_reproduction(*args, **kwargs)


def _plot_args(
    noise: str,
    results: dict[tuple[str, str, str], dict[str, Any]],
    traces: dict[tuple[str, str, str], dict[str, np.ndarray]],
    paper: dict[tuple[str, str], dict[str, Any]],
    out_dir: Path,
) -> list[tuple[str, tuple[Any, ...]]]:
    """(trajectory, :func:`_plot`'s arguments for its figures) of one noise setting (every
    trajectory's table in each: Fig. 10 shows them all)."""
    windows = results[(noise, TRAJECTORIES[0], ALL_LAWS[0])]["scenarios"]
    switches = [windows["S2"]["window_s"][0], windows["S3"]["window_s"][0]]
    tab = {(tj, law): results[(noise, tj, law)] for tj in TRAJECTORIES for law in ALL_LAWS}
    return [
        (tj, ({(tj, law): traces[(noise, tj, law)] for law in ALL_LAWS}, tab, paper,
              out_dir / "figures" / noise, switches))
        for tj in TRAJECTORIES
    ]  # fmt: skip


def reproduce(
    base: Config,
    out_dir: Path,
    *,
    jobs: int | None = None,
    noise_modes: Sequence[str] = ("noise-off", "noise-on"),
    figures: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run the study, write the report into ``out_dir`` and return the checks' verdicts."""
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    # Compile (or load the cached) kernels once in the parent; forked workers inherit them.
    simulate(base.replace({"run.duration": 0.01, "controller.law": "ofnbsmc"}))
    tasks = [(base, n, tj, law) for n in noise_modes for tj in TRAJECTORIES for law in ALL_LAWS]
    jobs = jobs or min(len(tasks), os.cpu_count() or 1)
    results: dict[tuple[str, str, str], dict[str, Any]] = {}
    traces: dict[tuple[str, str, str], dict[str, np.ndarray]] = {}
    paper = load_paper_tables()
    figs: list[Path] = []
    # an executor, not mp.Pool: a worker that dies fails the run (BrokenProcessPool) instead of
    # leaving its task unanswered for ever
    with ProcessPoolExecutor(max_workers=jobs, mp_context=pool_context()) as pool:
        futures = [pool.submit(_job, task) for task in tasks]
        # a noise setting's figures are drawn as soon as its runs are all in, one job per
        # trajectory (Fig. 10 with the last): the last setting's on both cores
        plots: dict[str, list[Any]] = {}
        for i, future in enumerate(as_completed(futures), 1):
            key, metrics, trace = future.result()
            results[key], traces[key] = metrics, trace
            run_dir = out_dir.joinpath("runs", *key)
            run_dir.mkdir(parents=True, exist_ok=True)
            write_json(run_dir / "metrics.json", metrics)
            noise = key[0]
            if figures and sum(k[0] == noise for k in results) == len(tasks) // len(noise_modes):
                plots[noise] = [
                    pool.submit(_plot, *args, bars=tj == TRAJECTORIES[-1])
                    for tj, args in _plot_args(noise, results, traces, paper, out_dir)
                ]
            if progress is not None:
                progress(i, len(tasks))
        for noise in noise_modes if figures else ():
            for job in plots[noise]:
                figs += job.result()
    checks = check_outcomes(results, paper, noise_modes)
    tables = {"/".join(k): v for k, v in sorted(results.items())}
    write_json(out_dir / "tables.json", {"runs": tables, "checks": checks})
    elapsed = time.perf_counter() - start
    (out_dir / "report.md").write_text(
        report_text(results, paper, checks, noise_modes, base, figs, out_dir, elapsed)
    )
    invalid = {
        "/".join(k): m["verdict_reasons"] for k, m in sorted(results.items()) if not m["valid"]
    }
    did_not_run = [k for k, m in sorted(results.items()) if not ran(m)]
    return {
        "checks": checks,
        "elapsed_s": elapsed,
        "invalid_runs": invalid,
        "did_not_run": ["/".join(k) for k in did_not_run],
    }
