"""Issue 13 item 1: how C4's RBF estimate enters ESO-1, and whether the estimators estimate.

For each candidate formulation (a set of ``controller.*`` overrides) run C4 on both trajectories
at noise powers 1e-15 and 1e-13 and print one table row per run:

- stable: the run reached ``run.duration`` (``RunResult.stopped_early`` is None);
- rmse [deg]: ``r.metrics()``'s true-angle RMSE;
- corr / rms(f2h - f2): the network output against the plant's true friction acceleration
  f2 = -(b1 w + b2 tanh(kc w)) / J [rad/s^2] (spec eq. 5, model.f2 on the plant's parameters);
- corr / rms(xe1h - d2): the disturbance observer against the true mismatched disturbance
  delta2 = d2 = -(tau_load(t) + 0.5 M g L sin(phi)) / J [rad/s^2] (spec eq. 5, model.d2), so that
  dx2 = f2 + x3 + d2 exactly, x3 = A (P1 - P2) / J;
- corr(f2h + xe1h, f2 + d2), and rms(x3h - x3) (what the ESO's x3h absorbs);
- max|xi| (largest RBF weight over the window) and max|u| [V].

Every statistic is over t >= 1 s. Usage (two simulations at a time at most)::

    PYTHONPATH=. python bench/eso_study.py [--duration 20] [--jobs 2] [candidate ...]
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ehs_control.core.laws import ESTIMATE_NAMES
from ehs_control.core.model import PP_B1, PP_B2, PP_G, PP_J, PP_KC, PP_L, PP_M
from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.plant import Plant

# name -> controller overrides
CANDIDATES: dict[str, list[str]] = {
    "omit": ["controller.eso.f2h_mode=omit"],
    "explicit": ["controller.eso.f2h_mode=explicit"],
    "semi_implicit": ["controller.eso.f2h_mode=semi_implicit"],
    "zoh": ["controller.eso.f2h_mode=zoh"],
    "shifted": ["controller.eso.f2h_mode=shifted"],
    "explicit+box20": ["controller.eso.f2h_mode=explicit", "controller.rbf.weight_bound=20"],
    "zoh+box20": ["controller.eso.f2h_mode=zoh", "controller.rbf.weight_bound=20"],
    "zoh+box100": ["controller.eso.f2h_mode=zoh", "controller.rbf.weight_bound=100"],
    "zoh+lp50": ["controller.eso.f2h_mode=zoh", "controller.rbf.input_cutoff_hz=50"],
    "zoh+obs100": ["controller.eso.f2h_mode=zoh", "controller.rbf.gamma_obs=100"],
    "zoh+obs1000": ["controller.eso.f2h_mode=zoh", "controller.rbf.gamma_obs=1000"],
    "zoh+obs10+box100": [
        "controller.eso.f2h_mode=zoh",
        "controller.rbf.gamma_obs=10",
        "controller.rbf.weight_bound=100",
    ],
    "explicit+box100": ["controller.eso.f2h_mode=explicit", "controller.rbf.weight_bound=100"],
    "omit+box30": ["controller.eso.f2h_mode=omit", "controller.rbf.weight_bound=30"],
    "omit+box50": ["controller.eso.f2h_mode=omit", "controller.rbf.weight_bound=50"],
    "omit+norm": ["controller.eso.f2h_mode=omit", "controller.rbf.normalised_input=true"],
    "omit+gain0.1": ["controller.eso.f2h_mode=omit", "controller.rbf.tanh_gain_scale=0.1"],
    "omit+norm+box30": [
        "controller.eso.f2h_mode=omit",
        "controller.rbf.normalised_input=true",
        "controller.rbf.weight_bound=30",
    ],
    "explicit+norm": ["controller.eso.f2h_mode=explicit", "controller.rbf.normalised_input=true"],
    "explicit+gain0.1": ["controller.eso.f2h_mode=explicit", "controller.rbf.tanh_gain_scale=0.1"],
    "zoh+norm+gain0.1+box20": [
        "controller.eso.f2h_mode=zoh",
        "controller.rbf.normalised_input=true",
        "controller.rbf.tanh_gain_scale=0.1",
        "controller.rbf.weight_bound=20",
    ],
    "shifted+box20": ["controller.eso.f2h_mode=shifted", "controller.rbf.weight_bound=20"],
}
TRAJECTORIES = ("low", "high")
NOISE_POWERS = (1e-15, 1e-13)
T_START = 1.0


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 2 or np.std(a) == 0.0 or np.std(b) == 0.0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def measure(
    name: str, traj: str, noise: float, duration: float, seed: int = 0
) -> dict[str, object]:
    """One C4 run of candidate ``name``; the table row's statistics."""
    overrides = [
        "controller.law=ofnbsmc",
        f"trajectory.kind={traj}",
        f"run.duration={duration}",
        f"plant.noise.power={noise}",
        f"plant.noise.seed={seed}",
        *CANDIDATES[name],
    ]
    cfg = load_config([], overrides)
    r = simulate(cfg)
    pp = Plant(cfg["plant"]).pp
    col = {n: r.est[:, i] for i, n in enumerate(ESTIMATE_NAMES)}
    m = r.t >= T_START
    phi, w = r.x[m, 0], r.x[m, 1]
    f2 = -(pp[PP_B1] * w + pp[PP_B2] * np.tanh(pp[PP_KC] * w)) / pp[PP_J]
    d2 = -(r.tau_load[m] + 0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * np.sin(phi)) / pp[PP_J]
    f2h, xe1h, x3h = col["f2h"][m], col["xe1h"][m], col["x3h"][m]
    w_cols = [i for i, n in enumerate(ESTIMATE_NAMES) if n[0] == "w" and n[1:].isdigit()]
    weights = r.est[m][:, w_cols]
    ok = np.isfinite(f2h)
    f2, d2, f2h, xe1h, x3h, weights = f2[ok], d2[ok], f2h[ok], xe1h[ok], x3h[ok], weights[ok]
    x3 = r.x3[m][ok]
    mode = str(cfg["controller"]["eso.f2h_mode"])
    # the observer's total-acceleration estimate: x3h (omit), else x3h + f2h (eq. 8; shifted's
    # read-out x3h is already the ESO's x3h - f2h)
    acc_h = x3h if mode == "omit" else x3h + f2h
    return {
        "candidate": name,
        "traj": traj,
        "noise": noise,
        "stable": r.stopped_early is None,
        "rmse": r.metrics()["rmse_deg"] if r.stopped_early is None else math.nan,
        "c_f2": _corr(f2h, f2),
        "e_f2": _rms(f2h - f2),
        "c_d2": _corr(xe1h, d2),
        "e_d2": _rms(xe1h - d2),
        "c_sum": _corr(f2h + xe1h, f2 + d2),
        "e_x3": _rms(x3h - x3),
        "e_acc": _rms(acc_h - (x3 + f2 + d2)),
        "duration": duration,
        "max_w": float(np.max(np.abs(weights))) if weights.size else math.nan,
        "max_u": float(np.max(np.abs(r.u[m]))) if np.any(m) else math.nan,
        "t_end": float(r.t[-1]),
    }


HEADER = (
    "| candidate | s | traj | noise | stable | RMSE deg | corr(f2h,f2) | rms(f2h-f2) "
    "| corr(xe1h,d2) | rms(xe1h-d2) | corr(sum) | rms(x3h-x3) | rms(acc_h-acc) | max abs xi "
    "| max abs u V |"
)


def row(d: dict[str, object]) -> str:
    stable = "yes" if d["stable"] else f"NO (t={d['t_end']:.2f} s)"
    return (
        f"| {d['candidate']} | {d['duration']:g} | {d['traj']} | {d['noise']:.0e} | {stable} "
        f"| {d['rmse']:.4f} | {d['c_f2']:.3f} | {d['e_f2']:.1f} | {d['c_d2']:.3f} "
        f"| {d['e_d2']:.1f} | {d['c_sum']:.3f} | {d['e_x3']:.1f} | {d['e_acc']:.2f} "
        f"| {d['max_w']:.3g} "
        f"| {d['max_u']:.0f} |"
    )


def c3_check(traj: str, duration: float = 20.0) -> str:
    """C3 (dual ESO): does ESO-2's z3 (read out as xe1h) estimate f2 + d2? One table line."""
    cfg = load_config(
        [], ["controller.law=dual-eso-bsmc", f"trajectory.kind={traj}", f"run.duration={duration}"]
    )
    r = simulate(cfg)
    pp = Plant(cfg["plant"]).pp
    m = r.t >= T_START
    phi, w = r.x[m, 0], r.x[m, 1]
    f2 = -(pp[PP_B1] * w + pp[PP_B2] * np.tanh(pp[PP_KC] * w)) / pp[PP_J]
    d2 = -(r.tau_load[m] + 0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * np.sin(phi)) / pp[PP_J]
    z3 = r.est[m, ESTIMATE_NAMES.index("xe1h")]
    x3h = r.est[m, ESTIMATE_NAMES.index("x3h")]
    return (
        f"| C3 | {traj} | {r.metrics()['rmse_deg']:.4f} | {_corr(z3, f2 + d2):.3f} "
        f"| {_rms(z3 - f2 - d2):.1f} | {_rms(z3):.1f} | {_rms(f2 + d2):.1f} "
        f"| {_rms(x3h - (r.x3[m] + f2 + d2)):.2f} |"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("candidates", nargs="*", default=list(CANDIDATES))
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--jobs", type=int, default=2, help="parallel simulations (at most 2 here)")
    ap.add_argument("--traj", nargs="*", default=list(TRAJECTORIES))
    ap.add_argument("--noise", nargs="*", type=float, default=list(NOISE_POWERS))
    ap.add_argument("--seed", type=int, default=0, help="plant.noise.seed")
    ap.add_argument("--c3", action="store_true", help="instead: C3's z3 against f2 + d2")
    a = ap.parse_args(argv)
    if a.c3:
        print(
            "| law | traj | RMSE deg | corr(z3,f2+d2) | rms(z3-f2-d2) | rms(z3) | rms(f2+d2) "
            "| rms(x3h-acc) |"
        )
        print("|---|---|---|---|---|---|---|---|")
        with ProcessPoolExecutor(max_workers=min(a.jobs, 2)) as pool:
            for line in pool.map(c3_check, a.traj, [a.duration] * len(a.traj)):
                print(line, flush=True)
        return 0
    runs = [(c, t, n, a.duration, a.seed) for c in a.candidates for t in a.traj for n in a.noise]
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    with ProcessPoolExecutor(max_workers=min(a.jobs, 2)) as pool:
        for d in pool.map(measure, *zip(*runs, strict=True)):
            print(row(d), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
