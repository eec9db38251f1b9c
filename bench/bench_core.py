"""Core speed: closed-loop ticks per second and controller step time for each law.

Prints figures; asserts nothing (a shared machine cannot promise a speed). Run:

    python bench/bench_core.py [--duration 5] [--steps 200000]

Targets (issue 2): C4 controller step median <= 10 us; `ehs reproduce` <= 20 s wall.
"fixed substeps" is the closed loop without the plant's error control
(``plant.integrator.error_tol=0``); "control cost" the time error control adds (issue 13: <= 15 %).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from ehs_control.core.laws import Controller
from ehs_control.core.params import LAW_NAMES, load_config
from ehs_control.core.trajectories import trajectory_from_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.plant import Plant


def step_times(law: str, steps: int) -> np.ndarray:
    """Wall time [us] of each Controller.step call, in a realistic closed loop."""
    cfg = load_config([], [f"controller.law={law}"])
    traj = trajectory_from_config(cfg["trajectory"])
    ctl = Controller(cfg["controller"], traj.peak_speed())
    plant = Plant(cfg["plant"])
    h = plant.period
    refs = traj.sample(np.arange(steps) * h)
    out = np.empty(steps)
    clock = time.perf_counter_ns
    for k in range(steps):
        truth = plant.truth()
        t0 = clock()
        u = ctl.step(k * h, plant.x[0], refs[k], truth)
        out[k] = clock() - t0
        plant.step(u)
    return out / 1e3


def plant_only_rate() -> float:
    """The machine's baseline: open-loop plant ticks/s (5 V, 2 s, no noise), compiled path.

    Timing figures of other benches are printed next to it, so that runs on different machines
    (2-3x apart for the same kind) can be compared. Fixed substeps (no error control), so the
    figure means what it meant before error control existed."""
    cfg = load_config(
        [], ["run.duration=2.0", "plant.noise.enabled=false", "plant.integrator.error_tol=0"]
    )
    profile = (np.array([0.0]), np.array([5.0]))
    simulate(cfg.replace({"run.duration": 0.01}), voltage_profile=profile)  # load the kernels
    t0 = time.perf_counter()
    run = simulate(cfg, voltage_profile=profile)
    return run.t.size / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per law")
    ap.add_argument("--steps", type=int, default=100_000, help="controller steps timed per law")
    ap.add_argument(
        "--baseline-only", action="store_true", help="print only the plant-only baseline"
    )
    args = ap.parse_args()
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    simulate(load_config([], ["run.duration=0.01"]))  # compile / load the cache
    if args.baseline_only:
        print(f"plant only (open loop, 5 V): {plant_only_rate():,.0f} ticks/s")
        return
    print(
        f"{'law':15s} {'loop ticks/s':>13s} {'RTF@10kHz':>10s} {'step p50 us':>12s} "
        f"{'step p99 us':>12s} {'step max us':>12s} {'fixed substeps':>15s} {'control cost':>13s}"
    )
    for law in LAW_NAMES:
        cfg = load_config([], [f"controller.law={law}", f"run.duration={args.duration}"])
        t0 = time.perf_counter()
        run = simulate(cfg)
        rate = run.t.size / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        fixed = simulate(cfg.replace({"plant.integrator.error_tol": 0.0}))
        fixed_rate = fixed.t.size / (time.perf_counter() - t0)
        st = step_times(law, args.steps)
        print(
            f"{law:15s} {rate:13,.0f} {rate / 1e4:10.1f} {np.median(st):12.2f} "
            f"{np.percentile(st, 99):12.2f} {st.max():12.1f} {fixed_rate:15,.0f} "
            f"{fixed_rate / rate - 1.0:+13.1%}"
        )
    print(f"plant only (open loop, 5 V): {plant_only_rate():,.0f} ticks/s")


if __name__ == "__main__":
    main()
