"""In-process executive against the three-process stack: the issue-12 figures, side by side.

Prints figures; asserts nothing (a shared machine cannot promise a speed). One run of this script
measures, on the same machine and in this order: the machine's baseline (plant-only ticks/s),
the offline engine, the in-process lockstep (with its log), the in-process wall clock (log on;
normal scheduling, then SCHED_FIFO when permitted), and the three-process topic stack in wall
mode (recorder on) for comparison:

    .venv/bin/python bench/bench_executive.py [--duration 20] [--law ofnbsmc] [--trajectory low]

Targets (issue 12): in-process wall clock, C4, 10 kHz, 20 s, recording on: >= 99 % of periods
on time, wake-up p99 <= 50 us, stable, RMSE within 1.5x of the offline run; in-process lockstep
>= 100,000 ticks/s with the recorder. DDS stays on loopback.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.verdict import EXIT_INVALID_RUN
from ehs_sim.stack.launch import up

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from bench_core import plant_only_rate  # noqa: E402


def _fmt(v: object, spec: str = ".1f") -> str:
    return "n/a" if v is None else format(v, spec)


def _up(cfg, mode: str, driver: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = up(cfg, Path(tmp), mode=mode, driver=driver, plots=False)
        wall = time.perf_counter() - t0
    return {"m": res.metrics, "ros": res.nodes, "stopped": res.result.stopped_early, "wall": wall}


def _verdict(m: dict) -> str:
    """The run's verdict for a table cell (ehs_sim.core.verdict)."""
    if m.get("valid"):
        return "valid"
    invalid_runs.append(m)
    return "INVALID: " + "; ".join(m.get("verdict_reasons") or ["no verdict"])


#: the runs whose verdict was invalid (the exit status says so)
invalid_runs: list[dict] = []


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--law", default="ofnbsmc")
    ap.add_argument("--trajectory", default="low")
    ap.add_argument("--rt-priority", type=int, default=50, help="SCHED_FIFO priority to try")
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # never off this machine
    os.environ.setdefault("ROS_DOMAIN_ID", "91")
    base = [f"controller.law={args.law}", f"trajectory.kind={args.trajectory}"]
    base.append(f"run.duration={args.duration}")

    def cfg(*extra: str):
        return load_config([ROOT / "config" / "ehs.yaml"], [*base, *extra])

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")  # fmt: skip
    simulate(load_config([], ["run.duration=0.01"]))  # compile / load the cache first
    print(f"baseline, plant only (open loop, 5 V): {plant_only_rate():,.0f} ticks/s")
    t0 = time.perf_counter()
    offline = simulate(cfg()).metrics()
    n = round(args.duration / 1e-4) + 1
    print(f"offline engine: {n / (time.perf_counter() - t0):,.0f} ticks/s, "
          f"RMSE {offline['rmse_deg']:.4f} deg")  # fmt: skip

    r = _up(cfg(), "sim", "sim")
    ctl = r["ros"]["controller"]
    print(f"\n## in-process lockstep, log on: {ctl['ticks_per_s']:,.0f} ticks/s in the loop "
          f"(real-time factor {ctl['ticks_per_s'] * 1e-4:.1f}); {n / r['wall']:,.0f} ticks/s "
          f"end to end incl. start-up and the log's finish; ring waits {ctl['ring_waits']}; "
          f"RMSE {r['m']['rmse_deg']:.4f} deg "
          f"({'equal to' if r['m']['rmse_deg'] == offline['rmse_deg'] else 'DIFFERS from'} "
          f"offline), {_verdict(r['m'])}")  # fmt: skip

    print("\n## wall clock, 10 kHz, log on")
    print("shell | scheduling | on time | missed | wake p50/p99/max [us] | work p50/p99 [us] "
          "| stable | verdict | RMSE [deg] (x offline)")  # fmt: skip
    rows = [
        ("in-process", "normal", cfg(), "sim"),
        ("in-process", f"SCHED_FIFO {args.rt_priority}",
         cfg(f"controller.executive.rt_priority={args.rt_priority}"), "sim"),
        ("in-process", f"pinned: loop on CPU {os.cpu_count() - 1}, streamer off it",
         cfg(f"controller.executive.cpu={os.cpu_count() - 1}"), "sim"),
        ("three processes", "normal", cfg(), "topic"),
    ]  # fmt: skip
    for shell, sched, c, driver in rows:
        r = _up(c, "wall", driver)
        ctl, m = r["ros"].get("controller", {}), r["m"]
        rmse = m.get("rmse_deg")
        ratio = None if rmse is None else rmse / offline["rmse_deg"]
        if driver == "sim":
            on_time = ctl.get("on_time_fraction")
            wake = "/".join(_fmt(ctl.get(f"wake_{q}_us")) for q in ("p50", "p99", "max"))
            work = "/".join(_fmt(ctl.get(f"work_{q}_us")) for q in ("p50", "p99"))
            refused = ctl.get("rt_rt_priority", "")
            sched = f"{sched} ({refused})" if "refused" in str(refused) else sched
        else:
            ticks, missed = ctl.get("ticks", 0), ctl.get("missed_deadlines", 0)
            on_time = ticks / (ticks + missed) if ticks + missed else None
            wake = "n/a"
            work = "/".join(_fmt(ctl.get(f"work_{q}_us")) for q in ("p50", "p99"))
        print(f"{shell} | {sched} | {_fmt(None if on_time is None else 100 * on_time)} % | "
              f"{ctl.get('missed_deadlines')} | {wake} | {work} | {m.get('stable')} | "
              f"{_verdict(m)} | {_fmt(rmse, '.4f')} ({_fmt(ratio, '.2f')})"
              + (f" | stopped: {r['stopped']}" if r["stopped"] else ""))  # fmt: skip
    if invalid_runs:
        print(f"\n{len(invalid_runs)} run(s) INVALID: their figures did not control the plant")
    return EXIT_INVALID_RUN if invalid_runs else 0


if __name__ == "__main__":
    sys.exit(main())
