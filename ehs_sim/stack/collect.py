"""The records of a three-process run joined by tick into one
:class:`~ehs_sim.core.engine.RunResult` (``plant.npz`` and ``controller.npz``), with the nodes'
counters for ``metrics.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.laws import ESTIMATE_NAMES, N_ESTIMATES
from ehs_control.core.model import active_torque
from ehs_control.core.params import Config
from ehs_control.core.trajectories import trajectory_from_config
from ehs_control.ros.contract import DRIVER_STATES
from ehs_control.ros.record import load_record
from ehs_sim.core.engine import RunResult
from ehs_sim.core.plant import Plant
from ehs_sim.core.verdict import stack_evidence

__all__ = ["collect"]


def collect(config: Config, out_dir: Path, mode: str) -> tuple[RunResult, dict[str, Any]]:
    """Join ``plant.npz`` and ``controller.npz`` by tick into a :class:`RunResult`.

    Lockstep: both records hold the same ticks; the reference and the estimates come from the
    controller's record. Wall clock: the plant's ticks are the time base; the reference is
    evaluated at the plant's stamps and the controller's estimates are held (ZOH) between its
    ticks.
    """
    try:
        p, pmeta = load_record(out_dir / "plant.npz")
    except (OSError, ValueError, KeyError) as err:
        raise EhsError(f"no usable plant record in {out_dir}: {err}") from err
    try:
        c, cmeta = load_record(out_dir / "controller.npz")
    except (OSError, ValueError, KeyError):
        c, cmeta = None, {}
    plant = Plant(config["plant"])
    n = p["tick"].size
    if n == 0:
        raise EhsError(
            f"the plant in {out_dir} ran no tick (was it ever armed? see {out_dir}/logs/plant.log)"
        )
    k = p["tick"].astype(np.int64)
    t = k * plant.period
    x = np.column_stack([p[f] for f in ("phi", "w", "p1", "p2")])
    traj = trajectory_from_config(config["trajectory"])
    est = np.full((n, N_ESTIMATES), np.nan)
    nodes = {"plant": pmeta.get("counters", {}), "controller": cmeta.get("counters", {})}
    nodes["plant_complete"] = bool(pmeta.get("complete", False))  # ran its ticks, or stopped
    if mode == "sim" and c is not None:
        index = {int(tick): i for i, tick in enumerate(c["tick"].astype(np.int64))}
        rows = np.array([index.get(int(tick), -1) for tick in k])
        missing = int(np.sum(rows < 0))
        nodes["unmatched_ticks"] = missing
        ref = np.full((n, 4), np.nan)
        ok = rows >= 0
        ref[ok] = np.column_stack([c[f] for f in ("yd", "yd_dot", "yd_ddot", "yd_dddot")])[rows[ok]]
        est[ok] = np.column_stack([c[f] for f in ESTIMATE_NAMES])[rows[ok]]
    else:
        start = cmeta.get("reference_start_ns") or (int(p["stamp_ns"][0]) if n else 0)
        ref = traj.sample((p["stamp_ns"] - start) / 1e9) if n else np.zeros((0, 4))
        if c is not None and c["tick"].size:
            j = np.searchsorted(c["stamp_ns"], p["stamp_ns"], side="right") - 1
            ok = j >= 0
            est[ok] = np.column_stack([c[f] for f in ESTIMATE_NAMES])[j[ok]]
    windows = plant.scenario.windows(
        float(config["run"]["duration"]), config["run"]["metrics.transient"]
    )
    result = RunResult(
        law=config["controller"]["law"],
        trajectory=traj.describe() | {"kind": config["trajectory"]["kind"]},
        t=t,
        x=x,
        y_meas=p["y_meas"],
        ref=ref,
        u=p["u"],
        est=est,
        ct=p["ct"],
        tau_load=p["tau_load"],
        x3=active_torque(x[:, 2], x[:, 3], plant.pp),
        windows=windows,
        config=config,
        stopped_early=pmeta.get("stopped_early"),
        wall_time_s=float(pmeta.get("wall_time_s", 0.0)),
    )
    result.loop = stack_evidence(
        mode, p, c, nodes["plant"], nodes["controller"], DRIVER_STATES.index("armed"),
        round(plant.period * 1e9),
    )  # fmt: skip
    if not pmeta.get("complete", False) and result.stopped_early is None:
        result.stopped_early = f"the plant stopped after {n} of {pmeta.get('n_ticks')} ticks"
    wall = float(pmeta.get("loop_wall_s", 0.0))
    nodes["ticks_per_s"] = (n - 1) / wall if wall > 0 and n > 1 else 0.0
    nodes["real_time_factor"] = nodes["ticks_per_s"] * plant.period
    return result, nodes
