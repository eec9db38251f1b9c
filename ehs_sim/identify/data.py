"""A recorded run as identification data: the measured angle and the applied voltage per tick.

Only ``/ehs/angle`` and the voltage the actuator side applied (``/ehs/driver/state``, else the
command ``/ehs/pump_voltage``) are read, with the controller's configuration and the reference
spec for the period and the time origin; the simulator's truth and its configuration
(``/ehs/sim/truth``, ``/ehs/sim/config``) are never read. Ticks are laid on one grid from the
first to the last sample: a tick without an angle is NaN in ``y`` (no residual there), a tick
without a voltage NaN in ``u`` (the model cannot be run across it: the data splits there).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_control.core.reference import spec_from_text
from ehs_control.ros import wire
from ehs_control.ros.contract import (
    DRIVER_STATE_FIELDS,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_DRIVER_STATE,
    TOPIC_REFERENCE_SPEC,
    period_ns,
)
from ehs_sim.log.reader import LogData, describe_problems, read_log
from ehs_sim.log.run_log import (
    _array_rows,
    _clock_of,
    _hold,
    _joint_series,
    _latest_text,
    _ticks,
    config_from_log,
)

__all__ = ["READ_TOPICS", "Record", "load_record"]

#: what identification reads of a log (never the truth)
READ_TOPICS = (
    TOPIC_ANGLE, TOPIC_COMMAND, TOPIC_DRIVER_STATE, TOPIC_CONTROLLER_CONFIG, TOPIC_REFERENCE_SPEC
)  # fmt: skip


@dataclass
class Record:
    """One log on the control grid: tick k at t = k h [s] from the reference's start."""

    path: str
    period: float  # h [s]
    y: np.ndarray  # measured angle [rad], NaN where none was recorded
    u: np.ndarray  # applied voltage [V] held over [t_k, t_k + h), NaN where unknown
    config: Config  # defaults, the controller's logged settings, then --params/--set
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
    drop_repeats: bool = False,
) -> Record:
    """The :class:`Record` of one log; EhsError if it holds no angle or no voltage.

    ``delay`` [ticks]: the voltage stamped at tick k acts from tick k + delay (a bus that
    applies the command at a later SYNC). ``drop_repeats``: an angle equal to the one before
    is a sample held over a bus cycle, not a new measurement: no residual there."""
    data = read_log(path, READ_TOPICS)
    cfg = config_from_log(data, params, overrides)
    h = float(cfg["controller"]["period"])
    y, u = _series(data, cfg, period_ns(h))
    if delay > 0:
        u = np.concatenate([np.full(delay, np.nan), u[:-delay]])
    if drop_repeats:
        y = y.copy()
        y[1:][np.diff(y) == 0.0] = np.nan
    problems = describe_problems(data)
    return Record(str(path), h, y, u, cfg, problems, bool(data.problems))


def _origin(data: LogData, a_stamps: np.ndarray) -> int:
    """The run clock's tick 0 [ns]: the reference's start, else the first angle sample."""
    text = _latest_text(data, TOPIC_REFERENCE_SPEC)
    if text is not None:
        try:
            return spec_from_text(text).start_ns
        except EhsError:
            pass  # reported by config_from_log
    return int(a_stamps[0])


def _series(data: LogData, cfg: Config, h_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(y, u) per tick from 0 to the last angle sample (the rules of the module docstring)."""
    a_stamps, a_values = _joint_series(
        data, TOPIC_ANGLE, wire.JointValueCodec(JOINT_NAME, "position")
    )
    if not a_stamps.size:
        raise EhsError(f"{data.path}: no {TOPIC_ANGLE} message: nothing to identify from")
    origin = _origin(data, a_stamps)
    a_ticks = _ticks(a_stamps, origin, h_ns)
    keep = a_ticks >= 0
    a_ticks, a_values = a_ticks[keep], a_values[keep]
    if not a_ticks.size:
        raise EhsError(f"{data.path}: no {TOPIC_ANGLE} sample after the reference's start")
    grid = np.arange(int(a_ticks.max()) + 1)
    y = _hold(a_ticks, a_values, grid, True)
    c_stamps, c_values = _joint_series(
        data, TOPIC_COMMAND, wire.JointValueCodec(PUMP_NAME, "effort")
    )
    lockstep = _clock_of(data, cfg) == "sim"
    u = _hold(_ticks(c_stamps, origin, h_ns), c_values, grid, lockstep)
    applied = _array_rows(data, TOPIC_DRIVER_STATE, DRIVER_STATE_FIELDS)
    if applied.size:  # what the actuator side applied beats what was sent
        d_ticks, order = np.unique(_ticks(applied[:, 0] * 1e9, origin, h_ns), return_index=True)
        held = _hold(d_ticks, applied[order, 2], grid, True)
        u = np.where(np.isfinite(held), held, u)
    if not np.any(np.isfinite(u)):
        raise EhsError(
            f"{data.path}: no applied voltage ({TOPIC_DRIVER_STATE} or {TOPIC_COMMAND}): "
            "nothing drives the model"
        )
    return y, u


def describe(record: Record) -> dict[str, Any]:
    """The record's figures for the report."""
    return {"log": record.path, "period_s": record.period, **record.gaps(),
            "damaged": record.damaged, "problems": record.problems}  # fmt: skip
