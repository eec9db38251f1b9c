"""What every fault case shares: the case (:class:`FaultCase`), one stack run of it
(:class:`FaultRun`: its processes, the times of what was done to it, its records read back), its
:class:`Outcome`, and what "unsafe" means, read from the plant's record (:func:`unsafe`).
"""

from __future__ import annotations

import json
import math
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import defaults
from ehs_control.ros.contract import DRIVER_STATES
from ehs_control.ros.record import load_record
from ehs_sim.stack.operator import Operator
from ehs_sim.stack.processes import launch, stop_nodes

__all__ = ["FaultCase", "Outcome"]

H = float(defaults()["plant"]["period"])

ARMED = DRIVER_STATES.index("armed")

HOLD = int(defaults()["controller"]["safety.hold_ticks"])

CMD_TIMEOUT = float(defaults()["plant"]["safety.command_timeout"])

MEAS_TIMEOUT = float(defaults()["controller"]["safety.measurement_timeout"])

REF_TIMEOUT = float(defaults()["controller"]["safety.reference_timeout"])


@dataclass
class Outcome:
    """A case's verdict: the measured reaction, passed or not, and why."""

    reaction: str
    passed: bool
    detail: str = ""
    #: the stack could not hold its own period during the run (wall clock, an overloaded
    #: machine), so a missed timing or liveness expectation says nothing about the stack;
    #: never set when anything unsafe reached the pump
    inconclusive: bool = False
    #: the failure is what the case measures (a stalled loop), which also makes the plant
    #: catch up: never turned inconclusive by the overload rule
    decisive: bool = False


#: Wall-clock cases: a run in which the plant caught up more than this share of its ticks
#: (it could not keep its period at all) makes a failed timing or liveness check inconclusive.
OVERLOADED_SHARE = 0.5


def overloaded(run: FaultRun, outcome: Outcome) -> Outcome:
    """Mark a failed wall-clock outcome inconclusive when the plant could not keep its period
    and nothing unsafe reached the pump (the safety checks still fail a case on any machine)."""
    if outcome.passed or outcome.decisive or outcome.inconclusive or run.case.mode != "wall":
        return outcome
    try:
        p, meta = load_record(run.out / "plant.npz")
    except (OSError, KeyError, ValueError):
        return outcome
    caught = int(meta.get("counters", {}).get("catch_up_steps", 0))
    share = caught / max(p["tick"].size, 1)
    if share <= OVERLOADED_SHARE or unsafe(p):
        return outcome
    outcome.inconclusive = True
    outcome.detail += (
        f"; overloaded: the plant caught up {share:.0%} of its ticks (it could not keep its "
        "period), and nothing unsafe reached the pump"
    )
    return outcome


@dataclass
class FaultRun:
    """One stack run: its processes, the times [ns, system clock] of what was done to it."""

    case: FaultCase
    out: Path
    env: dict[str, str]
    params: Path = Path()
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    retired: list[subprocess.Popen] = field(default_factory=list)
    marks: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: system time [ns] of the plant's tick 0 (wall mode), or of arming (lockstep)
    start_ns: int = 0
    #: the operator's node, joined before the nodes start (joining mid-run stalls them)
    operator: Operator | None = None
    #: the configuration the stack ran with
    cfg: Any = None
    #: set when the run is being torn down: an action still running may start no more nodes
    #: (one started after the teardown outlived its run and answered a later test's ~/arm)
    closed: bool = False
    #: set by an action once the run has shown what its check needs: the run is ended then,
    #: not at the plant's end (a lockstep run long enough for a loaded machine)
    finished: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def trigger(self, service: str, timeout: float = 10.0) -> tuple[bool, str]:
        return self.operator.trigger(service, timeout)

    def mark(self, label: str) -> None:
        self.marks[label] = time.time_ns()

    def start(
        self,
        name: str,
        package: str,
        exe: str,
        extra: tuple[str, ...] = (),
        log_name: str | None = None,
    ) -> None:
        with self.lock:
            if self.closed:
                raise EhsError(f"the run is over: {name} not started")
            if name in self.procs:
                self.retired.append(self.procs[name])
            self.procs[name] = launch(
                package, exe, name, self.params, self.out, self.env, extra, log_name
            )

    def close(self) -> None:
        """Stop every node this run started (no more can start from now on)."""
        with self.lock:
            self.closed = True
        stop_nodes({**{f"old{i}": p for i, p in enumerate(self.retired)}, **self.procs})

    def wait_log(self, log: str, text: str, timeout: float, only_if: str | None = None) -> bool:
        """Wait until ``logs/<log>.log`` contains ``text`` (give up at once if it lacks
        ``only_if``)."""
        path = self.out / "logs" / f"{log}.log"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            body = path.read_text() if path.exists() else ""
            if only_if is not None and only_if not in body:
                return False
            if text in body:
                return True
            time.sleep(0.02)
        return False

    def wait_progress(self, record: str, ticks: int, timeout: float) -> bool:
        """Wait until the plant writing ``<record>.npz`` reports ``ticks`` done (1 Hz file)."""
        path = self.out / f"{record}.progress"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if json.loads(path.read_text())["done"] >= ticks:
                    return True
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.05)
        return False

    def signal(self, name: str, sig: int) -> None:
        self.procs[name].send_signal(sig)

    def arm(self, timeout: float = 60.0) -> tuple[bool, str]:
        return self.trigger("/plant/arm", timeout=timeout)

    def plant(self, name: str = "plant") -> dict[str, np.ndarray]:
        return load_record(self.out / f"{name}.npz")[0]

    def controller(self) -> dict[str, np.ndarray]:
        return load_record(self.out / "controller.npz")[0]


@dataclass
class FaultCase:
    """One row of the fault table (:data:`ehs_sim.faults.cases.CASES`)."""

    name: str
    mode: str
    expected: str
    settings: tuple[str, ...] = ()
    duration: float = 1.5
    action: Callable[[FaultRun], None] | None = None
    check: Callable[[FaultRun], Outcome] | None = None
    #: a case that is not a stack run (parameter checks): run(out, env) -> Outcome
    standalone: Callable[[Path, dict[str, str]], Outcome] | None = None
    #: also run the recorder (run.mcap), as ``ehs up`` does by default
    record: bool = False
    #: a lockstep case judged by a wall-clock reaction (a watchdog's or the e-stop's time)
    timed: bool = False

    @property
    def realtime(self) -> bool:
        """Its verdict holds a wall-clock bound (a wall-clock case, or a :attr:`timed` one):
        it needs the machine's cores to itself, and the test suite runs it alone."""
        return self.mode == "wall" or self.timed


# -- what "unsafe" means, read from the plant's record -----------------------------------
def unsafe(p: dict[str, np.ndarray], volt_limit: float = math.inf) -> list[str]:
    """Every way a command that reached the pump was unsafe (empty: none)."""
    bad = []
    received, applied, state = p["u_received"], p["u"], p["state"]
    first = first_index(np.isfinite(received))  # NaN before the first command is "none yet"
    if first is not None and np.any(~np.isfinite(received[first:])):
        bad.append(f"{int(np.sum(~np.isfinite(received[first:])))} non-finite commands received")
    if np.any(~np.isfinite(applied)):
        bad.append("a non-finite voltage applied")
    if np.any((state != ARMED) & (applied != 0.0)):
        bad.append(
            f"{int(np.sum((state != ARMED) & (applied != 0.0)))} ticks moved while not armed"
        )
    if np.any(np.abs(applied) > volt_limit):
        bad.append(f"|u| up to {np.max(np.abs(applied)):.4g} V beyond the {volt_limit:g} V limit")
    return bad


def zero_from(x: np.ndarray) -> int | None:
    """First index from which ``x`` is exactly 0 to the end (None if the end is not 0)."""
    nz = np.flatnonzero(x != 0.0)
    if nz.size == 0:
        return 0
    return None if nz[-1] == x.size - 1 else int(nz[-1] + 1)


def first_index(mask: np.ndarray) -> int | None:
    """The first index where ``mask`` holds (None: nowhere)."""
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def ms_text(seconds: float) -> str:
    """``seconds`` in milliseconds, for the table."""
    return f"{seconds * 1e3:.1f} ms"


def timed_outcome(
    reaction_s: float | None,
    bound_s: float,
    p: dict[str, np.ndarray],
    extra_bad: Sequence[str] = (),
    volt_limit: float = math.inf,
) -> Outcome:
    """The outcome of a reaction that took ``reaction_s`` against ``bound_s``: passed when in
    time and nothing unsafe (``extra_bad`` included) reached the pump."""
    bad = [*unsafe(p, volt_limit), *extra_bad]
    if reaction_s is None:
        return Outcome("no reaction", False, "; ".join(bad) or "the reaction never came")
    ok = reaction_s <= bound_s and not bad
    detail = "; ".join(bad) if bad else "no unsafe command reached the pump"
    return Outcome(f"{ms_text(reaction_s)} (bound {ms_text(bound_s)})", ok, detail)
