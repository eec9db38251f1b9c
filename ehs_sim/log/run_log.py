"""A run as an MCAP log: what the offline engine writes and what every log tool reads back.

A log holds the stack's topics (:data:`ehs_control.ros.named.LOG_TOPICS`: the contract's, the
robot's and the named-field twins and ``/tf`` derived from them) in rosbag2's layout.
``ehs simulate`` writes ``run.mcap`` with exactly the messages the ROS nodes would have
exchanged in lockstep (same topics, types, stamps, layouts); the recorder node writes the same
from the wire. :func:`result_from_log` turns either back into a
:class:`ehs_sim.core.engine.RunResult`, so ``ehs report`` computes ``metrics.json`` and plots
from a log alone:

- the settings come from the latched ``/ehs/sim/config`` (plant, run), ``/ehs/controller/config``
  and ``/ehs/reference/spec`` messages, under the user's ``--params``/``--set``;
- the tick index of a message is its stamp minus the reference's start, in periods;
- per tick: truth from ``/ehs/sim/truth`` (a log from hardware has none: the measured angle
  stands in and the velocity is unknown), the measurement from ``/ehs/angle``, the voltage from
  ``/ehs/driver/state`` (what the actuator side applied, where logged) or else
  ``/ehs/pump_voltage`` (the command stamped with that sample in lockstep; otherwise the newest
  command stamped at or before it), reference and estimates from ``/ehs/controller/state``
  (exact in lockstep, held from the newest controller tick otherwise). Re-sent samples and
  repeated answers (lockstep) are counted once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.core.laws import ESTIMATE_NAMES
from ehs_control.core.model import active_torque
from ehs_control.core.params import (
    Config,
    defaults,
    load_config,
    sections_from_text,
    sections_to_text,
)
from ehs_control.core.reference import ReferenceSpec, spec_from_text, spec_to_text
from ehs_control.core.trajectories import trajectory_from_config
from ehs_control.ros import wire
from ehs_control.ros.bag import BagWriter
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    DRIVER_STATE_FIELDS,
    DRIVER_STATES,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_CONTROLLER_STATE,
    TOPIC_DIAGNOSTICS,
    TOPIC_DRIVER_STATE,
    TOPIC_REFERENCE_PREVIEW,
    TOPIC_REFERENCE_SPEC,
    TOPIC_SIM_CONFIG,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
    period_ns,
)
from ehs_control.ros.robot import RobotModel, joint_state_every
from ehs_control.ros.tick_log import RobotMessages, TickMessages, add_log_topics
from ehs_sim.core.engine import RunResult
from ehs_sim.core.plant import Plant
from ehs_sim.core.verdict import LoopEvidence, record_evidence
from ehs_sim.log.reader import LogData, MessageList

__all__ = [
    "Measured",
    "RunLogWriter",
    "config_from_log",
    "measured",
    "result_from_log",
    "write_run_log",
]

#: Ticks encoded per batch by :func:`write_run_log` (progress granularity).
_BATCH = 20000


def write_run_log(
    result: RunResult,
    path: str | Path,
    *,
    chunk_size: int = 1 << 20,
    progress: Callable[[int, int], None] | None = None,
    atomic: bool = False,
) -> dict[str, int]:
    """Write ``result`` as the lockstep stack would have exchanged it; returns message counts.

    Times are simulated time [ns], t = 0 at tick 0 (log time = publish time = the stamp of
    the tick). ``/diagnostics`` is left out: no node ran. ``atomic``: written under a temporary
    name and renamed into place when complete; removed if writing fails or is interrupted
    (:class:`ehs_control.ros.bag.BagWriter`). One :class:`RunLogWriter` fed ``result`` in
    batches.
    """
    with RunLogWriter(path, result.config, result.law, chunk_size=chunk_size, atomic=atomic) as w:
        n = result.t.size
        for k0 in range(0, n, _BATCH):
            w.add(result.rows(k0, min(k0 + _BATCH, n)))
            if progress is not None:
                progress(min(k0 + _BATCH, n), n)
    return w.counts


class RunLogWriter:
    """``run.mcap`` of a run, written as the run goes: the latched settings first, then the
    per-tick messages of each piece of the run handed to :meth:`add` (the engine's ``sink``)."""

    def __init__(
        self,
        path: str | Path,
        cfg: Config,
        law: str,
        *,
        chunk_size: int = 1 << 20,
        atomic: bool = False,
    ) -> None:
        from ehs_control.ros.messages import reference_preview

        self.h_ns = period_ns(float(cfg["plant"]["period"]))
        self.closed_loop = law != "open-loop"
        self.counts: dict[str, int] = {}
        traj = trajectory_from_config(cfg["trajectory"])
        self.w = w = BagWriter(path, chunk_size=chunk_size, atomic=atomic)
        try:
            add_log_topics(w, skip=(TOPIC_DIAGNOSTICS,))
            w.add_metadata("ehs_run", {"source": "ehs simulate", "law": law, "clock": "sim"})
            spec = wire.encode_string(spec_to_text(cfg["trajectory"], 0))
            w.write(TOPIC_REFERENCE_SPEC, 0, spec)
            rate = float(cfg["trajectory"]["ros.preview_rate"])
            w.write(TOPIC_REFERENCE_PREVIEW, 0, reference_preview(traj, 0, rate))
            sim = {"plant": cfg["plant"], "run": cfg["run"]}
            w.write(TOPIC_SIM_CONFIG, 0, wire.encode_string(sections_to_text(sim)))
            if self.closed_loop:
                text = sections_to_text({"controller": cfg["controller"]})
                w.write(TOPIC_CONTROLLER_CONFIG, 0, wire.encode_string(text))
        except BaseException:
            w.abort()
            raise
        ctl = cfg["controller"]
        robot = RobotMessages(
            RobotModel.from_controller(ctl).urdf(float(ctl["safety.max_rate"])),
            joint_state_every(float(ctl["period"])),
        )
        self.ticks = TickMessages(w, int(cfg["plant"]["ros.clock_every"]), robot=robot)
        self._armed = float(DRIVER_STATES.index("armed"))

    def add(self, part: RunResult) -> None:
        """The per-tick messages of ``part`` (its first row is tick ``part.k0``)."""
        n = part.t.size
        if n == 0:
            return
        stamps = (np.arange(part.k0, part.k0 + n, dtype=np.int64) * self.h_ns).tolist()
        truth = np.column_stack([part.x, part.ct, part.tau_load])
        state = np.column_stack([part.ref, part.y_meas, part.u, part.est])
        driver = np.column_stack([part.u, part.u, np.full(n, self._armed)])
        ran = None if part.missed is None or not part.missed.any() else ~part.missed
        self.ticks.write(stamps, part.y_meas, part.u, driver,
                         state if self.closed_loop else None, truth, k0=part.k0,
                         ran=ran)  # fmt: skip

    def close(self) -> None:
        """Finish the file (the summary; ``atomic``: rename it into place)."""
        self.counts = self.w.counts()
        self.w.close()

    def abort(self) -> None:
        """Stop without finishing (``atomic``: the partial file is removed)."""
        self.w.abort()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: Any) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()


def _latest_text(data: LogData, topic: str) -> str | None:
    msgs = data.messages.get(topic)
    if not msgs:
        return None
    try:
        return wire.decode_string(msgs[-1].data)
    except wire.WireError as err:
        data.problems.append(f"{topic}: undecodable ({err}); ignored")
        return None


def config_from_log(
    data: LogData, params: Sequence[str | Path] = (), overrides: Sequence[str] = ()
) -> Config:
    """Defaults, then the settings the log carries, then ``params`` files and ``overrides``."""
    values = defaults().as_dict()
    for topic in (TOPIC_SIM_CONFIG, TOPIC_CONTROLLER_CONFIG):
        text = _latest_text(data, topic)
        if text is None:
            continue
        try:
            for section, flat in sections_from_text(text).items():
                values[section].update(flat)
        except ConfigError as err:
            data.problems.append(f"{topic}: {err}; the defaults stand in")
    text = _latest_text(data, TOPIC_REFERENCE_SPEC)
    if text is not None:
        try:
            values["trajectory"].update(spec_from_text(text).section)
        except EhsError as err:
            data.problems.append(f"{TOPIC_REFERENCE_SPEC}: {err}; the defaults stand in")
    return load_config(params, overrides, base=Config(values))


def _joint_series(
    data: LogData, topic: str, codec: wire.JointValueCodec
) -> tuple[np.ndarray, np.ndarray]:
    """(sorted stamps [ns], values) of a single-value JointState topic; a repeated stamp keeps
    its last value; undecodable messages are counted. The stack's own messages are decoded
    as one array (:meth:`~ehs_control.ros.wire.JointValueCodec.decode_rows`, in the frame of
    the first), any other one by itself."""
    msgs = data.messages.get(topic) or ()
    n = len(msgs)
    stamps, values, ok = np.zeros(n, np.int64), np.full(n, np.nan), np.zeros(n, bool)
    rows = msgs.fixed_rows() if isinstance(msgs, MessageList) else None
    if rows is not None:
        try:
            bulk = codec.with_frame(codec.decode_framed(bytes(rows[0]))[2])
        except wire.WireError:
            bulk = codec
        stamps, values, ok = bulk.decode_rows(rows)
    bad = 0
    for i in np.flatnonzero(~ok).tolist():
        try:
            stamps[i], values[i] = codec.decode(msgs[i].data)
            ok[i] = True
        except wire.WireError:
            bad += 1
    if bad:
        data.problems.append(f"{topic}: {bad} undecodable messages skipped")
    last_first = slice(None, None, -1)  # np.unique keeps the first: of the reversed order
    keys, at = np.unique(stamps[ok][last_first], return_index=True)
    return keys, values[ok][last_first][at]


def _array_rows(data: LogData, topic: str, fields: Sequence[str]) -> np.ndarray:
    """(N, len(fields)) rows of a Float64MultiArray topic; rows of another layout are skipped.
    The stack's own messages are decoded as one array
    (:meth:`~ehs_control.ros.wire.Float64ArrayEncoder.decode_rows`), others one by one."""
    msgs = data.messages.get(topic) or ()
    n, k = len(msgs), len(fields)
    values, ok = np.full((n, k), np.nan), np.zeros(n, bool)
    rows = msgs.fixed_rows() if isinstance(msgs, MessageList) else None
    if rows is not None:
        values, ok = wire.Float64ArrayEncoder(fields).decode_rows(rows)
    bad = 0
    for i in np.flatnonzero(~ok).tolist():
        try:
            names, row = wire.decode_float64_array(msgs[i].data)
        except wire.WireError:
            bad += 1
            continue
        if row.size != k or (names and names != tuple(fields)):
            bad += 1
            continue
        values[i], ok[i] = row, True
    if bad:
        data.problems.append(f"{topic}: {bad} messages of another layout skipped")
    return values[ok]


def _ticks(stamps_ns: np.ndarray, origin_ns: int, h_ns: int) -> np.ndarray:
    """Tick index of each stamp (nearest period; stamps in float seconds carry ~0.2 us error)."""
    return np.rint((stamps_ns - origin_ns) / h_ns).astype(np.int64)


def _hold(keys: np.ndarray, values: np.ndarray, at: np.ndarray, exact: bool) -> np.ndarray:
    """``values`` (rows keyed by sorted ``keys``) at ``at``: equal key, or the newest at or before
    (zero-order hold) unless ``exact``; NaN where there is none."""
    shape = (at.size, *values.shape[1:])
    out = np.full(shape, np.nan)
    if keys.size == 0:
        return out
    j = np.searchsorted(keys, at, side="right") - 1
    ok = j >= 0
    if exact:
        ok &= keys[np.clip(j, 0, None)] == at
    out[ok] = values[j[ok]]
    return out


def _clock_of(data: LogData, cfg: Config) -> str:
    """``sim`` (lockstep: every sample answered by a command with its stamp) or ``wall``."""
    clock = data.metadata.get("ehs_run", {}).get("clock")
    if clock in ("sim", "wall"):
        return clock
    for topic, section in ((TOPIC_SIM_CONFIG, "plant"), (TOPIC_CONTROLLER_CONFIG, "controller")):
        if data.messages.get(topic):
            return str(cfg[section]["ros.clock_mode"])
    return "wall"


@dataclass
class Measured:
    """What a log measured and what the actuator side applied, keyed by tick: tick k is at
    ``origin_ns + k h_ns`` (the reference's start, else the first angle sample). One reading
    for every log tool (:func:`measured`): the report's run and identification's data."""

    origin_ns: int
    h_ns: int
    lockstep: bool  # every sample answered by a command stamped with it
    spec: ReferenceSpec | None
    angle_ticks: np.ndarray  # tick of each /ehs/angle sample (sorted, a repeated stamp once)
    angle: np.ndarray  # [rad]
    command_ticks: np.ndarray  # tick of each /ehs/pump_voltage command
    command: np.ndarray  # [V]
    applied: np.ndarray  # /ehs/driver/state rows (DRIVER_STATE_FIELDS), by tick, once each
    applied_ticks: np.ndarray
    repeated_angle_samples: int  # angle messages re-sent with a stamp already seen

    def angle_at(self, ticks: np.ndarray) -> np.ndarray:
        """The measured angle at ``ticks`` (NaN where none was sampled)."""
        return _hold(self.angle_ticks, self.angle, ticks, True)

    def voltage_at(self, ticks: np.ndarray) -> np.ndarray:
        """The voltage in force from each of ``ticks``: what the actuator side applied where it
        logged it (limits, disarmed), else the command (stamped with that sample in lockstep;
        otherwise the newest at or before it); NaN where unknown."""
        u = _hold(self.command_ticks, self.command, ticks, self.lockstep)
        if self.applied.size:
            held = _hold(self.applied_ticks, self.applied[:, 2], ticks, True)
            u = np.where(np.isfinite(held), held, u)
        return u

    def driver_states_at(self, ticks: np.ndarray) -> np.ndarray:
        """The actuator side's state index (DRIVER_STATES) at ``ticks``, held between its
        messages; NaN before the first or without any."""
        if not self.applied.size:
            return np.full(ticks.size, np.nan)
        return _hold(self.applied_ticks, self.applied[:, 3], ticks, False)


def measured(data: LogData, cfg: Config, h_ns: int) -> Measured:
    """The :class:`Measured` series of ``data`` on the grid of period ``h_ns`` [ns] (``cfg``:
    :func:`config_from_log`'s, for the clock mode); EhsError without an angle message."""
    spec = None
    text = _latest_text(data, TOPIC_REFERENCE_SPEC)
    if text is not None:
        try:
            spec = spec_from_text(text)
        except EhsError:
            spec = None  # reported by config_from_log
    a_stamps, a_values = _joint_series(
        data, TOPIC_ANGLE, wire.JointValueCodec(JOINT_NAME, "position")
    )
    if not a_stamps.size:
        raise EhsError(f"{data.path}: no {TOPIC_ANGLE} message: nothing to read")
    c_stamps, c_values = _joint_series(
        data, TOPIC_COMMAND, wire.JointValueCodec(PUMP_NAME, "effort")
    )
    origin = spec.start_ns if spec is not None else int(a_stamps[0])
    applied = _array_rows(data, TOPIC_DRIVER_STATE, DRIVER_STATE_FIELDS)
    d_ticks = np.zeros(0, np.int64)
    if applied.size:
        d_ticks, order = np.unique(_ticks(applied[:, 0] * 1e9, origin, h_ns), return_index=True)
        applied = applied[order]
    return Measured(
        origin_ns=origin, h_ns=h_ns, lockstep=_clock_of(data, cfg) == "sim", spec=spec,
        angle_ticks=_ticks(a_stamps, origin, h_ns), angle=a_values,
        command_ticks=_ticks(c_stamps, origin, h_ns) if c_stamps.size else c_stamps,
        command=c_values, applied=applied, applied_ticks=d_ticks,
        repeated_angle_samples=int(data.count(TOPIC_ANGLE) - a_stamps.size),
    )  # fmt: skip


def result_from_log(
    data: LogData, params: Sequence[str | Path] = (), overrides: Sequence[str] = ()
) -> tuple[RunResult, dict[str, Any]]:
    """The run a log describes, and what was found on the way (counts, gaps, problems)."""
    cfg = config_from_log(data, params, overrides)
    plant = Plant(cfg["plant"])
    h_ns = period_ns(plant.period)
    m = measured(data, cfg, h_ns)
    truth = _array_rows(data, TOPIC_TRUTH, TRUTH_FIELDS)
    # the time base: every tick the plant reported, else every measured tick
    if truth.size:
        t_ticks, order = np.unique(_ticks(truth[:, 0] * 1e9, m.origin_ns, h_ns), return_index=True)
        truth = truth[order]
        base = t_ticks
    else:
        base = np.unique(m.angle_ticks)
    base = base[base >= 0]
    n = base.size
    y_meas = m.angle_at(base)
    if truth.size:
        x = _hold(t_ticks, truth[:, 1:5], base, True)
        ct, tau = _hold(t_ticks, truth[:, 5], base, True), _hold(t_ticks, truth[:, 6], base, True)
    else:
        x = np.full((n, 4), np.nan)
        x[:, 0] = y_meas  # hardware: the measurement is the best angle there is
        ct = tau = np.full(n, np.nan)
    traj = m.spec.trajectory if m.spec is not None else trajectory_from_config(cfg["trajectory"])
    ref, est, s_ticks = _controller_series(data, m, base, traj.sample(base * plant.period))
    duration = float(cfg["run"]["duration"])
    info = _info(data, m, base, s_ticks, int(round(duration / plant.period)) + 1)
    law = cfg["controller"]["law"] if data.messages.get(TOPIC_CONTROLLER_CONFIG) else None
    law = law or data.metadata.get("ehs_run", {}).get("law") or "unknown"
    result = RunResult(
        law=law,
        trajectory=traj.describe() | {"kind": cfg["trajectory"]["kind"]},
        t=base * plant.period,
        x=x,
        y_meas=y_meas,
        ref=ref,
        u=m.voltage_at(base),
        est=est,
        ct=ct,
        tau_load=tau,
        x3=active_torque(x[:, 2], x[:, 3], plant.pp),
        windows=plant.scenario.windows(duration, cfg["run"]["metrics.transient"]),
        config=cfg,
    )
    if n < info["expected_ticks"]:
        result.stopped_early = f"the log holds {n} of the run's {info['expected_ticks']} ticks"
    result.loop = _loop_from_log(data, m, base, info)
    return result, info


def _controller_series(
    data: LogData, m: Measured, base: np.ndarray, ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(reference, estimates, the controller's ticks) from ``/ehs/controller/state`` (exact in
    lockstep, held from the newest controller tick otherwise); ``ref`` (the spec's) where the
    controller logged none."""
    state = _array_rows(data, TOPIC_CONTROLLER_STATE, CONTROLLER_STATE_FIELDS)
    est = np.full((base.size, len(ESTIMATE_NAMES)), np.nan)
    s_ticks = np.zeros(0, dtype=np.int64)
    if state.size:
        s_ticks, order = np.unique(
            _ticks(state[:, 0] * 1e9, m.origin_ns, m.h_ns), return_index=True
        )
        held = _hold(s_ticks, state[order, 1:], base, m.lockstep)
        have = np.isfinite(held[:, 0])
        ref[have] = held[have, :4]
        est = held[:, 6:]
    return ref, est, s_ticks


def _info(
    data: LogData, m: Measured, base: np.ndarray, s_ticks: np.ndarray, expected: int
) -> dict[str, Any]:
    """What :func:`result_from_log` found on the way (counts, gaps, problems)."""
    n = int(base.size)
    return {
        "log": str(data.path),
        "complete_file": data.complete,
        "messages": data.counts(),
        "ticks": n,
        "expected_ticks": expected,
        "clock": "sim" if m.lockstep else "wall",
        "ticks_without_angle": int(np.sum(~np.isin(base, m.angle_ticks))),
        "ticks_without_command": int(np.sum(~np.isin(base, m.command_ticks))),
        "ticks_without_controller_state": int(np.sum(~np.isin(base, s_ticks)))
        if s_ticks.size
        else n,
        "repeated_angle_samples": m.repeated_angle_samples,
        "problems": data.problems,
    }


def _loop_from_log(
    data: LogData, m: Measured, base: np.ndarray, info: dict[str, Any]
) -> LoopEvidence:
    """The loop's evidence for the verdict (:mod:`ehs_sim.core.verdict`): the actuator side's
    state per tick from ``/ehs/driver/state`` (held between its messages; a log without it counts
    as armed), the ticks with a command, and the executive's own figures where it wrote them
    (``ehs_executive`` metadata: missed deadlines, a latched fault)."""
    states = m.driver_states_at(base)
    meta = data.metadata.get("ehs_executive", {})
    missing = int(info["ticks_without_command"])
    try:
        missing = max(missing, int(float(meta.get("missed_deadlines", 0))))
    except ValueError:
        pass
    known = [int(v) for v in states[np.isfinite(states)] if 0 <= int(v) < len(DRIVER_STATES)]
    seen = sorted({DRIVER_STATES[v] for v in known} - {"armed"})
    reason = f"state {', '.join(seen)}" if seen else ""
    return record_evidence(
        "sim" if m.lockstep else "wall", states, base.size - missing,
        DRIVER_STATES.index("armed"), reason, str(meta.get("fault", "") or ""),
    )  # fmt: skip
