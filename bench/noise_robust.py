"""Issue 13 item 3 ("robust by default"): every law at measurement noise 1e-13 and 1e-12 rad^2 s.

PYTHONPATH=. python bench/noise_robust.py --laws ofnbsmc --noise 1e-13 1e-12 --duration 120 \
    --set controller.rbf.weight_bound=30 [--set ...] [--label NAME]
Prints one markdown row per (law, trajectory, noise): stable, the run's verdict (valid, else its
reasons: docs/verdict.md), RMSE [deg], max |u| [V].
At most 2 simulations at a time (--jobs).
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor


def one(args: tuple[str, str, float, float, tuple[str, ...]]) -> tuple:
    law, traj, noise, duration, sets = args
    from ehs_control.core.params import load_config
    from ehs_sim.core.engine import simulate

    ov = [f"controller.law={law}", f"trajectory.kind={traj}", f"run.duration={duration}"]
    ov += ["plant.noise.enabled=false"] if noise == 0 else [f"plant.noise.power={noise}"]
    r = simulate(load_config([], ov + list(sets)))
    m = r.metrics()
    verdict = "valid" if m["valid"] else "INVALID: " + "; ".join(m["verdict_reasons"])
    return (law, traj, noise, duration, m["stable"], verdict, m["rmse_deg"], m["max_abs_u_v"])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--laws", nargs="+", default=["pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc",
                                                  "model-bsc"])  # fmt: skip
    p.add_argument("--traj", nargs="+", default=["low", "high"])
    p.add_argument("--noise", nargs="+", type=float, default=[1e-13, 1e-12])
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--label", default="")
    p.add_argument("--jobs", type=int, default=2)
    a = p.parse_args()
    cases = [(law, tj, nz, a.duration, tuple(a.set))
             for law, tj, nz in itertools.product(a.laws, a.traj, a.noise)]  # fmt: skip
    label = a.label or (" ".join(a.set) or "default")
    with ProcessPoolExecutor(a.jobs) as ex:
        for law, tj, nz, d, st, verdict, rmse, umax in ex.map(one, cases):
            print(f"| {label} | {law} | {tj} | {nz:.0e} | {d:g} | {'yes' if st else 'NO'} | "
                  f"{verdict} | {rmse:.4f} | {umax:.4g} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
