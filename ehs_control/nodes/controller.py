"""The controller node (``ros2 run ehs_control ofnbsmc``): the selected law at 10 kHz.

Subscribes to the measured angle (and, for ``model-bsc`` only, the simulated truth) and to the
reference spec; publishes the pump voltage, the law's per-tick state and 1 Hz diagnostics.
The law is :class:`ehs_control.core.laws.Controller`, the object the offline engine runs.

Two clock modes (``ros.clock_mode``):

- ``sim`` (lockstep): every angle sample is a tick. The tick index is its stamp divided by the
  period; the answer carries the same stamp. A repeated sample (the plant re-sends after a
  timeout) is answered with the same command without stepping the law again, so no tick is
  ever counted twice.
- ``wall``: the node's own 10 kHz deadline loop is the master. Each period it uses the newest
  angle (zero-order hold), publishes the voltage, and measures period jitter, per-tick work,
  missed deadlines and measurement age, published on ``/diagnostics``.

One publisher per stream: the controller follows the session token (``frame_id``) of the first
angle sample it takes and answers with it and with the answered sample's stamp; samples with
another token while that source is alive are ignored and counted (``foreign_samples``), a new
token after its silence is a restart (latched fault). See the README's topic contract.
Both streams are authenticated (``auth.*``, docs/security.md): an angle sample without a valid
message authentication code, or with a used sequence number, is ignored before anything else
and counted (``unauthenticated_samples``, ``replayed_samples``); the commands are signed.

Safety (:class:`ehs_control.core.safety.ControllerSafety`): a non-finite, out-of-range or
implausibly fast-moving angle is replaced by the last valid one for ``safety.hold_ticks``
ticks, then the node latches a fault and sends 0 V until reset: a signed ``reset`` request on
``~/request`` (:mod:`ehs_control.ros.requests`; ``ehs reset``), since a reset lets the pump move
again; the plain ``~/reset`` Trigger is refused unless ``auth.insecure``. So do
a stale angle (wall mode, while the actuator side follows), a silent
reference (the trajectory node re-publishes the spec as a heartbeat), a diverging law, a
command pinned at ``safety.voltage_limit``, measurement stamps going backwards (the actuator
side restarted) and an internal error. Every parameter is read-only while the node runs (see
docs/safety-parameters.md).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.core.laws import E_X2H, N_TRUTH, Controller
from ehs_control.core.params import sections_to_text
from ehs_control.core.reference import SourceLock, TickSampler, spec_from_text
from ehs_control.core.safety import MAX_CATCH_UP, ControllerSafety, supervised_catch_up
from ehs_control.ros import wire
from ehs_control.ros.auth import FailureAlarm, StreamReceiver, node_key, sender
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_CONTROLLER_STATE,
    TOPIC_DIAGNOSTICS,
    TOPIC_DRIVER_ARMED,
    TOPIC_JOINT_STATES,
    TOPIC_REFERENCE_SPEC,
    TOPIC_ROBOT_DESCRIPTION,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
    latched_qos,
    node_topic,
    period_ns,
    stream_qos,
)
from ehs_control.ros.diagnostics import Throttle, TimingStats, diagnostic_array
from ehs_control.ros.loop import SubscriberGate, WaitLoop, run_node
from ehs_control.ros.node_params import declare_sections, usage_text
from ehs_control.ros.record import FlightRecord
from ehs_control.ros.requests import RequestServer
from ehs_control.ros.robot import RobotModel, joint_state_every, joint_state_message
from ehs_control.ros.trajectory_planner import (
    LEAD_TICKS,
    MAX_TRIES,
    PlanRequest,
    PlanResult,
    TrajectoryPlanner,
    next_lead,
    start_tick,
)

__all__ = ["ControllerNode", "main"]

NODE_NAME = "controller"
RECORD_FIELDS = ("tick", "stamp_ns", *CONTROLLER_STATE_FIELDS[1:], "faulted")
#: What /diagnostics counts, in its order.
COUNTERS = (
    "ticks",
    "foreign_references",
    "refused_trajectories",
    "trajectories_followed",
    "duplicates_answered",
    "stale_samples",
    "tick_gaps",
    "off_grid_samples",
    "samples_before_reference",
    "undecodable",
    "missed_deadlines",
    "stale_measurement_ticks",
    "catch_up_steps",
    "skipped_periods",
    "held_for_recorders",
    "faulted_ticks",
    "resets",
    "law_restarts_on_arming",
    "foreign_samples",
    "future_samples",
)


class ControllerNode:
    """State and loops of the controller process (built by :func:`main`)."""

    def __init__(self, node: Any, args: Sequence[str]) -> None:
        self.node = node
        self.log = node.get_logger()
        self._read_parameters(args)
        self._create_publishers()
        self._subscribe_reference_inputs()
        self._init_trajectory_following()
        self._subscribe_actuator_inputs()
        key = self._set_up_authentication()
        self._set_up_state_and_record()
        self._set_up_safety_and_services(key)
        self._init_tick_state()
        self.log.info(
            f"law {self.law_name}, {1 / self.period:.0f} Hz, clock mode {self.mode}; "
            f"waiting for the reference on {TOPIC_REFERENCE_SPEC}"
        )

    def _read_parameters(self, args: Sequence[str]) -> None:
        """Declare and validate the ``controller`` section; the settings read on every tick."""
        self.cfg = declare_sections(self.node, NODE_NAME, args=args)[NODE_NAME]
        self.mode = self.cfg["ros.clock_mode"]
        self.period = float(self.cfg["period"])
        self.period_ns = period_ns(self.period)
        self.state_every = int(self.cfg["ros.state_every"])
        self.law_name = self.cfg["law"]
        self.controller: Controller | None = None
        self.sampler: TickSampler | None = None
        self.spec = None
        self.needs_truth = self.law_name == "model-bsc"
        if self.needs_truth and self.mode == "wall":
            raise ConfigError("controller.law = 'model-bsc' needs lockstep (ros.clock_mode = sim)")

    def _create_publishers(self) -> None:
        """The command, state and diagnostics streams; the settings in force and the robot
        description, latched (a log of the run says which law and gains ran)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        node = self.node
        out = stream_qos(lockstep=self.mode == "sim")  # reliable in lockstep, for the recorders
        self.pub_cmd = node.create_publisher(JointState, node_topic(TOPIC_COMMAND), out)
        self.pub_state = node.create_publisher(
            Float64MultiArray, node_topic(TOPIC_CONTROLLER_STATE), out
        )
        self.pub_diag = node.create_publisher(DiagnosticArray, node_topic(TOPIC_DIAGNOSTICS), 10)
        self.pub_config = node.create_publisher(
            String, node_topic(TOPIC_CONTROLLER_CONFIG), latched_qos()
        )
        self.pub_config.publish(String(data=sections_to_text({NODE_NAME: self.cfg})))
        # the actuator as a robot: its URDF (latched) and decimated /joint_states
        self.pub_robot = node.create_publisher(
            String, node_topic(TOPIC_ROBOT_DESCRIPTION), latched_qos()
        )
        urdf = RobotModel.from_controller(self.cfg).urdf(float(self.cfg["safety.max_rate"]))
        self.pub_robot.publish(String(data=urdf))
        self.pub_joints = node.create_publisher(JointState, node_topic(TOPIC_JOINT_STATES), 10)
        self.joint_every = joint_state_every(self.period)

    def _subscribe_reference_inputs(self) -> None:
        """The wait loop, with the measured angle, the reference spec and ~/joint_trajectory."""
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        node = self.node
        self.loop = WaitLoop(node)
        self.loop.install_signal_handlers()
        self.loop.add(
            node.create_subscription(
                JointState, node_topic(TOPIC_ANGLE), _noop, stream_qos(), raw=True
            ),
            self.on_angle,
        )
        self.sub_spec = node.create_subscription(
            String, node_topic(TOPIC_REFERENCE_SPEC), _noop, latched_qos()
        )
        self.loop.add(self.sub_spec, self.on_spec)
        # ~/joint_trajectory: any reference, as ros2_control's joint_trajectory_controller
        # takes one; it replaces the reference in force from its start (see on_joint_trajectory)
        self.loop.add(
            node.create_subscription(JointTrajectory, "~/joint_trajectory", _noop, 10, raw=True),
            self.on_joint_trajectory,
        )

    def _init_trajectory_following(self) -> None:
        """The joint-trajectory planner (a worker process) and the reference's bookkeeping."""
        self.planner = TrajectoryPlanner(int(self.cfg["ros.max_trajectory_points"]), JOINT_NAME)
        self.plan_seq = 0  # the newest joint trajectory handed to the planner
        #: bumped whenever the reference in force changes: a plan made from another is redone
        self.reference_generation = 0
        self.refused_trajectory_note = Throttle()
        #: a planned joint trajectory waiting for its start tick
        self.pending_reference: PlanResult | None = None
        #: the reference speed the law was built for (C4's RBF centres) [rad/s]
        self.design_speed = 0.0
        self.ticks_at_disarm: int | None = None  # law ticks when the driver said "disarmed"

    def _subscribe_actuator_inputs(self) -> None:
        """The driver's armed state, and the plant's truth for the model-based law (C0)."""
        from std_msgs.msg import Bool, Float64MultiArray

        node = self.node
        self.loop.add(
            node.create_subscription(Bool, node_topic(TOPIC_DRIVER_ARMED), _noop, latched_qos()),
            self.on_driver_armed,
        )
        if self.needs_truth:
            self.loop.add(
                node.create_subscription(
                    Float64MultiArray, node_topic(TOPIC_TRUTH), _noop, stream_qos(), raw=True
                ),
                self.on_truth,
            )

    def _set_up_authentication(self) -> bytes | None:
        """The actuator streams' authentication (docs/security.md): a start without a key is
        refused unless ``auth.insecure``. Returns the key (None = insecure)."""
        self.state_encoder = wire.Float64ArrayEncoder(CONTROLLER_STATE_FIELDS)
        key, self.key_source = node_key(self.cfg)
        self.angle_receiver = StreamReceiver(JOINT_NAME, "position", key)
        self.command_codec = sender(PUMP_NAME, "effort", key)
        self.auth_alarm = FailureAlarm()
        self.auth_note = Throttle()
        if key is None:
            self.log.warning(f"auth: {self.key_source}")
        else:
            self.log.info(f"auth: actuator streams signed with the key in {self.key_source}")
        return key

    def _set_up_state_and_record(self) -> None:
        """The state row, the full-rate record (spooled at 1 Hz: a killed node leaves its data)
        and the counters /diagnostics reports."""
        self.state_row = np.zeros(len(CONTROLLER_STATE_FIELDS))
        self.state_listened = SubscriberGate(self.pub_state)
        self.record = FlightRecord(RECORD_FIELDS)
        if self.cfg["ros.record"]:
            spool_meta = {
                "node": NODE_NAME,
                "law": self.law_name,
                "mode": self.mode,
                "period": self.period,
            }
            self.record.spool_to(self.cfg["ros.record"], spool_meta)
        self.counters = dict.fromkeys(COUNTERS, 0)

    def _set_up_safety_and_services(self, key: bytes | None) -> None:
        """The controller side's safety layer, the reference watchdog's state and ~/reset
        (a signed request: a reset lets the pump move again, the plain Trigger is refused)."""
        from std_srvs.srv import Trigger

        self.safety = ControllerSafety(self.cfg, self.period)
        self.announced = None
        self.spec_text = ""
        self.spec_seen = 0.0
        self.last_reference_check = 0.0
        self.node.create_service(Trigger, "~/reset", self.on_reset)
        self.requests = RequestServer(self.node, self.loop, key, {"reset": self.reset})

    def _init_tick_state(self) -> None:
        """What the tick handlers carry from one tick to the next."""
        self.recorders = int(self.cfg["ros.wait_for_recorders"])
        self.last_tick = -1
        self.last_command: tuple[int, float] | None = None  # (answered stamp, u) last sent
        self.truth = np.full(N_TRUTH, np.nan)
        self.truth_stamp = -1
        self.pending: tuple[int, float] | None = None
        self.t_taken = 0
        # wall mode: newest sample (zero-order hold)
        self.y_latest = float("nan")
        self.y_stamp = -1
        self.y_received = -1  # system time [ns] when it arrived
        #: the actuator side's session token (the angle's frame_id) this controller follows;
        #: None = the next sample's (at start and after ~/reset)
        self.source: str | None = None
        self.source_seen = 0.0  # monotonic time of its newest sample
        self.foreign_note = Throttle()
        self.reference_lock = SourceLock()
        self.foreign_reference_note = Throttle()
        self.work = TimingStats()
        self.jitter = TimingStats()
        self.age = TimingStats()
        #: monotonic time of the first tick: rates count from it, not from the node's start
        self.first_tick_wall: float | None = None
        self.epoch_ns = 0  # wall mode: system time of tick 0 (set when the loop starts)

    # -- inputs ---------------------------------------------------------------------------
    def on_spec(self, msg: Any) -> None:
        if msg.data == self.spec_text:
            self.spec_seen = time.monotonic()
            return  # the trajectory node's heartbeat
        try:
            spec = spec_from_text(msg.data)
        except EhsError as err:
            self.log.error(f"rejected reference spec: {err}")
            return
        if not self.reference_lock.accept(spec.source):
            self.counters["foreign_references"] = self.reference_lock.refused
            if self.foreign_reference_note():
                self.log.error(
                    f"refused {self.reference_lock.refused} reference spec(s) from a second "
                    f"publisher (source {spec.source or '(none)'}; following "
                    f"{self.reference_lock.source or '(none)'}); ~/reset follows the next one"
                )
            return  # not a heartbeat either: a second publisher cannot keep a dead one alive
        self.spec_seen = time.monotonic()
        epoch = 0 if self.mode == "sim" else self.epoch_ns
        sampler = TickSampler(spec.trajectory, self.period, (spec.start_ns - epoch) / 1e9)
        if self.controller is None:
            self.design_speed = spec.trajectory.peak_speed()
            controller = Controller(self.cfg, self.design_speed)
            # Load the compiled law now, not inside the first 100 us period (~0.3 s).
            controller.warm_up()
            self.controller = controller
        self.spec, self.sampler, self.spec_text = spec, sampler, msg.data
        self.reference_generation += 1
        self.pending_reference = None  # a new spec replaces a joint trajectory not yet begun
        self.plan_seq += 1  # and one still being planned
        self.log.info(f"reference: {spec.trajectory.describe()} from t = {spec.start_ns} ns")

    def on_joint_trajectory(self, data: bytes) -> None:
        """A serialized ``trajectory_msgs/JointTrajectory`` for ``ehs_joint``: followed from
        its header stamp (run clock; 0 = ``LEAD_TICKS`` ticks from now) until a newer one or a
        new spec. Here only its size is judged (``ros.max_trajectory_points``); the worker
        process (:mod:`ehs_control.ros.trajectory_planner`) decodes, checks and tabulates it
        while the loop runs on, and :meth:`take_plan` swaps it in at its start tick.

        From the start, the points are reached from the reference in force (its y_d, y_d',
        y_d'' are put before a first point later than 0: a C2 switch) through quintic
        segments (:class:`~ehs_control.core.trajectories.Waypoints`), the last point is held.
        Refused with the reason, the current reference kept: too many points, a malformed
        message, times that do not increase, an end not at rest, a position beyond
        ``safety.angle_limit``, a peak speed above twice the one the law was built for (C4's
        RBF centres), or no reference yet (the law is built from the trajectory node's spec)."""
        why = self.planner.admit(data)
        if not why and self.controller is None:
            why = "no reference spec yet: the law is built from the first"
        if why:
            self.refuse_trajectory(why)
            return
        self.plan_trajectory(data, LEAD_TICKS, 1)

    def plan_trajectory(self, data: bytes, lead: int, tries: int) -> None:
        """Hand ``data`` to the planner, to take over at least ``lead`` ticks from now."""
        epoch = 0 if self.mode == "sim" else self.epoch_ns
        stamp = wire.header_stamp(data) or 0
        now = max(self.last_tick, 0) + 1
        first = start_tick(stamp, epoch, self.period_ns, now, lead)
        self.plan_seq += 1
        state = self.sampler.state_at(first)
        self.planner.submit(
            PlanRequest(
                self.plan_seq, data, JOINT_NAME, first, (state[0], state[1], state[2]),
                float(self.cfg["safety.angle_limit"]), self.design_speed, self.period,
                tries=tries, planned_at=now, tag=(self.reference_generation, lead),
            )
        )  # fmt: skip

    def refuse_trajectory(self, why: str) -> None:
        """Count a refused joint trajectory; log the reason at most once a second."""
        self.counters["refused_trajectories"] += 1
        if self.refused_trajectory_note():
            n = self.counters["refused_trajectories"]
            self.log.error(
                f"refused a joint trajectory ({n} so far): {why}; the current reference stays"
            )

    def take_plan(self, k: int) -> None:
        """Before tick ``k`` (a tick boundary): take a finished plan (a newer message's, from
        the reference in force, before its start tick; else planned again further ahead), and
        follow the pending one from its start tick on."""
        result = self.planner.poll()
        if result is not None and result.request.seq == self.plan_seq:
            req = result.request
            generation, lead = req.tag
            if result.error:
                self.refuse_trajectory(result.error)
            elif req.first < k or generation != self.reference_generation:
                if req.tries >= MAX_TRIES:
                    self.refuse_trajectory(f"not planned before its start in {req.tries} tries")
                else:
                    self.plan_trajectory(
                        req.data, next_lead(lead, req.planned_at, k), req.tries + 1
                    )
            else:
                self.pending_reference = result
        pending = self.pending_reference
        if pending is not None and k >= pending.request.first:
            self.pending_reference = None
            self.sampler = pending.sampler
            self.reference_generation += 1
            self.counters["trajectories_followed"] += 1
            self.log.info(f"following the joint trajectory from tick {k}: {pending.describe}")

    @property
    def pump_follows(self) -> bool:
        """Whether the actuator side follows commands (it has not said it is disarmed)."""
        return self.ticks_at_disarm is None

    def on_driver_armed(self, msg: Any) -> None:
        """Wall clock: the actuator side re-armed after a disarm during the run. Restart the law
        from the next sample (bumpless: while disarmed its integrators and observers ran against
        a pump that did not follow). Lockstep needs none of it: time holds while disarmed."""
        armed = bool(msg.data)
        if not armed:
            self.ticks_at_disarm = self.counters["ticks"]
            return
        ran_disarmed = self.ticks_at_disarm is not None and self.counters["ticks"] > (
            self.ticks_at_disarm
        )
        self.ticks_at_disarm = None
        if ran_disarmed and self.mode == "wall" and self.controller is not None:
            self.controller.reset()
            self.safety.restart()
            self.counters["law_restarts_on_arming"] += 1
            self.log.info("the actuator side re-armed: law restarted from the next sample")

    def on_truth(self, data: bytes) -> None:
        _, values = wire.decode_float64_array(data)
        if values.size != len(TRUTH_FIELDS):
            self.counters["undecodable"] += 1
            return
        self.truth_stamp = round(values[0] * 1e9)
        self.truth[:] = values[1:]
        if self.pending is not None and self.pending[0] == self.truth_stamp:
            stamp, y = self.pending
            self.pending = None
            self.lockstep_tick(stamp, y)

    def on_angle(self, data: bytes) -> None:
        self.t_taken = time.perf_counter_ns()
        try:
            taken = self.angle_receiver.take(data)
        except wire.WireError:
            self.counters["undecodable"] += 1
            return
        if taken is None:  # no valid code, or a replay: counted by the receiver
            self.note_refused()
            return
        stamp, y, frame = taken
        if frame != self.source and not self.follow_source(frame, stamp):
            return
        self.source_seen = time.monotonic()
        if self.mode == "wall":
            self.y_latest, self.y_stamp, self.y_received = y, stamp, time.time_ns()
            return
        if self.needs_truth and self.truth_stamp != stamp:
            self.pending = (stamp, y)
            return
        self.lockstep_tick(stamp, y)

    def follow_source(self, frame: str, stamp: int) -> bool:
        """One publisher per measurement stream: the first sample's session token (its
        frame_id) is followed until ~/reset; commands carry it back. A sample with another
        token while the followed source is alive (it sent within
        ``safety.measurement_timeout``) is a second publisher: ignored before it acts, counted,
        logged. After that much silence it is the actuator side restarted: a latched
        ``restart`` fault, and the new source is followed (with 0 V until ~/reset)."""
        now = time.monotonic()
        silent = now - self.source_seen
        if self.source is not None and silent <= self.cfg["safety.measurement_timeout"]:
            self.counters["foreign_samples"] += 1
            if self.foreign_note():
                self.log.error(
                    f"{self.counters['foreign_samples']} sample(s) on {TOPIC_ANGLE} with "
                    f"session token {frame!r} while {self.source!r} is alive: ignored (a "
                    "second publisher)"
                )
            return False
        if self.source is not None and not self.safety.latch:
            self.trip(
                "restart",
                f"new session token {frame!r} on {TOPIC_ANGLE} after {silent:.2f} s without "
                f"samples from {self.source!r}: the actuator side restarted",
                max(self.last_tick, 0),
                stamp,
            )
        self.source, self.source_seen = frame, now
        self.command_codec = self.command_codec.with_frame(frame)
        self.log.info(f"following the actuator side with session token {frame!r}")
        return True

    @property
    def future_ticks(self) -> int:
        """Lockstep: how many ticks beyond the next one a sample may be stamped
        (``safety.stamp_tolerance``); a later one is ignored (``future_samples``)."""
        return self.safety.guard.future_ns // self.period_ns

    def note_refused(self) -> None:
        """An angle without a valid code, or a replay: ignored; logged at most once a second."""
        if self.auth_note():
            c = self.angle_receiver.counters
            self.log.error(
                f"ignored {c['unauthenticated']} unauthenticated and {c['replayed']} replayed "
                f"sample(s) on {TOPIC_ANGLE} so far (auth.key_file: {self.key_source})"
            )

    # -- lockstep -------------------------------------------------------------------------
    def lockstep_tick(self, stamp: int, y: float) -> None:
        k, rem = divmod(stamp, self.period_ns)
        c = self.counters
        if rem:
            c["off_grid_samples"] += 1
            return
        if self.last_tick >= 0 and k > self.last_tick + 1 + self.future_ticks:
            c["future_samples"] += 1  # not the tick that comes next: unanswered, ignored
            return
        if self.controller is None:
            c["samples_before_reference"] += 1
            return
        if self.recorders and not self.recorders_listen():
            c["held_for_recorders"] += 1  # unanswered: the plant re-sends the sample
            return
        if k < self.last_tick - 1 and not self.safety.latch:
            self.trip(
                "restart",
                f"the measurement went back from tick {self.last_tick} to {k}: the actuator side "
                "restarted",
                k,
                stamp,
            )
        if k <= self.last_tick:
            if k < self.last_tick:
                c["stale_samples"] += 1
            else:
                c["duplicates_answered"] += 1
            if self.safety.latch:  # an old sample after a fault: the safe output, never a cache
                self.pub_cmd.publish(self.command_codec.encode(stamp, 0.0))
            elif k == self.last_tick and self.last_command is not None:
                # the same answer, encoded again: a signed one carries the next sequence number
                self.pub_cmd.publish(self.command_codec.encode(*self.last_command))
            return
        if self.last_tick >= 0 and k != self.last_tick + 1:
            c["tick_gaps"] += k - self.last_tick - 1
        self.compute_safely(k, stamp, y)
        # per-tick work: from taking the sample to the last publish (decode, law, encode, send)
        self.work.add(time.perf_counter_ns() - self.t_taken)

    def compute_safely(
        self, k: int, stamp: int, y: float, answers: int | None = None, received: int | None = None
    ) -> None:
        """:meth:`compute`; an unexpected error latches a fault and sends 0 V, never a crash."""
        answers = stamp if answers is None else answers
        try:
            self.compute(k, stamp, y, answers, received)
        except Exception as err:  # noqa: BLE001 - the pump must get a safe answer regardless
            if not self.safety.latch:
                self.log.error(f"internal error at tick {k}: {err!r}")
            self.trip("internal_error", f"{type(err).__name__}: {err}", k, stamp)
            self.pub_cmd.publish(self.command_codec.encode(answers, 0.0))
            self.last_tick = k

    def compute(
        self, k: int, stamp: int, y: float, answers: int, received: int | None = None
    ) -> float:
        """One control period at tick ``k`` (time ``stamp``): law, command, state, record.

        The command is stamped ``answers``, the stamp of the sample it answers (the actuator
        side accepts only answers to samples it published); ``received``: when that sample
        arrived (wall clock; None in lockstep, where the tick is the clock). Returns u [V]."""
        if self.pending_reference is not None or self.planner.busy:
            self.take_plan(k)
        ref = self.sampler.at_tick(k)
        truth = self.truth if self.needs_truth else None
        ctl, t = self.controller, k * self.period
        u = self.safety.step(
            k, stamp, y, lambda y_ok: ctl.step(t, y_ok, ref, truth), ctl.estimates,
            sample_ns=answers, pump_follows=self.pump_follows, received_ns=received,
        )  # fmt: skip
        faulted = bool(self.safety.latch)
        if faulted:
            self.counters["faulted_ticks"] += 1
            self.announce_fault()
        self.pub_cmd.publish(self.command_codec.encode(answers, u))
        self.last_command, self.last_tick = (answers, u), k
        self.counters["ticks"] += 1
        if self.first_tick_wall is None:
            self.first_tick_wall = time.monotonic()
        row = self.record.next_row()
        row[0], row[1] = k, stamp
        row[2:6] = ref
        row[6], row[7] = y, u
        row[8:-1] = self.controller.estimates
        row[-1] = faulted
        if self.state_every and k % self.state_every == 0 and self.state_listened:
            s = self.state_row
            s[0] = stamp / 1e9
            s[1:] = row[2:-1]
            self.pub_state.publish(self.state_encoder.encode(s))
        if k % self.joint_every == 0 and np.isfinite(y):
            est = self.controller.estimates
            msg = joint_state_message(stamp, y, ref[0], est[E_X2H], ref[1])
            self.pub_joints.publish(msg)
        return u

    def recorders_listen(self) -> bool:
        """Lockstep with ``ros.wait_for_recorders``: are the recorders matched yet? Once they
        are, stop checking (a recorder leaving later does not stop the run)."""
        if self.pub_cmd.get_subscription_count() < 1 + self.recorders:
            return False
        if self.state_every and self.pub_state.get_subscription_count() < self.recorders:
            return False
        self.recorders = 0
        self.state_listened.refresh()
        return True

    # -- loops ----------------------------------------------------------------------------
    def run(self) -> None:
        if self.mode == "sim":
            self.run_lockstep()
        else:
            self.run_wall()

    def run_lockstep(self) -> None:
        next_diag = time.monotonic() + 1.0
        while not self.loop.stop_requested:
            self.loop.spin_once(0.05)
            if self.pending_reference is not None or self.planner.busy:
                self.take_plan(self.last_tick + 1)  # a refusal is said while time holds too
            self.check_reference(self.last_tick, self.last_tick * self.period_ns)
            if time.monotonic() >= next_diag:
                next_diag += 1.0
                self.publish_diagnostics(max(self.last_tick, 0) * self.period_ns)

    def run_wall(self) -> None:
        """Deadline loop at the control period on the system clock (ROS time)."""
        h = self.period_ns
        self.epoch_ns = (time.time_ns() // h + 1) * h
        k = 0
        last_start = None
        next_diag = time.monotonic() + 1.0
        while not self.loop.stop_requested:
            if self.controller is None or self.y_stamp < 0:
                # nothing to control yet (no reference or no sample): wait for one without
                # ticking, then join the period grid where it then is. Counted as missed
                # deadlines these idle periods made a run look late at every period.
                self.loop.spin_once(0.005)
                k = max(k, -(-(time.time_ns() - self.epoch_ns) // h))
                self.check_reference(k, self.epoch_ns + k * h)
                if time.monotonic() >= next_diag:
                    next_diag += 1.0
                    self.publish_diagnostics(time.time_ns())
                continue
            deadline = self.epoch_ns + k * h
            now = self.loop.sleep_until(deadline)
            if self.loop.stop_requested:
                break
            late = (now - deadline) // h
            if late:
                self.counters["missed_deadlines"] += late
                self.catch_up(k, late)
                k += late
                deadline += late * h
            if last_start is not None:
                self.jitter.add(now - last_start)
            last_start = now
            self.loop.drain()
            if self.pending_reference is not None or self.planner.busy:
                self.take_plan(k)  # at the tick boundary, whether or not the law runs
            if self.controller is not None and self.y_stamp >= 0:
                # the age when used: after the drain, which may have taken samples stamped
                # later than the wake-up (measured from the wake-up it came out negative);
                # on this node's clock: a stamp ahead of the arrival counts from the arrival
                age = time.time_ns() - min(self.y_stamp, self.y_received)
                if age > self.cfg["safety.measurement_timeout"] * 1e9:
                    self.counters["stale_measurement_ticks"] += 1
                    # a driver that said it is disarmed (or shutting down) owes no samples
                    if not self.safety.latch and self.pump_follows:
                        self.trip(
                            "measurement_stale",
                            f"newest angle is {age / 1e6:.1f} ms old (limit "
                            f"{self.cfg['safety.measurement_timeout'] * 1e3:g} ms)",
                            k,
                            deadline,
                        )
                    self.pub_cmd.publish(self.command_codec.encode(self.y_stamp, 0.0))
                else:
                    self.age.add(age)
                    self.compute_safely(k, deadline, self.y_latest, self.y_stamp, self.y_received)
                    self.work.add(time.time_ns() - now)
            k += 1
            self.check_reference(k, deadline)
            if time.monotonic() >= next_diag:
                next_diag += 1.0
                self.publish_diagnostics(time.time_ns())

    def catch_up(self, k: int, missed: int) -> None:
        """Run the law over the ``missed`` periods from tick ``k`` on, without publishing:
        :func:`ehs_control.core.safety.supervised_catch_up` (interpolated angles, observers
        advanced with the last voltage sent, 0 V if none yet; at most ``MAX_CATCH_UP``, the
        older ones are counted as ``skipped_periods``)."""
        if self.controller is None or self.y_stamp < 0 or self.safety.latch:
            return
        u_held = 0.0 if self.last_command is None else self.last_command[1]
        if not np.isfinite(u_held):
            u_held = 0.0
        self.counters["catch_up_steps"] += supervised_catch_up(
            self.safety, self.controller, self.sampler.at_tick, k, missed, self.y_latest,
            self.y_received, u_held, MAX_CATCH_UP, stamp_ns=self.y_stamp,
        )  # fmt: skip
        self.counters["skipped_periods"] += max(missed - MAX_CATCH_UP, 0)
        if self.safety.latch:
            self.announce_fault()

    # -- safety ---------------------------------------------------------------------------
    def check_reference(self, k: int, stamp: int) -> None:
        """Fault when no spec (the trajectory node's heartbeat) came for reference_timeout."""
        if self.spec is None or self.safety.latch:
            return
        now = time.monotonic()
        if now - self.last_reference_check > 0.1:  # this node itself stalled: judge from now on
            self.spec_seen = max(self.spec_seen, now)
        self.last_reference_check = now
        silent = now - self.spec_seen
        if silent > self.cfg["safety.reference_timeout"]:
            message = f"no reference spec for {silent:.2f} s: the trajectory node is gone"
            self.trip("reference_stale", message, k, stamp)

    def trip(self, code: str, message: str, k: int, stamp: int) -> None:
        self.safety.trip(code, message, k, stamp)
        self.announce_fault()

    def announce_fault(self) -> None:
        """Log and publish a newly latched fault once (right away, not at the next 1 Hz)."""
        f = self.safety.latch.fault
        if f is None or f is self.announced:
            return
        self.announced = f
        self.log.error(f"FAULT {f.code} at tick {f.tick}: {f.message}; sending 0 V until ~/reset")
        self.publish_diagnostics(f.stamp_ns)

    def on_reset(self, request: Any, response: Any) -> Any:
        """``~/reset`` (std_srvs/Trigger): refused while a key is in use (``auth.insecure``:
        :meth:`reset`)."""
        del request
        response.success, response.message = self.requests.plain_trigger("reset") or self.reset()
        return response

    def reset(self) -> tuple[bool, str]:
        """The signed ``reset``: clear the fault, forget the law's state, take the next sample
        as new."""
        fault = self.safety.reset()
        if self.controller is not None:
            self.controller.reset()
        self.last_tick, self.last_command = -1, None
        self.source = None  # follow the next sample's actuator side
        self.reference_lock.release()  # and the next reference's publisher
        self.spec_text = ""
        self.counters["resets"] += 1
        message = "no fault" if fault is None else f"cleared {fault.code}: {fault.message}"
        self.log.info(f"reset: {message}")
        return True, message

    # -- reporting ------------------------------------------------------------------------
    def timing(self) -> dict[str, Any]:
        """Counters and timing figures (diagnostics and the record's meta)."""
        out: dict[str, Any] = dict(self.counters)
        out["invalid_samples"] = self.safety.guard.invalid_total
        out["unauthenticated_samples"] = self.angle_receiver.counters["unauthenticated"]
        out["replayed_samples"] = self.angle_receiver.counters["replayed"]
        out.update(self.requests.values())
        out["fault"] = self.safety.latch.fault.code if self.safety.latch else ""
        out.update(self.planner.counters)
        elapsed = time.monotonic() - (self.first_tick_wall or time.monotonic())
        out["rate_hz"] = self.counters["ticks"] / elapsed if elapsed > 0 else 0.0
        for name, stats in (("period", self.jitter), ("work", self.work), ("age", self.age)):
            for key, value in stats.summary_us().items():
                out[f"{name}_{key}_us"] = value
        return out

    def publish_diagnostics(self, stamp_ns: int) -> None:
        values = self.timing()
        waiting = self.controller is None
        level = 1 if waiting or values["tick_gaps"] or values["missed_deadlines"] else 0
        text = "waiting for the reference" if waiting else f"{self.law_name} running"
        if self.auth_alarm(self.angle_receiver.refused):
            level = 2
            text += (
                f"; {TOPIC_ANGLE}: a stream of unauthenticated or replayed samples (ignored; "
                "someone on the domain forges or replays them)"
            )
        refused = self.requests.alarm_text()
        if refused:
            level, text = 2, text + refused
        fault = self.safety.latch.fault
        if fault is not None:
            level, text = 2, f"FAULT {fault.code}: {fault.message} (0 V until ~/reset)"
            values |= {
                "fault": fault.code,
                "fault_tick": fault.tick,
                "fault_message": fault.message,
            }
        self.pub_diag.publish(
            diagnostic_array(stamp_ns, "ehs: controller", self.law_name, level, text, values)
        )
        self.record.flush()

    def close(self) -> None:
        self.planner.close()
        # the final figures, also for a run shorter than the 1 Hz diagnostics period
        stamp = time.time_ns() if self.mode == "wall" else max(self.last_tick, 0) * self.period_ns
        try:
            self.publish_diagnostics(stamp)
        except Exception as err:  # noqa: BLE001 - the record below matters more
            self.log.warning(f"final diagnostics not published: {err}")
        path = self.cfg["ros.record"]
        if path:
            meta = {
                "node": NODE_NAME,
                "law": self.law_name,
                "mode": self.mode,
                "period": self.period,
                "epoch_ns": self.epoch_ns,
                "reference_start_ns": None if self.spec is None else self.spec.start_ns,
                "counters": self.timing(),
            }
            self.record.save(path, meta)
        self.log.info(f"stopped after {self.counters['ticks']} ticks: {self.timing()}")


def _noop(_: Any) -> None:
    """Placeholder callback: the wait loop dispatches messages itself."""


USAGE = usage_text(
    "ros2 run ehs_control ofnbsmc [--ros-args --params-file FILE -p name:=value ...]\n\n"
    "The EHPS controller node: runs controller.law (default ofnbsmc) at 1/period Hz on\n"
    f"{TOPIC_ANGLE}, publishes {TOPIC_COMMAND}, {TOPIC_CONTROLLER_STATE} and {TOPIC_DIAGNOSTICS}.\n"
    "With -p driver:=<plugin> (e.g. sim) the driver runs in this process instead: one real-time\n"
    "loop read -> law -> write, recorded to executive.mcap (ehs_control.executive); the driver's\n"
    "parameters are then prefixed by its section (plant.*, run.* for sim).",
    NODE_NAME,
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ehs_control ofnbsmc``."""
    args = list(sys.argv if argv is None else argv)
    from ehs_control.executive.node import build

    def make(node: Any) -> Any:
        return build(node, args, NODE_NAME) or ControllerNode(node, args)

    return run_node(NODE_NAME, make, USAGE, args)


if __name__ == "__main__":
    sys.exit(main())
