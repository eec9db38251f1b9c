"""``ehs rerun``: a law fed offline with a log's measurements and references.

Every tick of the log, the chosen law (:class:`ehs_control.core.laws.Controller`, the object
the controller node runs) gets the recorded angle and reference; what it commands is set next
to what was commanded. This is the way to try a new law on data recorded from hardware.

The comparison is open loop: the recorded angles came from the loop the recorded law closed,
and the rerun's commands act on nothing. Rerunning the recorded law with its recorded settings
reproduces the recorded commands exactly (lockstep logs); for another law, the difference says
what it would have done on this data, not how its own loop would have behaved.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.laws import ESTIMATE_NAMES, Controller
from ehs_sim.core.engine import RunResult

__all__ = ["RerunResult", "rerun", "write_rerun"]


@dataclass
class RerunResult:
    """The log's run and the rerun law's commands on its ticks."""

    run: RunResult
    law: str
    u: np.ndarray  # [V] what the rerun law commands at each tick
    est: np.ndarray  # its estimates

    def summary(self) -> dict[str, Any]:
        d = self.u - self.run.u
        ok = np.isfinite(d)
        return {
            "recorded_law": self.run.law,
            "rerun_law": self.law,
            "ticks": int(self.u.size),
            "compared_ticks": int(ok.sum()),
            "rms_difference_v": float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else None,
            "max_abs_difference_v": float(np.max(np.abs(d[ok]))) if ok.any() else None,
            "identical": bool(ok.all() and np.array_equal(self.u, self.run.u)),
            "max_abs_u_recorded_v": float(np.nanmax(np.abs(self.run.u))),
            "max_abs_u_rerun_v": float(np.nanmax(np.abs(self.u))),
        }


def rerun(run: RunResult, law: str | None = None) -> RerunResult:
    """Step ``law`` (default: the recorded one) over the ticks of ``run``.

    The controller section is the run's (from the log, under the user's overrides) with
    ``law`` replaced. A tick without a measurement holds the previous one. ``model-bsc``
    needs the simulated truth, which only simulation logs carry.
    """
    cfg = run.config.replace({"controller.law": law}) if law else run.config
    name = cfg["controller"]["law"]
    traj_peak = _peak_speed(run)
    controller = Controller(cfg["controller"], traj_peak)
    n = run.t.size
    truth = np.column_stack([run.x, run.ct, run.tau_load]) if controller.needs_truth else None
    if truth is not None and not np.all(np.isfinite(truth)):
        raise EhsError("model-bsc needs the simulated truth (/ehs/sim/truth), which this log lacks")
    u = np.full(n, np.nan)
    est = np.full((n, len(ESTIMATE_NAMES)), np.nan)
    y_last = np.nan
    for k in range(n):
        y = run.y_meas[k]
        if np.isfinite(y):
            y_last = y
        if not np.isfinite(y_last) or not np.all(np.isfinite(run.ref[k])):
            continue
        u[k] = controller.step(run.t[k], y_last, run.ref[k], None if truth is None else truth[k])
        est[k] = controller.estimates
    return RerunResult(run, name, u, est)


def _peak_speed(run: RunResult) -> float:
    from ehs_control.core.trajectories import trajectory_from_config

    return trajectory_from_config(run.config["trajectory"]).peak_speed()


def write_rerun(
    res: RerunResult,
    out_dir: Path,
    plots: bool = True,
    every: int = 1,
    extra: dict[str, Any] | None = None,
) -> dict:
    """``rerun.csv`` (t, y_meas, yd, u_recorded, u_rerun, rerun estimates), ``summary.json``
    (with ``extra`` entries, e.g. what reading the log found), and ``rerun.png``; returns the
    summary."""
    from ehs_sim.output.writers import write_csv, write_json

    out_dir.mkdir(parents=True, exist_ok=True)
    cols = {
        "t": res.run.t,
        "y_meas": res.run.y_meas,
        "yd": res.run.ref[:, 0],
        "u_recorded": res.run.u,
        "u_rerun": res.u,
    }
    for i, name in enumerate(ESTIMATE_NAMES):
        if np.isfinite(res.est[:, i]).any():
            cols[f"rerun_{name}"] = res.est[:, i]
    write_csv(out_dir / "rerun.csv", cols, every)
    summary = res.summary() | (extra or {})
    write_json(out_dir / "summary.json", summary)
    if plots:
        from ehs_sim.output.plots import plot_rerun

        plot_rerun(res, out_dir / "rerun.png")
    return summary
