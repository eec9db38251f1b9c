"""``ehs sweep``: each law on a grid of one or two parameters: ``--param
plant.inertia=0.1:0.4:7`` (linspace), ``...=1e-15:1e-11:5:log`` (log-spaced) or
``...=0.1,0.2,0.4`` (values). The outputs are Monte Carlo's (:mod:`ehs_sim.studies.montecarlo`:
``runs.parquet``, ``summary.json``) with ``sweep.png``: lines for one parameter, heat maps for
two.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import SCHEMA, Config, validate_value
from ehs_sim.output.writers import write_json
from ehs_sim.studies.montecarlo import pyplot, summarize
from ehs_sim.studies.runner import Task, run_batch, write_parquet

__all__ = ["parse_sweep", "run_sweep", "sweep_tasks"]


def parse_sweep(text: str, max_points: int | None = None) -> tuple[str, list[Any]]:
    """``KEY=LO:HI:N[:log]`` or ``KEY=v1,v2,...`` -> (key, values), values range-checked;
    ConfigError if N exceeds ``max_points`` (checked before the grid is made)."""
    key, sep, spec = text.partition("=")
    section, _, name = key.partition(".")
    if not sep or section not in SCHEMA or name not in SCHEMA[section]:
        raise ConfigError(f"--param {text!r}: KEY=LO:HI:N[:log] or KEY=v1,v2 with a schema key")
    try:
        if ":" in spec:
            parts = spec.split(":")
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            log = len(parts) == 4 and parts[3] == "log"
            if n < 1 or len(parts) > 4 or (len(parts) == 4 and not log) or (log and lo <= 0):
                raise ValueError
        else:
            values: list[Any] = [float(v) for v in spec.split(",")]
            n = 0
    except (ValueError, IndexError):
        raise ConfigError(f"--param {text!r}: KEY=LO:HI:N[:log] or KEY=v1,v2,...") from None
    points = n or len(values)
    if max_points is not None and points > max_points:
        raise ConfigError(
            f"--param {text!r}: {points} grid points, more than the {max_points} runs the study "
            "may plan (--max-runs, and the memory available)"
        )
    if n:
        grid = np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n)
        values = [float(v) for v in grid]
    if SCHEMA[section][name].kind == "int":
        values = [int(round(v)) for v in values]
    try:
        return key, [validate_value(section, name, v) for v in values]
    except ConfigError as err:
        raise ConfigError(f"--param {text!r}: {err}") from None


def sweep_tasks(grids: Sequence[tuple[str, list[Any]]], laws: Sequence[str]) -> list[Task]:
    """The product of one or two grids; run ids in row-major order."""
    keys = [k for k, _ in grids]
    combos = itertools.product(*(v for _, v in grids))
    return [
        Task(i, dict(zip(keys, combo, strict=True)), tuple(laws), {"cell": i})
        for i, combo in enumerate(combos)
    ]


def run_sweep(
    base: Config, out_dir: Path, *, grids: Sequence[tuple[str, list[Any]]], laws: Sequence[str],
    jobs: int | None = None, scheduler: str | None = None, plots: bool = True,
    progress: Callable[[int, int], None] | None = None, traces: int = 0,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:  # fmt: skip
    """The sweep; writes runs.parquet, summary.json and a line plot or heat map (``traces``:
    see :func:`~ehs_sim.studies.runner.run_batch`)."""
    if not 1 <= len(grids) <= 2:
        raise ConfigError("ehs sweep: one or two --param grids")
    tasks = sweep_tasks(grids, laws)
    rows = run_batch(
        base, tasks, out_dir, jobs=jobs, scheduler=scheduler, progress=progress, traces=traces
    )
    summary = summarize(rows, laws)
    summary |= {"study": "sweep", "grid": {k: v for k, v in grids}, "traces_every": traces,
                "duration_s": float(base["run"]["duration"])}  # fmt: skip
    write_parquet(rows, out_dir / "runs.parquet")
    write_json(out_dir / "summary.json", summary)
    if plots:
        _plot_sweep(rows, laws, grids, out_dir / "sweep.png")
    return rows, summary


def _plot_sweep(rows: list[dict], laws: Sequence[str], grids, path: Path) -> None:
    plt = pyplot()
    if len(grids) == 1:
        key, values = grids[0]
        fig, ax = plt.subplots(figsize=(7, 4.2))
        for law in laws:
            pts = sorted((r for r in rows if r["law"] == law), key=lambda r: r["run_id"])
            y = [r["rmse_deg"] if r["stable"] else math.nan for r in pts]
            ax.plot(values, y, "o-", label=law)
        ax.set_xlabel(key)
        ax.set_ylabel("RMSE of e1 [deg] (gaps: unstable)")
        ax.set_yscale("log")
        if min(values) > 0 and max(values) / min(values) > 50:
            ax.set_xscale("log")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    else:
        (kx, vx), (ky, vy) = grids
        fig, axes = plt.subplots(1, len(laws), figsize=(4.6 * len(laws), 4), squeeze=False)
        for ax, law in zip(axes[0], laws, strict=True):
            z = np.full((len(vx), len(vy)), np.nan)
            for r in rows:
                if r["law"] == law and r["stable"]:
                    i, j = divmod(r["run_id"], len(vy))
                    z[i, j] = r["rmse_deg"]
            with np.errstate(divide="ignore", invalid="ignore"):
                im = ax.imshow(np.log10(z).T, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(vx)), [f"{v:.3g}" for v in vx], rotation=45, fontsize=7)
            ax.set_yticks(range(len(vy)), [f"{v:.3g}" for v in vy], fontsize=7)
            ax.set_xlabel(kx, fontsize=8)
            ax.set_ylabel(ky, fontsize=8)
            ax.set_title(f"{law}: log10 RMSE [deg] (blank: unstable)", fontsize=9)
            fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
