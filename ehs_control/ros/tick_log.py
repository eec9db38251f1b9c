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
        t = np.asarray(stamps, dtype=np.float64)[:, None] / 1e9
        w, every = self.w, self.clock_every
        truth_rows = None if truth is None else _encode(self.truth_enc, t, truth)
        state_rows = None if controller is None else _encode(self.state_enc, t, controller)
        driver_rows = _encode(self.driver_enc, t, driver)
        y_l, u_l = y.tolist(), u_cmd.tolist()
        ran_l = [True] * n if ran is None else ran.tolist()
        has = ran_l if sampled is None else (sampled & (True if ran is None else ran)).tolist()
        for i, s in enumerate(stamps):
            if every and (k0 + i) % every == 0:
                w.write(TOPIC_CLOCK, s, wire.encode_clock(s))
            if truth_rows is not None:
                w.write(TOPIC_TRUTH, s, truth_rows[i])
            if has[i]:
                w.write(TOPIC_ANGLE, s, self.angle.encode(s, y_l[i]))
            if ran_l[i]:
                w.write(TOPIC_COMMAND, s, self.command.encode(s, u_l[i]))
            w.write(TOPIC_DRIVER_STATE, s, driver_rows[i])
            if state_rows is not None and ran_l[i]:
                w.write(TOPIC_CONTROLLER_STATE, s, state_rows[i])


def _encode(encoder: wire.Float64ArrayEncoder, t: np.ndarray, rows: np.ndarray) -> list[bytes]:
    """One message per row of [t | rows]."""
    return [encoder.encode(r) for r in np.hstack((t, rows)).astype("<f8")]
