"""Identification targets (issue 30): a 20 s excitation run of the held-out mismatch plant
(``ehs study mismatch``'s "all together": beta -30 %, J +50 %, leakage x2, friction x2), unknown
to the fit, then:

- every parameter ``ehs identify`` calls identifiable within 5 % of the truth (compared as the
  groups the angle identifies, :func:`ehs_sim.identify.model.group_values`), default noise;
- C4 on the paper's low trajectory and scenario, on that plant, with the identified nominal
  model: RMSE within 1.2x of C4 given the plant's true parameters (and today's C4 with the
  paper's nominal model beside them);
- the fit of the 20 s log under a minute.

``--driver canopen402``: the excitation run goes through the CANopen driver and the simulated
CiA 402 drive in lockstep (10 kHz loop over the default 5 kHz bus cycle: half the samples held,
the voltage applied once per cycle), its motion check off, recorded as the executive writes it
(:func:`ehs_sim.drivers.lockstep_log.run_lockstep_log`); the bus timing is found in the log.

Prints figures, asserts nothing. Run under the shared lock:

    flock /tmp/ehs-heavy.lock python bench/bench_identify.py [--trajectory chirp] \
        [--driver canopen402]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ehs_control.core.model import PHYSICAL_KEYS
from ehs_control.core.params import load_config
from ehs_control.executive.loop import ROW_FIELDS
from ehs_sim.core.engine import simulate
from ehs_sim.identify.model import group_values
from ehs_sim.identify.output import write_identification
from ehs_sim.identify.run import identify
from ehs_sim.log.run_log import write_run_log
from ehs_sim.studies.grids import MISMATCHES

HERE = Path(__file__).resolve().parent


def mismatch(base) -> dict[str, float]:  # noqa: ANN001
    """plant.* overrides of the mismatch study's "all together" case."""
    plant = base["plant"]
    return {f"plant.{k}": plant[k] * f for k, f in MISMATCHES["all together"].items()}


def c4_rmse(plant: dict[str, float], nominal: dict[str, float] | None) -> float:
    """C4's true-angle RMSE [deg] on the paper's low trajectory and S1-S3 on ``plant``."""
    cfg = load_config([], []).replace(plant)
    if nominal is not None:
        cfg = cfg.replace({f"controller.nominal.{k}": v for k, v in nominal.items()})
    return float(simulate(cfg).metrics()["rmse_deg"])


def _through_the_bus(cfg, log: Path) -> None:  # noqa: ANN001
    """The excitation run through canopen402 and the simulated drive, lockstep, to ``log``."""
    from ehs_control.driver.canopen402 import Canopen402Driver
    from ehs_sim.drivers.lockstep_log import run_lockstep_log

    cfg = cfg.replace({"controller.ros.clock_mode": "sim", "canopen.safety.arm_on_start": True,
                       "canopen.safety.motion.window": 0.0,
                       "canopen.bus.channel": f"bench-{time.monotonic_ns()}"})  # fmt: skip
    drv = Canopen402Driver(cfg.as_dict())
    t0 = time.perf_counter()
    ex, rows = run_lockstep_log(cfg, drv, "canopen", log, drv.n_ticks)
    u = rows[:, list(ROW_FIELDS).index("u_applied")]
    print(f"excitation run through canopen402 (cycle {cfg['canopen']['cycle']:g} s, loop "
          f"{cfg['controller']['period']:g} s): {rows.shape[0]} ticks in "
          f"{time.perf_counter() - t0:.1f} s, stopped early: {ex.stopped_early or 'no'}, "
          f"max |u| {abs(u).max():.0f} V")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectory", default="chirp", choices=("chirp", "prbs", "steps"))
    ap.add_argument("--fit-seconds", type=float, default=4.0)
    ap.add_argument("--driver", default="offline", choices=("offline", "canopen402"))
    args = ap.parse_args()
    base = subprocess.run([sys.executable, str(HERE / "bench_core.py"), "--baseline-only"],
                          capture_output=True, text=True, check=False)  # fmt: skip
    print(base.stdout.strip() or base.stderr.strip())
    plant = mismatch(load_config([], []))
    run = {**plant, "trajectory.kind": args.trajectory, "run.duration": 20.0,
           "plant.scenario.leak_start": 0.0, "plant.scenario.load_start": 1e9}  # fmt: skip
    cfg = load_config([], []).replace(run)
    truth = {k: float(cfg["plant"][k]) for k in PHYSICAL_KEYS}
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.mcap"
        if args.driver == "canopen402":
            _through_the_bus(cfg, log)
        else:
            r = simulate(cfg)
            print(f"excitation run: {args.trajectory}, C4, RMSE {r.metrics()['rmse_deg']:.3f} "
                  f"deg, max |u| {abs(r.u).max():.0f} V")  # fmt: skip
            write_run_log(r, log)
        t0 = time.perf_counter()
        ident = identify([log], fit_seconds=args.fit_seconds, note=lambda s: print(" ", s))
        wall = time.perf_counter() - t0
        rep = write_identification(ident, Path(tmp))
    true_groups, got = group_values(truth), group_values(ident.estimate)
    print(f"bus timing found: {ident.records[0].timing.describe()}; residual RMS "
          f"{ident.result.rms * 1e6:.3g} urad")  # fmt: skip
    print(f"identify: {wall:.1f} s wall (target < 60 s); held-out NRMSE fit "
          f"{', '.join(f'{f:.2f} %' for f in ident.nrmse)}")  # fmt: skip
    worst = 0.0
    for k, v in rep["identified"].items():
        group = v["stands_for"].split(" = ")[0]
        err = got[group] / true_groups[group] - 1.0
        worst = max(worst, abs(err))
        print(f"  {k:<18} -> {group:<22} {got[group]:.6g} vs truth {true_groups[group]:.6g}: "
              f"{100 * err:+.2f} % (95 % CI +-{100 * v['ci95_relative']:.2g} %)")  # fmt: skip
    print(f"  held: {json.dumps(ident.held)}")
    print(f"worst identified group error {100 * worst:.2f} % (target 5 %)")
    paper = c4_rmse(plant, None)
    true = c4_rmse(plant, truth)
    ided = c4_rmse(plant, ident.estimate)
    print(f"C4 on the mismatch plant, low trajectory: paper nominal {paper:.4f} deg, true "
          f"parameters {true:.4f} deg, identified {ided:.4f} deg: identified / true = "
          f"{ided / true:.3f} (target <= 1.2)")  # fmt: skip


if __name__ == "__main__":
    main()
