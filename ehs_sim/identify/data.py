"""A recorded run as identification data: the measured angle and the applied voltage per tick.

Only ``/ehs/angle`` and the voltage the actuator side applied (``/ehs/driver/state``, else the
command ``/ehs/pump_voltage``) are read, with the controller's configuration and the reference
spec for the period and the time origin (:func:`ehs_sim.log.run_log.measured`); the simulator's
truth and its configuration (``/ehs/sim/truth``, ``/ehs/sim/config``) are never read. Ticks are
laid on one grid from the first to the last sample: a tick without an angle is NaN in ``y`` (no
residual there), a tick without a voltage NaN in ``u`` (the model cannot be run across it: the
data splits there).

**The bus's timing** (:class:`BusTiming`). A drive on a bus whose cycle spans N control ticks
(``canopen.cycle`` / ``canopen.period``) samples and applies once per cycle. Measured on the
simulated CiA 402 drive behind the ``canopen402`` driver in lockstep
(docs/identification.md): the angle the loop reads at every tick of cycle n is the one sampled
at the cycle's first tick n N (the TPDO answering SYNC n - 1; held over the cycle), and the
voltage the pump holds over the whole cycle is the one written at that first tick (the RPDO
sent with SYNC n; what the loop computes at the other N - 1 ticks never reaches the pump). The
log stamps both per tick, so in it the samples repeat and the voltage changes in between. The
fit's model is the plant at the control period, so the timing is applied to the data: only
the cycle's first sample is a measurement, and the voltage of the cycle's first tick is held
over the cycle. N and the cycle's phase are found in the log itself: a held sample repeats its
predecessor exactly (the encoder's counts), a fresh one does not (noise, motion), so every
fresh sample lies at the same phase modulo N. ``delay`` cycles more (a drive that applies the
target a SYNC later) can be given; the simulated drive has none.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_control.ros.contract import (
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_DRIVER_STATE,
    TOPIC_REFERENCE_SPEC,
    period_ns,
)
from ehs_sim.log.reader import describe_problems, read_log
from ehs_sim.log.run_log import config_from_log, measured

__all__ = ["READ_TOPICS", "BusTiming", "Record", "apply_timing", "bus_timing", "load_record"]

#: what identification reads of a log (never the truth)
READ_TOPICS = (
    TOPIC_ANGLE, TOPIC_COMMAND, TOPIC_DRIVER_STATE, TOPIC_CONTROLLER_CONFIG, TOPIC_REFERENCE_SPEC
)  # fmt: skip
#: the longest bus cycle looked for [ticks]
MAX_CYCLE = 64
#: fewer fresh samples than this say nothing about a cycle: one tick is assumed
_MIN_FRESH = 20


@dataclass(frozen=True)
class BusTiming:
    """Sample and hold of a bus cycle of ``cycle`` ticks whose first tick is ``phase`` (mod
    ``cycle``); the voltage acts ``delay`` cycles after the tick it was written at."""

    cycle: int = 1
    phase: int = 0
    delay: int = 0
    detected: bool = True  # found in the log (else given)

    def describe(self) -> dict[str, Any]:
        source = "the log's held samples" if self.detected else "given"
        return {"bus_cycle_ticks": self.cycle, "bus_phase_ticks": self.phase,
                "voltage_delay_cycles": self.delay, "bus_cycle_from": source}  # fmt: skip


def bus_timing(y: np.ndarray) -> BusTiming:
    """The bus cycle of a per-tick angle series: the longest N <= MAX_CYCLE at which every
    fresh sample (one that differs from the tick before) lies at one phase modulo N."""
    ok = np.isfinite(y[1:]) & np.isfinite(y[:-1])
    fresh = np.flatnonzero(ok & (y[1:] != y[:-1])) + 1
    if fresh.size < _MIN_FRESH:
        return BusTiming()
    for n in range(MAX_CYCLE, 1, -1):
        phases = fresh % n
        if np.all(phases == phases[0]):
            return BusTiming(n, int(phases[0]))
    return BusTiming()


def apply_timing(y: np.ndarray, u: np.ndarray, timing: BusTiming) -> tuple[np.ndarray, np.ndarray]:
    """(y, u) as the plant saw them: the angle only at each cycle's first tick (NaN at the held
    ones), the voltage of each cycle's first tick held over the cycle, ``delay`` cycles on."""
    n, p = timing.cycle, timing.phase
    k = np.arange(y.size)
    first = k - (k - p) % n  # the first tick of each tick's cycle (< 0 before the first cycle)
    y = np.where(first == k, y, np.nan)
    src = first - timing.delay * n
    u = np.where(src >= 0, u[np.clip(src, 0, None)], np.nan)
    return y, u


@dataclass
class Record:
    """One log on the control grid: tick k at t = k h [s] from the reference's start."""

    path: str
    period: float  # h [s]
    y: np.ndarray  # measured angle [rad], NaN where none was recorded
    u: np.ndarray  # applied voltage [V] held over [t_k, t_k + h), NaN where unknown
    config: Config  # defaults, the controller's logged settings, then --params/--set
    timing: BusTiming = field(default_factory=BusTiming)
    problems: list[str] = field(default_factory=list)
    damaged: bool = False

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.y.size) * self.period

    def gaps(self) -> dict[str, int]:
        """Ticks without an angle, without a voltage."""
        return {
            "ticks": int(self.y.size),
            "ticks_without_angle": int(np.sum(~np.isfinite(self.y))),
            "ticks_without_voltage": int(np.sum(~np.isfinite(self.u))),
        }


def load_record(
    path: str | Path,
    params: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
    delay: int = 0,
    cycle: int | None = None,
) -> Record:
    """The :class:`Record` of one log, its bus timing applied (:func:`apply_timing`; ``cycle``
    [ticks] None: found in the log, :func:`bus_timing`; ``delay`` [cycles]); EhsError if it
    holds no angle or no voltage."""
    data = read_log(path, READ_TOPICS)
    cfg = config_from_log(data, params, overrides)
    h = float(cfg["controller"]["period"])
    m = measured(data, cfg, period_ns(h))
    keep = m.angle_ticks >= 0
    if not np.any(keep):
        raise EhsError(f"{data.path}: no {TOPIC_ANGLE} sample after the reference's start")
    grid = np.arange(int(m.angle_ticks[keep].max()) + 1)
    y, u = m.angle_at(grid), m.voltage_at(grid)
    if not np.any(np.isfinite(u)):
        raise EhsError(
            f"{data.path}: no applied voltage ({TOPIC_DRIVER_STATE} or {TOPIC_COMMAND}): "
            "nothing drives the model"
        )
    found = bus_timing(y)
    timing = BusTiming(found.cycle if cycle is None else int(cycle),
                       found.phase if cycle is None else 0, int(delay), cycle is None)  # fmt: skip
    y, u = apply_timing(y, u, timing)
    problems = describe_problems(data)
    return Record(str(path), h, y, u, cfg, timing, problems, bool(data.problems))


def describe(record: Record) -> dict[str, Any]:
    """The record's figures for the report."""
    return {"log": record.path, "period_s": record.period, **record.gaps(),
            **record.timing.describe(), "damaged": record.damaged,
            "problems": record.problems}  # fmt: skip
