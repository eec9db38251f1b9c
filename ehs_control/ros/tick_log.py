"""The per-tick contract messages of a batch of ticks, into an MCAP log (one encoding).

Used by the offline engine's ``run.mcap`` (``ehs_sim.log.run_log.write_run_log``) and by the
in-process executive's recorder (:mod:`ehs_control.executive.recorder`), so both write the very
messages the topic stack exchanges: ``/clock`` (every ``clock_every`` ticks), ``/ehs/sim/truth``
(simulation), ``/ehs/angle``, ``/ehs/pump_voltage``, ``/ehs/driver/state`` and
``/ehs/controller/state``, stamped with the tick's time (log time = publish time = stamp);
with them the named-field twins of the three ``Float64MultiArray`` streams
(:mod:`ehs_control.ros.named`, every ``named_every``-th tick) and, given the URDF
(:class:`RobotMessages`), ``/joint_states`` and the joints' ``/tf`` at the controller's
decimated rate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ehs_control.ros import wire
from ehs_control.ros.bag import BagWriter, QosYaml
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
    TOPIC_JOINT_STATES,
    TOPIC_ROBOT_DESCRIPTION,
    TOPIC_TF,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
)
from ehs_control.ros.named import LOG_TOPICS, NAMED_STREAMS

__all__ = ["RobotMessages", "TickMessages", "add_log_topics"]

#: columns of a controller row (CONTROLLER_STATE_FIELDS without ``t``) the joints come from
_YD, _YD_DOT, _Y, _X2H = (
    CONTROLLER_STATE_FIELDS.index(f) - 1 for f in ("yd", "yd_dot", "y_meas", "x2h")
)


def add_log_topics(writer: BagWriter, skip: Sequence[str] = ()) -> None:
    """Register every topic a log of the stack holds (:data:`~ehs_control.ros.named.LOG_TOPICS`)
    but ``skip``, with the QoS the stack's publishers offer."""
    for topic, (type_name, kind) in LOG_TOPICS.items():
        if topic not in skip:
            writer.add_topic(topic, type_name, QosYaml.for_kind(kind))


def _by_length(stamps: np.ndarray, payloads: list[bytes]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Messages of a few lengths as columns of one length each: [(stamps, (k, L) uint8)]."""
    out = []
    lengths = np.array([len(p) for p in payloads])
    for n in np.unique(lengths).tolist():
        at = np.flatnonzero(lengths == n)
        rows = np.frombuffer(b"".join(payloads[i] for i in at.tolist()), np.uint8)
        out.append((stamps[at], rows.reshape(at.size, n)))
    return out


class RobotMessages:
    """``/robot_description`` (once) and, every ``every`` ticks, ``/joint_states`` and the
    joints' ``/tf`` (:mod:`ehs_control.ros.robot`), as the controller publishes them."""

    def __init__(self, urdf: str, every: int) -> None:
        from ehs_control.ros.robot import urdf_joints

        self.urdf, self.every, self.joints = urdf, int(every), urdf_joints(urdf)
        self.described = False

    def columns(
        self, st: np.ndarray, k0: int, ran: np.ndarray, controller: np.ndarray
    ) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The robot's columns of a batch: ticks ``k0 ...`` stamped ``st`` [ns], ``ran`` (the
        controller ran), ``controller`` rows (CONTROLLER_STATE_FIELDS without ``t``)."""
        from ehs_control.ros.robot import (
            REFERENCE_JOINT,
            joint_state_message,
            joint_state_ticks,
            tf_message,
        )

        cols: list[tuple[str, np.ndarray, np.ndarray]] = []
        if not self.described:
            text = np.frombuffer(wire.encode_string(self.urdf), np.uint8)[None, :]
            cols.append((TOPIC_ROBOT_DESCRIPTION, st[:1], text))
            self.described = True
        c = np.asarray(controller, float)
        at = joint_state_ticks(k0 + np.arange(st.size), ran, c[:, _Y], self.every).tolist()
        joints, tfs = [], []
        for j in at:
            y, yd = float(c[j, _Y]), float(c[j, _YD])
            joints.append(joint_state_message(st[j], y, yd, c[j, _X2H], c[j, _YD_DOT]))
            tfs.append(tf_message(self.joints, {JOINT_NAME: y, REFERENCE_JOINT: yd}, st[j]))
        if at:
            cols += [(TOPIC_JOINT_STATES, t, p) for t, p in _by_length(st[at], joints)]
            cols += [(TOPIC_TF, t, p) for t, p in _by_length(st[at], tfs)]
        return cols


class TickMessages:
    """Encodes and writes the per-tick messages of batches of ticks to ``writer``.

    ``frame_id``: the angle's ``frame_id`` (the actuator side's session token, '' offline);
    ``named_every``: the named-field twins every that many ticks (0: none); ``robot``: the
    joints and their transforms (None: none).
    """

    def __init__(
        self,
        writer: BagWriter,
        clock_every: int = 0,
        frame_id: str = "",
        named_every: int = 1,
        robot: RobotMessages | None = None,
    ) -> None:
        self.w = writer
        self.clock_every = int(clock_every)
        self.named_every = int(named_every)
        self.robot = robot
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
        if self.named_every:
            cols += self._named(st, t, k0, ran_m, driver, controller, truth)
        if self.robot is not None and controller is not None:
            cols += self.robot.columns(st, k0, ran_m, controller)
        self.w.write_columns(cols)

    def _named(
        self,
        st: np.ndarray,
        t: np.ndarray,
        k0: int,
        ran: np.ndarray,
        driver: np.ndarray,
        controller: np.ndarray | None,
        truth: np.ndarray | None,
    ) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The named-field twins of the batch's Float64MultiArray rows, every
        ``named_every``-th tick (:data:`~ehs_control.ros.named.NAMED_STREAMS`)."""
        every = (k0 + np.arange(st.size)) % self.named_every == 0
        out = []
        for topic, rows, keep in (
            (TOPIC_TRUTH, truth, every),
            (TOPIC_DRIVER_STATE, driver, every),
            (TOPIC_CONTROLLER_STATE, controller, every & ran),
        ):
            if rows is not None:
                twin = NAMED_STREAMS[topic]
                full = np.hstack((t[keep], np.asarray(rows)[keep]))
                out.append((twin.topic, st[keep], twin.encode_rows(full)))
        return out
