"""The bring-up of a pump through the CANopen driver, end to end on the simulated CiA 402
drive (docs/identification.md): the held-out mismatch plant (beta -30 %, J +50 %, leakage x2,
friction x2) behind ``canopen402`` in lockstep, unknown to every step.

Stages (each its own command, under the shared lock; files in ``--out``):

- ``excite``: a 20 s chirp under C4 through the bus (10 kHz loop, 5 kHz cycle: the default),
  the motion check off, recorded as the executive writes it -> ``excite.mcap``;
- ``identify``: ``ehs identify excite.mcap --out ident`` (the bus timing found in the log);
- ``tune``: ``ehs tune --law ofnbsmc --period 2e-4 --params ident/identified.yaml`` (the
  driver's rate: loop = bus cycle = 0.2 ms), a reduced budget (``--method remark2``);
- ``run``: C4 on the paper's low trajectory (leakage from 6 s, load from 12 s) through the bus
  at 5 kHz, motion check on: with the paper's nominal model, and with identified.yaml +
  tuned_remark2.yaml.

Prints figures, asserts nothing:

    flock /tmp/ehs-heavy.lock python bench/bench_bringup.py STAGE --out DIR
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ehs_control.core.params import load_config
from ehs_control.driver.canopen402 import Canopen402Driver
from ehs_control.executive.loop import ROW_FIELDS
from ehs_sim.drivers.lockstep_log import run_lockstep_log
from ehs_sim.studies.grids import MISMATCHES

EHS = str(Path(sys.prefix) / "bin" / "ehs")
COL = {name: i for i, name in enumerate(ROW_FIELDS)}


def mismatch() -> list[str]:
    base = load_config([], [])["plant"]
    return [f"plant.{k}={base[k] * f!r}" for k, f in MISMATCHES["all together"].items()]


def through_the_bus(params: list[Path], settings: list[str], log: Path) -> None:
    """One lockstep run through canopen402 on the mismatch plant; prints its figures."""
    cfg = load_config(params, [*mismatch(), "controller.ros.clock_mode=sim",
                               "canopen.safety.arm_on_start=true",
                               f"canopen.bus.channel=bringup-{time.monotonic_ns()}",
                               *settings])  # fmt: skip
    drv = Canopen402Driver(cfg.as_dict())
    t0 = time.perf_counter()
    ex, rows = run_lockstep_log(cfg, drv, "canopen", log, drv.n_ticks)
    h = float(cfg["controller"]["period"])
    e = rows[:, COL["y_meas"]] - rows[:, COL["yd"]]
    after = slice(round(1.0 / h), None)
    rmse = math.degrees(float(np.sqrt(np.mean(e[after] ** 2)))) if e.size > 1 / h else math.nan
    print(f"{log.name}: {rows.shape[0]} ticks ({rows.shape[0] * h:.2f} s) in "
          f"{time.perf_counter() - t0:.0f} s; stopped early: {ex.stopped_early or 'no'}; "
          f"driver fault: {drv.fault or 'none'}; measured-error RMSE after 1 s {rmse:.4f} deg; "
          f"max |u| {np.abs(rows[:, COL['u_applied']]).max():.0f} V")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", choices=("excite", "identify", "tune", "run"))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--duration", type=float, default=20.0, help="the run stage's length [s]")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if a.stage == "excite":
        through_the_bus([], ["trajectory.kind=chirp", "run.duration=20",
                             "canopen.safety.motion.window=0", "plant.scenario.leak_start=0",
                             "plant.scenario.load_start=1e9"], a.out / "excite.mcap")  # fmt: skip
    elif a.stage == "identify":
        cmd = [EHS, "identify", str(a.out / "excite.mcap"), "--out", str(a.out / "ident")]
        print("$", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=False)
    elif a.stage == "tune":
        cmd = [EHS, "tune", "--law", "ofnbsmc", "--period", "2e-4", "--params",
               str(a.out / "ident" / "identified.yaml"), "--method", "remark2", "--draws", "1",
               "--held-out", "2", "--duration", "8", "--out", str(a.out / "tune")]  # fmt: skip
        print("$", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=False)
    else:
        rate = ["canopen.period=2e-4", "canopen.cycle=2e-4", "controller.period=2e-4",
                f"run.duration={a.duration}"]  # fmt: skip
        through_the_bus([], rate, a.out / "run_nominal.mcap")
        files = [a.out / "ident" / "identified.yaml", a.out / "tune" / "tuned_remark2.yaml"]
        through_the_bus(files, rate, a.out / "run_identified_tuned.mcap")


if __name__ == "__main__":
    main()
