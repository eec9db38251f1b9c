"""The in-process executive's per-tick CPU cost, split: law, driver, safety, ring, rest.

Prints figures; asserts nothing (a shared machine cannot promise a speed). Drives
:meth:`ehs_control.executive.loop.Executive.period_step` offline with the ``sim`` driver (armed,
stamps on a 10 kHz grid as the wall-clock loop gives them, no sleeping), so the figures do not
depend on the machine's load the way a wall-clock run does:

    .venv/bin/python bench/bench_tick.py [--law ofnbsmc] [--ticks 20000]

- ``total``: CPU time per tick (``time.thread_time``: time this thread ran, not time it waited
  for a core), the loop unchanged.
- the split: each part's own time per tick (a part's calls into another part are charged to
  the other one), median over the ticks (one preempted tick does not move it), measured in a
  second pass whose calls are wrapped by timers: ``law`` the controller's step (compiled),
  ``driver`` the driver's read/truth/write (the simulated plant's period included), ``safety``
  :class:`~ehs_control.core.safety.ControllerSafety` and
  :class:`~ehs_control.core.safety.DriverSafety` (with the motion check), ``ring`` the ring
  write, ``rest`` everything else in the period (the row, counters, the loop's own logic). The
  timers' own cost falls in ``rest`` and is printed as ``wrapped total - total``.
- a late wake-up's cost: a held period (:meth:`~ehs_control.executive.loop.Executive.hold_period`)
  and the period after it, which catches the law up over it first.

The budget is the 100 us period of the in-process 10 kHz loop; the plant-only baseline of
``bench_core.py`` is printed beside the figures.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.executive.loop import Executive
from ehs_sim.drivers.sim import wall_executive

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import plant_only_rate  # noqa: E402

PARTS = ("law", "driver", "safety", "ring", "rest")
#: (object attribute of the executive, method names, part); names a version lacks are skipped
WRAPPED = (
    ("ctl", ("step", "catch_up"), "law"),
    ("driver", ("read", "truth", "write", "hold", "enable", "disable", "read_truth"), "driver"),
    ("csafety", ("step", "trip"), "safety"),
    ("dsafety", ("observe", "command", "output", "gate"), "safety"),
    ("ring", ("push", "push_row"), "ring"),
)


class Split:
    """Exclusive time per part: entering a wrapped call charges the time so far to the part
    that was running, leaving it charges its own time to its part."""

    def __init__(self) -> None:
        self.acc = dict.fromkeys(PARTS, 0)
        self.stack = ["rest"]
        self.t = 0
        self.clock = time.perf_counter_ns

    def wrap(self, obj: Any, name: str, part: str) -> None:
        fn = getattr(obj, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            now = self.clock()
            self.acc[self.stack[-1]] += now - self.t
            self.t = now
            self.stack.append(part)
            try:
                return fn(*args, **kwargs)
            finally:
                now = self.clock()
                self.acc[self.stack.pop()] += now - self.t
                self.t = now

        setattr(obj, name, timed)

    def start(self) -> None:
        self.acc = dict.fromkeys(PARTS, 0)
        self.t = self.clock()

    def stop(self) -> dict[str, int]:
        now = self.clock()
        self.acc["rest"] += now - self.t
        return self.acc


def build(law: str, n_ticks: int, settings: tuple[str, ...] = ()) -> Executive:
    """An armed wall-clock executive on the ``sim`` driver, its reference tabulated;
    ``settings``: more ``section.key=value`` overrides."""
    ex = wall_executive(law, n_ticks * 1e-4 + 1.0, settings)
    driver = ex.driver
    ex.has_truth = driver.truth(0, ex.truth)
    ex.tabulate_reference(driver.n_ticks)
    return ex


def ticks(ex: Executive, k0: int, n: int, each: Callable[[], None] | None = None) -> None:
    """Periods ``k0 .. k0 + n - 1`` on the 10 kHz grid (the ring emptied as a reader would)."""
    h = ex.h_ns
    for k in range(k0, k0 + n):
        if each is not None:
            each()
        stamp = k * h
        ex.period_step(k, stamp, stamp)
        if len(ex.ring) > ex.ring.capacity // 2:
            ex.ring.take()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--law", default="ofnbsmc")
    ap.add_argument("--ticks", type=int, default=20_000, help="ticks timed per pass")
    args = ap.parse_args()
    n = args.ticks
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")  # fmt: skip
    print(f"baseline, plant only (open loop, 5 V): {plant_only_rate():,.0f} ticks/s")
    ex = build(args.law, 3 * n + 2000)
    gc.disable()  # as the executive's thread runs
    ticks(ex, 0, 2000)  # warm: the motion check's window full, every path loaded
    t0 = time.thread_time_ns()
    ticks(ex, 2000, n)
    total = (time.thread_time_ns() - t0) / n / 1e3
    k = 2000 + n
    t0 = time.thread_time_ns()
    for _ in range(n // 10):  # a late wake-up: one period held, the next one catches up
        ex.hold_period(k, k * ex.h_ns)
        ex.period_step(k + 1, (k + 1) * ex.h_ns, (k + 1) * ex.h_ns, 1)
        k += 2
        if len(ex.ring) > ex.ring.capacity // 2:
            ex.ring.take()
    late = (time.thread_time_ns() - t0) / (n // 10) / 1e3
    split = Split()
    for attr, names, part in WRAPPED:
        obj = getattr(ex, attr)
        for name in names:
            if hasattr(obj, name):
                split.wrap(obj, name, part)
    rows = np.zeros((n, len(PARTS)))
    k0 = k + 2
    for i in range(n):
        split.start()
        ticks(ex, k0 + i, 1)
        acc = split.stop()
        rows[i] = [acc[p] for p in PARTS]
    med = np.median(rows, axis=0) / 1e3
    wrapped = float(np.median(rows.sum(axis=1))) / 1e3
    print(f"\nlaw {args.law}, {n} ticks per pass, {ex.counters['ticks']} ticks run, "
          f"state {ex.dsafety.state}")  # fmt: skip
    print(f"total per tick (CPU, unwrapped): {total:.2f} us of the 100 us period")
    print("split, median per tick [us]: " + ", ".join(
        f"{p} {v:.2f}" for p, v in zip(PARTS, med, strict=True)))  # fmt: skip
    print(f"wrapped total (median) {wrapped:.2f} us; timers' overhead ~{wrapped - total:.2f} us")
    print(f"one missed period (held) and the catch-up period after it: {late:.2f} us")
    ex.ring.close()


if __name__ == "__main__":
    main()
