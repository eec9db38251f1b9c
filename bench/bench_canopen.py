"""Which bus cycles does the canopen402 driver hold here, and what would a real bus allow?

For each cycle (``--cycles``, ms) and each bus (``virtual``: the simulated drive in this
process; ``remote``: ``ehs drive-sim`` in another process, over python-can-remote on
127.0.0.1):

- wall clock: a bare loop at the cycle (sleep, then spin the last 50 us) that reads and writes
  through the driver for ``--seconds``: the share of SYNCs answered before the next one (the
  rest hold last cycle's sample), the largest gap between TPDOs, missed loop deadlines;
- lockstep: cycles per second when each SYNC waits for its TPDO (the round trip).

Then the budget of a real classic CAN bus at 1 Mbit/s (CAN 2.0A frames: SYNC 0 bytes, RPDO 6,
TPDO 8; nominal and worst-case bit stuffing) and of CAN FD, from the frame formats alone.

    .venv/bin/python bench/bench_canopen.py
    .venv/bin/python bench/bench_canopen.py --cycles 1 0.5 --seconds 5 --bus remote
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import plant_only_rate  # noqa: E402

from ehs_control.core.params import load_config  # noqa: E402
from ehs_control.driver.canopen402 import Canopen402Driver  # noqa: E402
from ehs_sim.stack.drive_server import free_port  # noqa: E402

SPIN_NS = 50_000


def _driver(cycle_s: float, bus: str, port: int, lockstep: bool) -> Canopen402Driver:
    overrides = [f"canopen.cycle={cycle_s}", f"canopen.period={cycle_s}", "run.duration=600"]
    overrides += ["plant.scenario.leak_start=.inf", "plant.scenario.load_start=.inf"]  # at rest
    if bus == "remote":
        overrides += ["canopen.bus.interface=remote", f"canopen.bus.channel=ws://127.0.0.1:{port}/"]
    else:
        overrides.append(f"canopen.bus.channel=bench-{time.monotonic_ns()}")
    drv = Canopen402Driver(load_config([], overrides).as_dict())
    drv.lockstep = lockstep
    drv.open()
    return drv


def wall(cycle_s: float, bus: str, port: int, seconds: float) -> dict[str, float]:
    drv = _driver(cycle_s, bus, port, lockstep=False)
    arrivals: list[int] = []
    on_tpdo = drv._on_tpdo  # noqa: SLF001 - timing the bus thread's callback

    def timed(pdo) -> None:  # noqa: ANN001
        arrivals.append(time.monotonic_ns())
        on_tpdo(pdo)

    drv.node.tpdo[1].callbacks[:] = [timed]
    h = round(cycle_s * 1e9)
    n = int(seconds / cycle_s)
    t0 = (time.monotonic_ns() // h + 2) * h
    missed = 0
    try:
        for k in range(n):
            deadline = t0 + k * h
            left = deadline - time.monotonic_ns() - SPIN_NS
            if left > 0:
                time.sleep(left / 1e9)
            while (now := time.monotonic_ns()) < deadline:
                pass
            if now - deadline > h:
                missed += 1
            drv.read(k, deadline)
            drv.write(0.0, k, deadline)  # 0 V: the drive-sim's plant persists over runs
        c = dict(drv.counters)
        fault = drv.fault
    finally:
        drv.close()
    gaps = np.diff(np.array(arrivals)) / 1e6 if len(arrivals) > 1 else np.zeros(1)
    answered = 1.0 - c["tpdo_late"] / max(c["bus_cycles"], 1)
    return {
        "answered": answered, "gap_max_ms": float(gaps.max()), "missed": missed / n,
        "fault": fault,
    }  # fmt: skip


def lockstep(cycle_s: float, bus: str, port: int, cycles: int = 2000) -> float:
    drv = _driver(cycle_s, bus, port, lockstep=True)
    try:
        t = time.perf_counter()
        for k in range(cycles):
            drv.read(k, k)
            drv.write(1.0, k, k)
        return cycles / (time.perf_counter() - t)
    finally:
        drv.close()


def can_frame_us(data_bytes: int, bitrate: float, worst: bool) -> float:
    """A CAN 2.0A data frame's time [us]: 47 + 8 n bits, plus stuff bits (worst: one per 4 of
    the 34 + 8 n stuffed bits) and 3 bits of interframe space are in the 47."""
    bits = 47 + 8 * data_bytes
    if worst:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits / bitrate * 1e6


def canfd_frame_us(data_bytes: int, arbitration: float, data: float) -> float:
    """A CAN FD frame (11-bit id, up to 16 bytes): about 30 bits at the arbitration rate and
    the data phase (control, data, CRC-17, stuff) at the data rate."""
    return 30 / arbitration * 1e6 + (28 + 8 * data_bytes + 6) / data * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=float, nargs="+", default=[2.0, 1.0, 0.5, 0.2])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--bus", nargs="+", default=["virtual", "remote"])
    args = parser.parse_args()
    print(f"baseline, plant only: {plant_only_rate():,.0f} ticks/s")
    server = None
    port = free_port()
    if "remote" in args.bus:
        cmd = [sys.executable, "-m", "ehs_sim.cli.main", "drive-sim", "--port", str(port)]
        cmd += [
            "--set",
            "plant.scenario.leak_start=.inf",
            "--set",
            "plant.scenario.load_start=.inf",
        ]
        server = subprocess.Popen([*cmd, "--quiet"], stdout=subprocess.DEVNULL)
        time.sleep(3.0)
    try:
        print("cycle  bus      answered  max TPDO gap  missed loop  lockstep cycles/s")
        for ms in args.cycles:
            for bus in args.bus:
                w = wall(ms / 1e3, bus, port, args.seconds)
                rate = lockstep(ms / 1e3, bus, port)
                fault = f"  fault: {w['fault']}" if w["fault"] else ""
                print(
                    f"{ms:4g} ms {bus:8} {w['answered']:8.1%} {w['gap_max_ms']:10.1f} ms "
                    f"{w['missed']:10.1%} {rate:14,.0f}{fault}"
                )
    finally:
        if server is not None:
            server.terminate()
            server.wait(10)
    frames = (0, 6, 8)  # SYNC, RPDO1 (controlword, target velocity), TPDO1 (status, pos, error)
    print("\nreal bus, SYNC + RPDO + TPDO per cycle:")
    for worst in (False, True):
        t = sum(can_frame_us(n, 1e6, worst) for n in frames)
        kind = "worst-case stuffing" if worst else "nominal"
        print(f"  classic CAN 1 Mbit/s ({kind}): {t:.0f} us per cycle -> 100 % load at "
              f"{1e6 / t:,.0f} Hz, 50 % at {0.5e6 / t:,.0f} Hz")  # fmt: skip
    for data in (2e6, 5e6):
        t = sum(canfd_frame_us(n, 1e6, data) for n in frames)
        print(f"  CAN FD 1/{data / 1e6:g} Mbit/s: {t:.0f} us per cycle -> 100 % load at "
              f"{1e6 / t:,.0f} Hz, 50 % at {0.5e6 / t:,.0f} Hz")  # fmt: skip


if __name__ == "__main__":
    main()
