"""Plant integrator accuracy against an independent stiff reference (scipy Radau, rtol 1e-10).

Open-loop voltage profiles the integrator was not tuned on (steps, a chirp, a random
piecewise-constant staircase) and a chattering closed-loop command recorded from C4, each held
per control period; the plant ODE is written out here from the spec (section 1), independently
of ``ehs_control.core.model`` and of the kernels. Prints, per profile and integrator, the max
angle error [rad] against Radau and the steps per period (speed: ``bench/bench_core.py``). Run:

    python bench/plant_accuracy.py [--profiles steps,chirp,random,c4] [--cache DIR]
                                   [--set plant.integrator.error_tol=1e-7 ...]

The Radau solutions take about a minute in all; they are cached (``--cache``, default
``.cache/plant_accuracy``) keyed by the profile's content, so reruns only time the kernels.
Asserts nothing; ``test/sim/test_plant.py`` checks shorter pieces of the same kind.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.plant import METHODS, N_STATES, WORK_ROWS, Plant, plant_step
from ehs_sim.core.reference_ode import plant_ode

H = 1.0e-4


def _profiles(names: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """Per-tick u [V], Ct, tau_load and the start state of each named profile."""
    out: dict[str, dict[str, np.ndarray]] = {}
    n = 10_000  # 1 s
    k = np.arange(n)
    t = k * H
    leak, load = 4.267e-12, 20.0
    if "steps" in names:  # +-levels held 50-200 ms: accelerations, reversals, sticking
        rng = np.random.default_rng(1)
        edges = np.cumsum(rng.integers(500, 2000, 12))
        levels = rng.choice([-30.0, -12.0, -4.0, -1.0, 1.0, 3.0, 10.0, 25.0], edges.size + 1)
        u = levels[np.searchsorted(edges, k, side="right")]
        out["steps"] = _case(u, np.where(t >= 0.5, leak, 0.0), np.zeros(n))
    if "chirp" in names:  # 20 V, 0.5 -> 80 Hz linear sweep, sampled per tick
        f0, f1 = 0.5, 80.0
        u = 20.0 * np.sin(2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t * t))
        out["chirp"] = _case(u, np.full(n, leak), np.where(t >= 0.3, load, 0.0))
    if "random" in names:  # random levels +-40 V held 0.2-5 ms
        rng = np.random.default_rng(2)
        u = np.repeat(rng.uniform(-40.0, 40.0, n), rng.integers(2, 50, n))[:n]
        out["random"] = _case(u, np.where(t >= 0.2, leak, 0.0), np.where(t >= 0.6, load, 0.0))
    if "c4" in names:
        out["c4"] = _c4_record()
    return out


def _case(u: np.ndarray, ct: np.ndarray, tau: np.ndarray, x0: np.ndarray | None = None) -> dict:
    return {"u": u, "ct": ct, "tau": tau, "x0": np.zeros(4) if x0 is None else x0}


def _c4_record() -> dict[str, np.ndarray]:
    """The command of a C4 closed loop (T = 2 s, noise on, leakage on from 6 s), over the 0.5 s
    around its first velocity reversal after 10 s, from the state recorded there. Recorded with
    the former integrator (sdirk3), so the profile does not depend on the one under test."""
    cfg = load_config(
        [], ["trajectory.kind=high", "run.duration=11.5", "plant.integrator.method=sdirk3"]
    )
    run = simulate(cfg)
    w = run.x[100_000:, 1]
    k = 100_000 + int(np.flatnonzero(np.diff(np.sign(w)) != 0)[0])
    lo, hi = k - 2500, k + 2500
    return _case(run.u[lo:hi], run.ct[lo:hi], run.tau_load[lo:hi], run.x[lo].copy())


def radau(cfg, case: dict[str, np.ndarray]) -> np.ndarray:
    """The state [phi, w, P1, P2] at every tick (and after the last), rows, by Radau at
    rtol 1e-10, restarted wherever (u, Ct, tau_load) changes."""
    f, jac = plant_ode(cfg["plant"])
    u, ct, tau = case["u"], case["ct"], case["tau"]
    n = u.size
    change = np.flatnonzero((np.diff(u) != 0) | (np.diff(ct) != 0) | (np.diff(tau) != 0)) + 1
    bounds = np.concatenate(([0], change, [n]))
    x = case["x0"].astype(float).copy()
    states = np.empty((n + 1, 4))
    states[0] = x
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        sol = solve_ivp(
            f, (lo * H, hi * H), x, method="Radau", rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-3, 1e-3], jac=jac, args=(u[lo], ct[lo], tau[lo]),
            t_eval=np.arange(lo + 1, hi + 1) * H,
        )  # fmt: skip
        if not sol.success:
            raise RuntimeError(sol.message)
        states[lo + 1 : hi + 1] = sol.y.T
        x = sol.y[:, -1]
    return states


def kernel(cfg, case: dict[str, np.ndarray], method: str) -> tuple[np.ndarray, float]:
    """(angle at every tick and after the last, steps tried per period)."""
    plant = Plant(cfg.replace({"plant.integrator.method": method})["plant"])
    x = case["x0"].astype(float).copy()
    work, jac = np.zeros((WORK_ROWS, N_STATES)), np.zeros((N_STATES, N_STATES))
    u, ct, tau = case["u"], case["ct"], case["tau"]
    phi = np.empty(u.size + 1)
    phi[0] = x[0]
    steps = 0
    args = (plant.pp, H, plant.substeps, plant.tol, plant.err_tol, plant.max_substeps)
    for k in range(u.size):
        steps += abs(plant_step(x, u[k], ct[k], tau[k], *args, work, jac, plant.method))
        phi[k + 1] = x[0]
    return phi, steps / u.size


def _cached_radau(cfg, name: str, case: dict, cache: Path) -> np.ndarray:
    key = hashlib.sha256(b"".join(np.ascontiguousarray(v).tobytes() for v in case.values()))
    path = cache / f"{name}-{key.hexdigest()[:16]}.npy"
    if path.exists():
        return np.load(path)
    ref = radau(cfg, case)[:, 0]
    cache.mkdir(parents=True, exist_ok=True)
    np.save(path, ref)
    return ref


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", default="steps,chirp,random,c4")
    ap.add_argument("--cache", type=Path, default=Path(".cache/plant_accuracy"))
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="a parameter for both kernels, e.g. plant.integrator.error_tol=1e-7 (the "
        "studies' tolerance); the Radau reference does not depend on it",
    )  # fmt: skip
    args = ap.parse_args()
    cfg = load_config([], ["plant.noise.enabled=false", *args.set])
    cases = _profiles(args.profiles.split(","))
    for m in METHODS:  # compile / load every kernel before timing
        kernel(cfg, _case(np.ones(10), np.zeros(10), np.zeros(10)), m)
    print(f"{'profile':8s} {'reversals':>9s} {'method':>8s} {'max |dphi| rad':>15s} "
          f"{'steps/period':>13s}")  # fmt: skip
    for name, case in cases.items():
        ref = _cached_radau(cfg, name, case, args.cache)
        for m in METHODS:
            phi, steps = kernel(cfg, case, m)
            rev = int(np.count_nonzero(np.diff(np.sign(np.diff(phi))) != 0))
            err = float(np.max(np.abs(phi - ref)))
            print(f"{name:8s} {rev:9d} {m:>8s} {err:15.3g} {steps:13.2f}")


if __name__ == "__main__":
    main()
