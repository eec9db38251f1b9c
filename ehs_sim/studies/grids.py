"""``ehs study noise|mismatch|rate``: every law over a grid of measurement noise, of plant
mismatch, or of control rates, on both of the paper's trajectories, in parallel.

- ``noise``: the measured angle's noise power from 1e-16 to 1e-11 rad^2 s (Simulink's band-
  limited white noise, ``plant.noise.power``; 1e-13 is a 16-bit-class encoder), noise off, and
  an absolute encoder's quantisation alone (``plant.noise.quantisation_bits`` 12-20, noise off).
- ``mismatch``: the plant's truth away from the controller's nominal model, each alone and all
  together: beta -30 %, J +50 %, leakage x2, viscous and Coulomb friction x2.
- ``rate``: the control period (plant step = control period, the pump's voltage held over it)
  at 10, 5, 2, 1 and 0.5 kHz, noise on and off: the picture to look at before choosing a bus.
  Each law runs with ``controller.discretisation`` as configured (``auto``: the paper's Euler
  form at 10 kHz, the exact one below; docs/rates.md).

Each cell is one 20 s offline run (``ehs simulate``'s engine) with the paper's gains; the
outputs are ``study.json`` (every cell's settings and metrics), ``study.csv`` (one row per
cell, pandas opens it) and ``study.png`` (RMSE per cell, unstable cells marked).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.core.params import LAW_NAMES, Config
from ehs_sim.output.writers import write_json
from ehs_sim.studies.runner import Task, run_batch

__all__ = ["NOISE_POWERS", "QUANTISATION_BITS", "RATES_HZ", "GRIDS", "grid", "run_grid"]

#: Noise powers of the noise study [rad^2 s]
NOISE_POWERS = (1e-16, 1e-15, 1e-14, 1e-13, 1e-12, 1e-11)
#: Encoder resolutions of the noise study's quantisation cells [bits over one turn]
QUANTISATION_BITS = (12, 14, 16, 18, 20)
#: The mismatch study: name -> {plant key: factor on its default}
MISMATCHES: dict[str, dict[str, float]] = {
    "nominal": {},
    "beta -30%": {"beta": 0.7},
    "J +50%": {"inertia": 1.5},
    "leakage x2": {"leak_coefficient": 2.0},
    "friction x2": {"viscous_friction": 2.0, "coulomb_friction": 2.0},
}
MISMATCHES["all together"] = {k: v for m in list(MISMATCHES.values()) for k, v in m.items()}
#: Control rates of the rate study [Hz]
RATES_HZ = (10000.0, 5000.0, 2000.0, 1000.0, 500.0)
GRIDS = ("noise", "mismatch", "rate")
TRAJECTORIES = ("low", "high")


def grid(study: str, base: Config) -> list[tuple[str, dict[str, Any]]]:
    """The cells' (label, overrides) of ``study`` (without law and trajectory)."""
    if study == "noise":
        powers = [
            (f"noise {p:.0e}", {"plant.noise.enabled": True, "plant.noise.power": p})
            for p in NOISE_POWERS
        ]
        encoders = [
            (f"{b}-bit encoder", {"plant.noise.enabled": False, "plant.noise.quantisation_bits": b})
            for b in QUANTISATION_BITS
        ]
        return [("noise off", {"plant.noise.enabled": False}), *powers, *encoders]
    if study == "mismatch":
        plant = base["plant"]
        return [
            (name, {f"plant.{k}": plant[k] * f for k, f in factors.items()})
            for name, factors in MISMATCHES.items()
        ]
    if study == "rate":
        return [
            (
                f"{rate / 1000:g} kHz{'' if noise else ', noise off'}",
                {
                    "plant.period": 1.0 / rate,
                    "controller.period": 1.0 / rate,
                    "plant.noise.enabled": noise,
                },
            )
            for noise in (True, False)
            for rate in RATES_HZ
        ]
    raise EhsError(f"unknown study {study!r} (known: {', '.join(GRIDS)})")


def run_grid(
    study: str,
    base: Config,
    out_dir: Path,
    *,
    laws: Sequence[str] = LAW_NAMES,
    jobs: int | None = None,
    plots: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every (cell, law, trajectory) of ``study`` on the batch runner
    (:mod:`ehs_sim.studies.runner`: resumable, ``runs.jsonl``); write study.json/.csv/.png."""
    cells = grid(study, base)
    pairs = [(label, ov, tj) for label, ov in cells for tj in TRAJECTORIES]
    tasks = [
        Task(i, {**ov, "trajectory.kind": tj}, tuple(laws), {"cell": label, "trajectory": tj})
        for i, (label, ov, tj) in enumerate(pairs)
    ]
    runs = run_batch(base, tasks, out_dir, jobs=jobs, progress=progress)
    settings = {t.run_id: {k: v for k, v in t.overrides.items() if k != "trajectory.kind"}
                for t in tasks}  # fmt: skip
    order = {law: i for i, law in enumerate(laws)}
    rows = [
        {"cell": r["cell"], "law": r["law"], "trajectory": r["trajectory"],
         "settings": settings[r["run_id"]], "stable": r["stable"],
         "valid": r.get("valid", r["stable"]), "verdict_reasons": r.get("verdict_reasons", ""),
         "stopped_early": r["stopped_early"] or None, "rmse_deg": _value(r["rmse_deg"]),
         "l2_e1_deg": _value(r["l2_e1_deg"]), "max_abs_e1_deg": _value(r["max_abs_e1_deg"]),
         "max_abs_u_v": _value(r["max_abs_u_v"])}
        for r in sorted(runs, key=lambda r: (r["run_id"], order[r["law"]]))
    ]  # fmt: skip
    write_json(out_dir / "study.json", {"study": study, "cells": rows})
    fields = ["cell", "law", "trajectory", "stable", "valid", "verdict_reasons", "rmse_deg",
              "l2_e1_deg", "max_abs_e1_deg", "max_abs_u_v", "stopped_early"]  # fmt: skip
    with (out_dir / "study.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    if plots:
        if study == "rate":
            _plot_rate(rows, dict(cells), laws, out_dir / "study.png")
        else:
            _plot(study, rows, [label for label, _ in cells], laws, out_dir / "study.png")
    return rows


def _value(x: float) -> float | None:
    """A metric for study.json: NaN (no value) as null."""
    return None if isinstance(x, float) and math.isnan(x) else x


def _plot(
    study: str, rows: list[dict[str, Any]], cells: list[str], laws: Sequence[str], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TRAJECTORIES), figsize=(12, 4.5), sharey=True)
    for ax, tj in zip(axes, TRAJECTORIES, strict=True):
        for law in laws:
            pts = [r for r in rows if r["law"] == law and r["trajectory"] == tj]
            x = [cells.index(r["cell"]) for r in pts]
            y = [r["rmse_deg"] if r["stable"] and r["rmse_deg"] else float("nan") for r in pts]
            (line,) = ax.semilogy(x, y, "o-", label=law)
            bad = [xi for xi, r in zip(x, pts, strict=True) if not r["stable"]]
            ax.plot(bad, [ax.get_ylim()[1]] * len(bad), "x", color=line.get_color(), ms=10)
        ax.set_xticks(range(len(cells)), cells, rotation=35, ha="right")
        ax.set_title(f"{study}, {tj} trajectory (x = unstable)")
    _finish(fig, axes, path)


def _finish(fig: Any, axes: Any, path: Path) -> None:
    """A study figure's common end: grids, the y label, the legend, saved at 110 dpi."""
    import matplotlib.pyplot as plt

    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMSE of e1 [deg]")
    axes[-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_rate(
    rows: list[dict[str, Any]], cells: dict[str, dict[str, Any]], laws: Sequence[str], path: Path
) -> None:
    """RMSE against the control rate (log-log), one colour per law, noise on solid and off
    dashed; an unstable cell is an x at the top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TRAJECTORIES), figsize=(12, 4.5), sharey=True)
    for ax, tj in zip(axes, TRAJECTORIES, strict=True):
        for i, law in enumerate(laws):
            colour = f"C{i}"
            for noise, style in ((True, "o-"), (False, "s--")):
                pts = sorted(
                    (1.0 / cells[r["cell"]]["controller.period"], r)
                    for r in rows
                    if r["law"] == law and r["trajectory"] == tj
                    and cells[r["cell"]]["plant.noise.enabled"] == noise
                )  # fmt: skip
                x = [f for f, _ in pts]
                y = [r["rmse_deg"] if r["stable"] and r["rmse_deg"] else math.nan for _, r in pts]
                label = law if noise else None
                ax.loglog(x, y, style, color=colour, label=label, ms=4, alpha=1.0 if noise else 0.6)
                bad = [f for f, r in pts if not r["stable"]]
                ax.plot(bad, [ax.get_ylim()[1]] * len(bad), "x", color=colour, ms=10)
        ax.invert_xaxis()
        ax.set_xlabel("control rate [Hz] (plant step = control period)")
        ax.set_title(f"rate, {tj} trajectory (solid noise on, dashed off; x = unstable)")
    _finish(fig, axes, path)
