"""Core speed: closed-loop ticks per second, its per-tick split and controller step time per law.

Prints figures; asserts nothing (a shared machine cannot promise a speed). Run:

    python bench/bench_core.py [--duration 5] [--steps 200000]

Targets: C4 controller step median <= 10 us (issue 2); C4 closed loop >= 1,000,000 ticks/s
(issue 29). "split" is one closed-loop tick taken apart: ``plant`` = the plant kernel alone
replaying the run's recorded (u, Ct, tau) from its start state, ``law`` = ``controller_step``
alone replaying the run's recorded measurement and reference, ``rest`` = the closed loop's
tick minus both (the engine's loop, recording, reference and noise preparation). Every figure
is the best of ``REPEATS`` runs. The baseline line (``--baseline-only``) is unchanged: the
former integrator with fixed substeps, open loop.
"sdirk3 ticks/s" is the same closed loop with the former integrator
(``plant.integrator.method=sdirk3``), printed beside as the baseline of issue 29.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from ehs_control.core.jit import njit
from ehs_control.core.laws import RBF_WORK_SHAPE, Controller, controller_step
from ehs_control.core.params import LAW_NAMES, load_config
from ehs_control.core.trajectories import trajectory_from_config
from ehs_sim.core.engine import RunResult, simulate
from ehs_sim.core.plant import N_STATES, WORK_ROWS, Plant, plant_step

REPEATS = 3  # closed-loop runs and replays timed per law (the best one counts)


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


@njit
def _plant_replay(x, u, ct, tau, pp, h, substeps, tol, err_tol, max_substeps, method) -> float:
    """The plant kernel over the recorded periods (returns the final angle)."""
    work = np.zeros((WORK_ROWS, N_STATES))
    jac = np.zeros((N_STATES, N_STATES))
    for k in range(u.size):
        plant_step(
            x, u[k], ct[k], tau[k], pp, h, substeps, tol, err_tol, max_substeps, work, jac, method
        )
    return x[0]


@njit
def _law_replay(cp, pp, centres, xs, ys, refs, truths, est) -> float:
    """``controller_step`` over the recorded measurements (returns the sum of the outputs)."""
    rbf_work = np.zeros(RBF_WORK_SHAPE)
    acc = 0.0
    for k in range(ys.size):
        acc += controller_step(
            cp, pp, centres, xs, ys[k], refs[k], truths[k], est, rbf_work, math.nan
        )
    return acc


def _best(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    """The shortest wall time [s] of ``repeats`` calls of ``fn`` (a shared machine's load only
    ever adds time)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def split(cfg, run: RunResult) -> tuple[float, float]:
    """(plant, law) time per tick [us] of ``run`` replayed kernel by kernel (module docstring)."""
    plant = Plant(cfg["plant"])
    u, ct, tau = (np.ascontiguousarray(a) for a in (run.u, run.ct, run.tau_load))
    args = (plant.pp, plant.period, plant.substeps, plant.tol, plant.err_tol)
    args += (plant.max_substeps, plant.method)
    _plant_replay(plant.initial.copy(), u[:10], ct[:10], tau[:10], *args)  # compile
    t_plant = _best(lambda: _plant_replay(plant.initial.copy(), u, ct, tau, *args))
    traj = trajectory_from_config(cfg["trajectory"])
    truths = np.ascontiguousarray(np.column_stack((run.x, run.ct, run.tau_load)))
    ys, refs = np.ascontiguousarray(run.y_meas), np.ascontiguousarray(run.ref)

    def law(n: int) -> None:
        ctl = Controller(cfg["controller"], traj.peak_speed())
        est = ctl.estimates
        _law_replay(ctl.cp, ctl.pp, ctl.centres, ctl.xs, ys[:n], refs[:n], truths[:n], est)

    law(10)  # compile
    t_law = _best(lambda: law(ys.size))
    return t_plant / u.size * 1e6, t_law / ys.size * 1e6


def plant_only_rate() -> float:
    """The machine's baseline: open-loop plant ticks/s (5 V, 2 s, no noise), compiled path.

    Timing figures of other benches are printed next to it, so that runs on different machines
    (2-3x apart for the same kind) can be compared. The former integrator (sdirk3) with fixed
    substeps (no error control), so the figure means what it meant before either existed."""
    cfg = load_config(
        [],
        [
            "run.duration=2.0",
            "plant.noise.enabled=false",
            "plant.integrator.method=sdirk3",
            "plant.integrator.error_tol=0",
        ],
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
        f"{'law':15s} {'loop ticks/s':>13s} {'RTF@10kHz':>10s} {'tick us':>8s} "
        f"{'plant us':>9s} {'law us':>7s} {'rest us':>8s} {'step p50 us':>12s} "
        f"{'step p99 us':>12s} {'sdirk3 ticks/s':>15s}"
    )
    for law in LAW_NAMES:
        cfg = load_config([], [f"controller.law={law}", f"run.duration={args.duration}"])
        run = simulate(cfg)
        rate = run.t.size / _best(lambda: simulate(cfg))  # noqa: B023 (called right here)
        old = cfg.replace({"plant.integrator.method": "sdirk3"})
        old_rate = run.t.size / _best(lambda: simulate(old))  # noqa: B023
        plant_us, law_us = split(cfg, run)
        tick_us = 1e6 / rate
        st = step_times(law, args.steps)
        print(
            f"{law:15s} {rate:13,.0f} {rate / 1e4:10.1f} {tick_us:8.3f} {plant_us:9.3f} "
            f"{law_us:7.3f} {tick_us - plant_us - law_us:8.3f} {np.median(st):12.2f} "
            f"{np.percentile(st, 99):12.2f} {old_rate:15,.0f}"
        )
    print(f"plant only (open loop, 5 V): {plant_only_rate():,.0f} ticks/s")


if __name__ == "__main__":
    main()
