"""The per-tick contract messages of a batch of ticks, into an MCAP log (one encoding).

Used by the offline engine's ``run.mcap`` (``ehs_sim.log.run_log.write_run_log``) and by the
in-process executive's recorder (:mod:`ehs_control.executive.recorder`), so both write the very
messages the topic stack exchanges: ``/clock`` (every ``clock_every`` ticks), ``/ehs/sim/truth``
(simulation), ``/ehs/angle``, ``/ehs/pump_voltage``, ``/ehs/driver/state`` and
``/ehs/controller/state``, stamped with the tick's time (log time = publish time = stamp).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ehs_control.ros import wire
from ehs_control.ros.bag import BagWriter
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    DRIVER_STATE_FIELDS,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_CLOCK,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_STATE,
    TOPIC_DRIVER_STATE,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
)

__all__ = ["TickMessages"]


class TickMessages:
    """Encodes and writes the per-tick messages of batches of ticks to ``writer``.

    ``frame_id``: the angle's ``frame_id`` (the actuator side's session token, '' offline).
    """

    def __init__(self, writer: BagWriter, clock_every: int = 0, frame_id: str = "") -> None:
        self.w = writer
        self.clock_every = int(clock_every)
        self.truth_enc = wire.Float64ArrayEncoder(TRUTH_FIELDS)
        self.state_enc = wire.Float64ArrayEncoder(CONTROLLER_STATE_FIELDS)
        self.driver_enc = wire.Float64ArrayEncoder(DRIVER_STATE_FIELDS)
        self.angle = wire.JointValueCodec(JOINT_NAME, "position", frame_id)
        self.command = wire.JointValueCodec(PUMP_NAME, "effort")

    def write(
        self,
        stamps: Sequence[int],
        y: np.ndarray,
        u_cmd: np.ndarray,
        driver: np.ndarray,
        controller: np.ndarray | None = None,
        truth: np.ndarray | None = None,
        k0: int = 0,
        sampled: np.ndarray | None = None,
        ran: np.ndarray | None = None,
    ) -> None:
        """Write ticks ``k0 ...`` stamped ``stamps`` [ns].

        Per tick: ``y`` the measured angle [rad] (``sampled`` False: no sample, no
        ``/ehs/angle``); ``u_cmd`` the command [V] (``ran`` False: a period the controller
        missed: no command and no controller state either); ``driver`` rows of
        ``DRIVER_STATE_FIELDS`` without ``t``; ``controller`` rows of
        ``CONTROLLER_STATE_FIELDS`` without ``t`` (None: no controller); ``truth`` rows of
        ``TRUTH_FIELDS`` without ``t`` (None: hardware).
        """
        n = len(stamps)
        if n == 0:
            return
        st = np.asarray(stamps, dtype=np.int64)
        t = st.astype(np.float64)[:, None] / 1e9
        ran_m = np.ones(n, bool) if ran is None else np.asarray(ran, bool)
        has = ran_m if sampled is None else (np.asarray(sampled, bool) & ran_m)
        cols: list[tuple[str, np.ndarray, np.ndarray]] = []  # in the order a tick publishes
        if self.clock_every:
            at = (k0 + np.arange(n)) % self.clock_every == 0
            cols.append((TOPIC_CLOCK, st[at], wire.encode_clocks(st[at])))
        if truth is not None:
            cols.append((TOPIC_TRUTH, st, self.truth_enc.encode_rows(np.hstack((t, truth)))))
        cols.append((TOPIC_ANGLE, st[has], self.angle.encode_many(st[has], np.asarray(y)[has])))
        u = np.asarray(u_cmd)[ran_m]
        cols.append((TOPIC_COMMAND, st[ran_m], self.command.encode_many(st[ran_m], u)))
        cols.append((TOPIC_DRIVER_STATE, st, self.driver_enc.encode_rows(np.hstack((t, driver)))))
        if controller is not None:
            rows = np.hstack((t[ran_m], np.asarray(controller)[ran_m]))
            cols.append((TOPIC_CONTROLLER_STATE, st[ran_m], self.state_enc.encode_rows(rows)))
        self.w.write_columns(cols)
