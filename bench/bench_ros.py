"""ROS stack speed: lockstep ticks per second and wall-clock loop timing, three processes.

Prints figures; asserts nothing (a shared machine cannot promise a speed). Run from an installed
environment (``bash scripts/setup.sh`` first):

    .venv/bin/python bench/bench_ros.py [--duration 5] [--laws ofnbsmc pid]

The wall-clock runs leave the recorder out: on 2 cores it costs the 10 kHz loop much of its
timing (README, "Benchmarks").

Targets (issue 3): lockstep real-time factor >= 0.5 at 10 kHz (5,000 ticks/s) with three
separate processes; the controller's per-tick work (decode + law + encode + publish) p99 <= 50 us.
DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST always; ROS_DOMAIN_ID 90 unless set).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from pathlib import Path

from ehs_control.core.params import load_config
from ehs_sim.core.verdict import EXIT_INVALID_RUN
from ehs_sim.stack.launch import up

ROOT = Path(__file__).resolve().parents[1]


def _run(mode: str, law: str, duration: float, extra: list[str], record: bool = True) -> dict:
    cfg = load_config(
        [ROOT / "config" / "ehs.yaml"],
        [f"controller.law={law}", f"run.duration={duration}", *extra],
    )
    with tempfile.TemporaryDirectory() as tmp:
        res = up(cfg, Path(tmp), mode=mode, plots=False, record=record)
    return {"metrics": res.metrics, "nodes": res.nodes, "stopped": res.result.stopped_early}


def _verdict(m: dict, invalid: list[dict]) -> str:
    """The run's verdict for a table cell (ehs_sim.core.verdict); invalid runs are kept."""
    if m.get("valid"):
        return "valid"
    invalid.append(m)
    return "INVALID: " + "; ".join(m.get("verdict_reasons") or ["no verdict"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--laws", nargs="+", default=["ofnbsmc", "pid"])
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # never off this machine
    os.environ.setdefault("ROS_DOMAIN_ID", "90")
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print("\n## lockstep (sim time), three node processes, with and without the recorder")
    invalid: list[dict] = []
    print("law | recorder | ticks/s | RTF | work p50 / p99 / max [us] | resends | RMSE [deg] | "
          "verdict")  # fmt: skip
    for law, record in [(law, rec) for law in args.laws for rec in (False, True)]:
        r = _run("sim", law, args.duration, [], record)
        n, c = r["nodes"], r["nodes"]["controller"]
        print(
            f"{law} | {'yes' if record else 'no'} | {n['ticks_per_s']:.0f} | "
            f"{n['real_time_factor']:.2f} | "
            f"{c['work_p50_us']:.1f} / {c['work_p99_us']:.1f} / {c['work_max_us']:.0f} | "
            f"{n['plant']['resends']} | {r['metrics']['rmse_deg']:.4f} | "
            f"{_verdict(r['metrics'], invalid)}"
        )
    print("\n## wall clock, 10 kHz controller timer as loop master")
    print(
        "law | achieved Hz | period p50 / p99 / max [us] | missed | work p99 [us] | "
        "age p50 / p99 [us] | RMSE [deg] | stable | verdict"
    )
    cases = [(law, []) for law in args.laws]
    cases.append(("ofnbsmc slope off", ["controller.rbf.slope_in_dx3d=false"]))
    for name, extra in cases:
        r = _run("wall", name.split()[0], args.duration, extra, record=False)
        c = r["nodes"]["controller"]
        ticks = c["ticks"] - c["stale_measurement_ticks"]
        hz = ticks / (ticks + c["missed_deadlines"]) * 1e4 if ticks else 0.0
        print(
            f"{name} | {hz:.0f} | {c['period_p50_us']:.0f} / {c['period_p99_us']:.0f} / "
            f"{c['period_max_us']:.0f} | {c['missed_deadlines']} | {c['work_p99_us']:.0f} | "
            f"{c['age_p50_us']:.0f} / {c['age_p99_us']:.0f} | {r['metrics']['rmse_deg']:.3f} | "
            f"{r['metrics']['stable']} | {_verdict(r['metrics'], invalid)}"
        )
    return EXIT_INVALID_RUN if invalid else 0


if __name__ == "__main__":
    sys.exit(main())
