"""The topic shell of a pump driver: any :class:`~ehs_control.driver.interface.ActuatorDriver`
on the topic contract, with the actuator side's safety.

:class:`ActuatorDriverNode` hosts a driver object (the hardware calls: ``read``, ``write``,
``hold``, ``enable``, ``disable``, ``health``; see :mod:`ehs_control.driver.interface`) and gives
it the contract (``/ehs/angle`` out with this driver's session token as the ``frame_id``,
signed; ``/ehs/pump_voltage`` in, followed only when a command carries a valid message
authentication code with a sequence number not used before, carries the token back and
answers a sample this driver published (``auth.*``, docs/security.md); ``/ehs/driver/state``,
``/ehs/driver/armed``, ``/diagnostics``),
the wall-clock deadline loop at ``period``, arming (the node starts disarmed; arming, a fault
reset and the e-stop's release need a signed request on ``~/request``, answered on
``~/request_answer``: :mod:`ehs_control.ros.requests`; the plain ``~/arm`` and ``~/reset``
Triggers are refused unless ``auth.insecure``; ``~/disarm`` is open to anyone), the e-stop
(``/ehs/estop``, std_msgs/Bool, latched: true from anyone disarms at once from any state and
blocks arming until released; an unsigned false is ignored and counted), the command watchdog
(``safety.command_timeout``), NaN rejection, voltage and slew limits, the second-publisher
check on the command topic, read-only parameters and the full-rate record. The decisions are
:class:`ehs_control.core.safety.DriverSafety`'s.

What reaches the pump each tick is ``driver.write(DriverSafety.output(...))``: 0 V unless
armed, not e-stopped, not blocked, and a finite command newer than the arming and younger than
the timeout is in force; then that command through the limits. A simulator can also run in
lockstep (``lockstep_capable``): time advances one period per answered sample. A subclass adds
topics of its own (the simulator's ``/clock`` and truth) through :meth:`publish_extras`.
"""

from __future__ import annotations

import math
import secrets
import time
from collections.abc import Sequence
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.safety import DriverSafety
from ehs_control.driver.interface import ActuatorDriver
from ehs_control.ros import wire
from ehs_control.ros.auth import FailureAlarm, StreamReceiver, node_key, sender
from ehs_control.ros.contract import (
    DRIVER_STATE_FIELDS,
    DRIVER_STATES,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_DIAGNOSTICS,
    TOPIC_DRIVER_ARMED,
    TOPIC_DRIVER_STATE,
    TOPIC_ESTOP,
    TOPIC_RECORDER_PROGRESS,
    estop_qos,
    latched_qos,
    node_topic,
    period_ns,
    stream_qos,
)
from ehs_control.ros.diagnostics import Throttle, TimingStats, diagnostic_array
from ehs_control.ros.loop import SubscriberGate, WaitLoop, wait_for_subscribers
from ehs_control.ros.node_params import declare_sections
from ehs_control.ros.record import FlightRecord
from ehs_control.ros.requests import RequestServer

__all__ = ["ActuatorDriverNode"]

#: How often the command topic's publishers are counted [s] (second-publisher check).
GRAPH_CHECK_S = 0.1
#: Columns of the driver's record; subclasses add theirs after these.
#: ``wall_ns``: the system clock when the tick was applied (reaction times in lockstep too).
RECORD_FIELDS = ("tick", "stamp_ns", "wall_ns", "y_meas", "u_received", "u", "state")
#: What /diagnostics counts, in its order.
COUNTERS = (
    "ticks",
    "resends",
    "stale_commands",
    "future_commands",
    "undecodable",
    "catch_up_steps",
    "second_publisher_events",
    "held_for_recorders",
    "refused_commands",
)


class ActuatorDriverNode:
    """Base of every actuator-side node; see the module docstring."""

    def __init__(self, node: Any, driver_cls: type[ActuatorDriver], args: Sequence[str]) -> None:
        """Declare the driver's parameter sections on ``node``, build the driver, put it on
        the contract."""
        self.node = node
        self.log = node.get_logger()
        self._open_driver(driver_cls, args)
        self._create_publishers()
        self._subscribe_inputs()
        key = self._set_up_authentication()
        self._create_services(key)
        self._set_up_state_and_record(driver_cls)
        self._init_tick_state()

    def _open_driver(self, driver_cls: type[ActuatorDriver], args: Sequence[str]) -> None:
        """Declare the driver's sections, build and open it (lockstep if ``ros.clock_mode =
        sim`` and the driver can), and its safety layer."""
        self.section = section = driver_cls.section
        self.sections = declare_sections(self.node, section, driver_cls.extra_sections, args)
        self.cfg = self.sections[section]
        self.mode = self.cfg.get("ros.clock_mode", "wall")
        if self.mode == "sim" and not driver_cls.lockstep_capable:
            raise ConfigError(
                f"{section}.ros.clock_mode = 'sim': {driver_cls.__name__} cannot run in lockstep"
            )
        self.driver = driver_cls(self.sections)
        self.driver.lockstep = self.mode == "sim"
        self.driver.open()
        self.period = float(self.cfg["period"])
        self.period_ns = period_ns(self.period)
        self.safety = DriverSafety(self.cfg, self.period, self.driver.sample_delay)
        self.n_ticks = self.driver.n_ticks  # None = run until stopped

    def _create_publishers(self) -> None:
        """The angle and state streams, /diagnostics, and the armed state (latched, false)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64MultiArray

        node = self.node
        #: the per-tick writers (reliable in lockstep, for the recorders: see stream_qos)
        self.stream_out = stream_qos(lockstep=self.mode == "sim")
        self.pub_angle = node.create_publisher(JointState, node_topic(TOPIC_ANGLE), self.stream_out)
        self.pub_state = node.create_publisher(
            Float64MultiArray, node_topic(TOPIC_DRIVER_STATE), self.stream_out
        )
        self.pub_diag = node.create_publisher(DiagnosticArray, node_topic(TOPIC_DIAGNOSTICS), 10)
        self.pub_armed = node.create_publisher(Bool, node_topic(TOPIC_DRIVER_ARMED), latched_qos())
        self.pub_armed.publish(Bool(data=False))
        self._Bool = Bool

    def _subscribe_inputs(self) -> None:
        """The wait loop, with the command, the e-stop and (lockstep, with recorders) the
        recorders' progress for flow control."""
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Int64MultiArray

        node = self.node
        self.loop = WaitLoop(node)
        self.loop.install_signal_handlers()
        self.sub_cmd = node.create_subscription(
            JointState, node_topic(TOPIC_COMMAND), _noop, stream_qos(), raw=True
        )
        self.loop.add(self.sub_cmd, self.on_command)
        for qos_estop in estop_qos():
            self.loop.add(
                node.create_subscription(Bool, node_topic(TOPIC_ESTOP), _noop, qos_estop),
                self.on_estop,
            )
        #: lockstep flow control: recorder id -> the newest stamp it acknowledged [ns]
        self.recorder_acks: dict[int, int] = {}
        self.flow_control_given_up = False
        if self.mode == "sim" and int(self.cfg.get("ros.wait_for_recorders", 0)):
            sub = node.create_subscription(
                Int64MultiArray, node_topic(TOPIC_RECORDER_PROGRESS), _noop, 10
            )
            self.loop.add(sub, self.on_recorder_progress)

    def _set_up_authentication(self) -> bytes | None:
        """The session token and the actuator streams' authentication (docs/security.md): the
        angle is signed, a command without a valid code or with a used sequence number is
        ignored. Returns the key (None = insecure)."""
        #: this driver's session token, sent as the angle's frame_id; a command is followed only
        #: if it carries it back and answers a sample this driver published (one publisher
        #: per stream, from the first message: see the contract)
        self.token = f"ehs-{secrets.token_hex(6)}"
        key, self.key_source = node_key(self.cfg)
        if key is None:
            self.log.warning(f"auth: {self.key_source}")
        else:
            self.log.info(f"auth: actuator streams signed with the key in {self.key_source}")
        self.angle_codec = sender(JOINT_NAME, "position", key, self.token)
        self.command_receiver = StreamReceiver(PUMP_NAME, "effort", key)
        self.auth_alarm = FailureAlarm()
        self.auth_note = Throttle()
        return key

    def _create_services(self, key: bytes | None) -> None:
        """~/arm, ~/disarm, ~/reset, and the signed requests (arm, reset, e-stop release)."""
        from std_srvs.srv import Trigger

        self.node.create_service(Trigger, "~/arm", self.on_arm)
        self.node.create_service(Trigger, "~/disarm", self.on_disarm)
        self.node.create_service(Trigger, "~/reset", self.on_reset)
        handlers = {"arm": self.arm, "reset": self.reset, "estop_release": self.release_estop}
        self.requests = RequestServer(self.node, self.loop, key, handlers)

    def _set_up_state_and_record(self, driver_cls: type[ActuatorDriver]) -> None:
        """The state stream's encoder, the full-rate record (spooled at 1 Hz: a killed node
        leaves its data) and the counters /diagnostics reports."""
        self.state_encoder = wire.Float64ArrayEncoder(DRIVER_STATE_FIELDS)
        self.state_listened = SubscriberGate(self.pub_state)
        #: per-tick read-outs (driver state, a simulator's truth) every N ticks, 0 = never
        self.state_every = int(self.cfg.get("ros.state_every", 1))
        self.record = FlightRecord((*RECORD_FIELDS, *driver_cls.record_fields))
        if self.cfg.get("ros.record"):
            spool_meta = {"node": self.section, "mode": self.mode, "period": self.period}
            self.record.spool_to(self.cfg["ros.record"], spool_meta)
        self.counters = dict.fromkeys(COUNTERS, 0)

    def _init_tick_state(self) -> None:
        """What the tick handlers carry from one tick to the next."""
        self.first_sample_ns: int | None = None  # stamps of the samples published so far
        self.last_sample_ns = -1
        self.refusal_note = Throttle()
        self.u_received = math.nan
        self.waiting_for = -1
        self.answered = False
        self.powered = False
        self.jitter = TimingStats()
        self.started_wall = time.monotonic()
        self.first_tick_wall: float | None = None
        self.next_graph_check = 0.0
        self.last_state = self.safety.state

    # -- the hardware calls, by the driver ---------------------------------------------------
    def read_angle(self, k: int, stamp_ns: int) -> float | None:
        """The measured angle [rad] at tick ``k`` (None: no sample this tick); a fault the
        driver reports holds the pump at 0 V until reset (state ``fault``)."""
        y = self.driver.read(k, stamp_ns)
        if self.driver.fault != (self.safety.fault or ""):
            if self.driver.fault:
                self.log.error(f"driver fault: {self.driver.fault}")
            self.safety.set_fault(self.driver.fault)
        implausible = self.safety.observe(y, stamp_ns)
        if implausible:
            self.log.error(f"sensor fault: {implausible}")
        return y

    def write_voltage(self, u: float, k: int, stamp_ns: int) -> bool:
        """Hold the pump at ``u`` [V] until the next tick; False = cannot go on (stop)."""
        if self.driver.write(u, k, stamp_ns):
            return True
        if self.driver.stopped_early:
            self.log.error(self.driver.stopped_early)
        return False

    def enable(self) -> None:
        self.driver.enable()

    def disable(self) -> None:
        self.driver.disable()

    def health(self) -> dict[str, Any]:
        return self.driver.health()

    def publish_extras(self, k: int, stamp_ns: int) -> None:
        """Hook before the angle is published (the simulator publishes /clock and its truth)."""

    # -- inputs ---------------------------------------------------------------------------
    def on_command(self, data: bytes) -> None:
        try:
            taken = self.command_receiver.take(data)
        except wire.WireError:
            self.counters["undecodable"] += 1
            return
        if taken is None:  # no valid code, or a replay: counted by the receiver
            self.note_unauthenticated()
            return
        stamp, u, frame = taken
        why = self.refusal(stamp, frame)
        if why:
            self.refuse(why)
            return
        now = self.now_ns()
        if self.mode == "wall":
            self.u_received = u
            self.safety.command(u, now)
            return
        if stamp == self.waiting_for:
            self.u_received, self.answered = u, True
            self.safety.command(u, now)
        elif stamp < self.waiting_for:
            self.counters["stale_commands"] += 1  # an answer to a re-sent sample
        else:
            self.counters["future_commands"] += 1

    def on_recorder_progress(self, msg: Any) -> None:
        """A recorder's acknowledgement: [id, newest per-tick stamp it has taken, ns]."""
        if len(msg.data) != 2:
            return
        rid, stamp = int(msg.data[0]), int(msg.data[1])
        self.recorder_acks[rid] = max(stamp, self.recorder_acks.get(rid, stamp))

    def refusal(self, stamp: int, frame: str) -> str:
        """Why a command cannot be this driver's controller's ('' = it can): it must carry
        this driver's token and answer a sample it published (on the period grid, between
        the first and the newest). How old that sample may be is not judged here: the watchdog
        judges commands by their arrival, and a probe or controller lagging on a loaded
        machine answers older samples (refusing those failed the conformance suite under
        load)."""
        if frame != self.token:
            return f"session token {frame!r}, not this driver's"
        first = self.first_sample_ns
        if first is None or not first <= stamp <= self.last_sample_ns:
            return f"stamp {stamp} answers no sample this driver published"
        if (stamp - first) % self.period_ns:
            return f"stamp {stamp} is off this driver's period grid"
        return ""

    def note_unauthenticated(self) -> None:
        """A command without a valid code, or a replay: ignored; logged at most once a second."""
        if self.auth_note():
            c = self.command_receiver.counters
            self.log.error(
                f"ignored {c['unauthenticated']} unauthenticated and {c['replayed']} replayed "
                f"command(s) on {TOPIC_COMMAND} so far (auth.key_file: {self.key_source})"
            )

    def refuse(self, why: str) -> None:
        """Count a refused command; log it at most once a second."""
        self.counters["refused_commands"] += 1
        if self.refusal_note():
            n = self.counters["refused_commands"]
            self.log.error(f"refused {n} command(s) on {TOPIC_COMMAND} so far; the last: {why}")

    def on_estop(self, msg: Any) -> None:
        """``/ehs/estop``: true engages from anyone; false releases only with ``auth.insecure``
        (with a key, an unsigned release is ignored and counted: :meth:`release_estop`)."""
        engaged = bool(msg.data)
        if not engaged and self.safety.estop and not self.requests.plain_release_allowed():
            return
        self.set_estop(engaged)

    def set_estop(self, engaged: bool) -> None:
        if engaged != self.safety.estop:
            self.log.warning(f"e-stop {'ENGAGED: 0 V' if engaged else 'released (disarmed)'}")
        self.safety.set_estop(engaged)
        self.driver.estop(engaged)
        self.sync_power()

    def release_estop(self) -> tuple[bool, str]:
        """The signed ``estop_release``: the e-stop off, the driver disarmed (arm again)."""
        if not self.safety.estop:
            return True, "no e-stop engaged"
        self.set_estop(False)
        return True, "e-stop released (disarmed: arm to follow commands)"

    def reset(self) -> tuple[bool, str]:
        """Clear the driver's fault (a drive's fault reset); re-arm afterwards."""
        notes = (self.safety.reset_sensor_fault(), self.driver.reset_fault())
        message = "; ".join(n for n in notes if n)
        self.log.info(f"reset: {message}")
        return True, message

    def arm(self) -> tuple[bool, str]:
        """Arm (refused while e-stopped, blocked or faulted: DriverSafety.arm)."""
        ok, message = self.safety.arm(self.now_ns())
        self.log.info(f"arm: {message}")
        self.sync_power()
        return ok, message

    def on_reset(self, request: Any, response: Any) -> Any:
        """``~/reset`` (std_srvs/Trigger): refused with a key (a signed request resets)."""
        del request
        response.success, response.message = self.requests.plain_trigger("reset") or self.reset()
        return response

    def on_arm(self, request: Any, response: Any) -> Any:
        """``~/arm`` (std_srvs/Trigger): refused with a key (a signed request arms)."""
        del request
        response.success, response.message = self.requests.plain_trigger("arm") or self.arm()
        return response

    def on_disarm(self, request: Any, response: Any) -> Any:
        """``~/disarm``: open to anyone (stopping is always allowed)."""
        del request
        self.safety.disarm("disarmed by ~/disarm")
        self.sync_power()
        response.success, response.message = True, "disarmed"
        self.log.info("disarmed by ~/disarm")
        return response

    # -- helpers --------------------------------------------------------------------------
    def now_ns(self) -> int:
        """The driver's clock for command times: the system clock (both modes)."""
        return time.time_ns()

    def sync_power(self) -> None:
        """Call enable()/disable() when the armed state changed; log the change."""
        armed = self.safety.follows
        if armed != self.powered:
            self.powered = armed
            self.enable() if armed else self.disable()
            self.pub_armed.publish(self._Bool(data=armed))  # the controller restarts its law
        state = self.safety.state
        if state != self.last_state:
            reason = f" ({self.safety.disarm_reason})" if self.safety.disarm_reason else ""
            text = f"{self.last_state} -> {state}{reason}"
            if state == "armed":  # rclpy wants one severity per call site
                self.log.info(text)
            else:
                self.log.warning(text)
            self.last_state = state

    def check_graph(self) -> None:
        """Every GRAPH_CHECK_S: one publisher on the command topic at most."""
        now = time.monotonic()
        if now < self.next_graph_check:
            return
        self.next_graph_check = now + GRAPH_CHECK_S
        count = self.sub_cmd.get_publisher_count()
        if count > 1:
            if not self.safety.blocked:
                self.counters["second_publisher_events"] += 1
                why = (
                    f"{count} publishers on {TOPIC_COMMAND}: following none until only one is "
                    "left (then re-arm)"
                )
                self.log.error(why)
                self.safety.set_blocked(why)
        elif self.safety.blocked:
            self.safety.set_blocked(None)
        self.sync_power()

    def tick(
        self, k: int, stamp: int, y: float | None, check_age: bool, publish: bool = True
    ) -> bool:
        """Apply the safe output for tick ``k``, record it; False once the driver must stop.

        ``publish=False`` (a caught-up period in wall mode, whose sample is not sent either):
        no ``/ehs/driver/state`` message. Publishing it cost more than a period on a loaded
        machine, so a loop that fell behind never caught up (48,194 of 48,306 ticks were
        catch-ups under a CPU hog, and almost no angle sample went out)."""
        u = self.safety.output(self.now_ns(), check_age)
        self.sync_power()
        state = DRIVER_STATES.index(self.safety.state)
        row = self.record.next_row()
        y_rec = math.nan if y is None else y
        row[:7] = (k, stamp, time.time_ns(), y_rec, self.u_received, u, state)
        self.driver.record_extras(row[len(RECORD_FIELDS) :], k)
        if publish and self.state_every and k % self.state_every == 0 and self.state_listened:
            values = (stamp / 1e9, self.u_received, u, state)
            self.pub_state.publish(self.state_encoder.encode(values))
        self.counters["ticks"] += 1
        return self.write_voltage(u, k, stamp)

    def sample(self, k: int, stamp: int) -> float | None:
        """Publish the extras and the angle of tick ``k``; returns the angle (None: none)."""
        self.publish_extras(k, stamp)
        y = self.read_angle(k, stamp)
        if y is not None:
            self.pub_angle.publish(self.angle_codec.encode(stamp, y))
            if self.first_sample_ns is None:
                self.first_sample_ns = stamp
            self.last_sample_ns = max(self.last_sample_ns, stamp)
        return y

    # -- loops ----------------------------------------------------------------------------
    def run(self) -> None:
        if self.mode == "sim":
            self.run_lockstep()
        else:
            self.run_wall()

    def hold_while_disarmed(self) -> bool:
        """Lockstep: serve services and the e-stop until armed; False if stopped meanwhile."""
        note = time.monotonic() + 5.0
        while not self.safety.follows:
            if self.loop.stop_requested:
                return False
            self.loop.spin_once(0.02)
            self.check_graph()
            if time.monotonic() > note:
                note += 5.0
                self.log.info(f"{self.safety.state}: simulated time holds until ~/arm")
        return True

    def wait_before_start(self, recorders: int) -> bool:
        """Lockstep: hold tick 0 until ``recorders`` recorders listen (arming is awaited by
        :meth:`hold_while_disarmed`)."""
        if recorders:
            needs = [(self.pub_angle, 1 + recorders), (self.pub_state, recorders)]
            needs += self.extra_needs(recorders)
            if not wait_for_subscribers(self.loop, needs, f"{recorders} recorder(s)"):
                return False
            self.state_listened.refresh()
        return True

    def extra_needs(self, recorders: int) -> list[tuple[Any, int]]:
        """Subclass publishers a recorder must be matched with before tick 0."""
        del recorders
        return []

    def run_lockstep(self) -> None:
        """Sample k, wait for the command stamped k (re-send after ``ros.resend_timeout``),
        apply the safe output, advance.

        Simulated time stands still while the driver is not armed (before the first arming,
        after a disarm, an e-stop, a second publisher): the simulated pump is off and waits
        for the operator, and the run resumes where it stopped once re-armed.

        Watchdog: once the controller has answered since arming, a sample unanswered for
        max(``safety.command_timeout``, 10 ``ros.resend_timeout``) of wall time disarms; that
        tick gets 0 V. Before the first answer (start-up, discovery) the sample is re-sent
        without limit.
        """
        h = self.period_ns
        recorders = int(self.cfg.get("ros.wait_for_recorders", 0))
        if not self.wait_before_start(recorders):
            return
        window = int(self.cfg.get("ros.recorder_window", 32))
        resend = float(self.cfg["ros.resend_timeout"])
        # simulated time stands still while waiting, so a late answer costs nothing: only a
        # controller that is gone matters, and a loaded machine must not trip it
        timeout = max(float(self.cfg["safety.command_timeout"]), 10 * resend)
        next_note = time.monotonic() + 1.0
        following = False  # answered since the last arming
        arms = self.safety.counters["arms"]
        k = 0
        while self.n_ticks is None or k < self.n_ticks:
            if not self.hold_while_disarmed():
                return
            stamp = k * h
            if recorders and not self.wait_for_recorders(recorders, (k - window) * h):
                return
            self.waiting_for, self.answered = stamp, False
            y = self.sample(k, stamp)
            first = sent = time.monotonic()
            while not self.answered:
                if self.loop.stop_requested:
                    return
                self.check_graph()
                now = time.monotonic()
                if now - first > timeout and following or not self.safety.armed:
                    if self.safety.armed:
                        self.safety.timed_out(f"no answer for {(now - first) * 1e3:.0f} ms")
                        self.sync_power()
                    break  # this tick gets 0 V; then time holds until re-armed
                left = min(resend - (now - sent), timeout - (now - first))
                if now - sent >= resend:
                    self.counters["resends"] += 1
                    y = self.sample(k, stamp)
                    sent = now
                    continue
                self.loop.spin_once(max(left, 0.0))
            if self.safety.counters["arms"] != arms:
                arms, following = self.safety.counters["arms"], False
            following = following or (self.answered and self.safety.armed)
            if self.first_tick_wall is None:
                self.first_tick_wall = time.monotonic()
            if not self.tick(k, stamp, y, check_age=False):
                return
            k += 1
            if time.monotonic() >= next_note:
                next_note += 1.0
                self.note_progress(k, stamp)

    def wait_for_recorders(self, recorders: int, needed_ns: int) -> bool:
        """Lockstep flow control: hold until each of ``recorders`` recorders says (on
        ``/ehs/recorder/progress``) that it has taken the per-tick messages up to
        ``needed_ns``. So at most ``ros.recorder_window`` ticks are in flight, and no DDS
        queue can overflow and drop a message of the log. Waiting for ``ros.recorder_timeout``
        without any progress ends the flow control for the rest of the run (an error is
        logged: the log may then be incomplete). False if stopped meanwhile."""
        acks = self.recorder_acks
        if needed_ns < 0 or self.flow_control_given_up:
            return True
        timeout = float(self.cfg.get("ros.recorder_timeout", 10.0))
        last_move = time.monotonic()
        slowest = None
        held = False
        while True:
            if len(acks) >= recorders:
                now_slowest = min(acks.values())
                if now_slowest >= needed_ns:
                    return True
                if now_slowest != slowest:
                    slowest, last_move = now_slowest, time.monotonic()
            if self.loop.stop_requested:
                return False
            if not held:
                held = True
                self.counters["held_for_recorders"] += 1  # ticks that had to wait
            self.loop.spin_once(0.01)
            self.check_graph()
            if time.monotonic() - last_move > timeout:
                self.flow_control_given_up = True
                self.log.error(
                    f"{len(acks)} of {recorders} recorder(s) acknowledge, none moved for "
                    f"{timeout:g} s: running on without waiting (the log may be incomplete)"
                )
                return True

    def run_wall(self) -> None:
        """Deadline loop at ``period`` on the system clock: drain, sample, apply, publish."""
        h = self.period_ns
        epoch = self.cfg.get("ros.start_ns", 0) or (time.time_ns() // h + 1) * h
        if epoch < time.time_ns():
            self.log.warning("ros.start_ns has passed: catching up from tick 0 with u = 0 V")
        k = 0
        last = None
        next_note = time.monotonic() + 1.0
        while (self.n_ticks is None or k < self.n_ticks) and not self.loop.stop_requested:
            deadline = epoch + k * h
            now = self.loop.sleep_until(deadline)
            if self.loop.stop_requested:
                break
            if last is not None:
                self.jitter.add(now - last)
            else:
                self.first_tick_wall = time.monotonic()
                self.safety.start(self.now_ns())
            last = now
            self.loop.drain()
            self.check_graph()
            behind = (now - deadline) // h
            if self.n_ticks is not None:
                behind = min(behind, self.n_ticks - 1 - k)
            for _ in range(max(behind, 0)):
                if not self.catch_up(k, epoch + k * h):
                    return
                k += 1
            stamp = epoch + k * h
            y = self.sample(k, stamp)
            if not self.tick(k, stamp, y, check_age=True):
                return
            k += 1
            if time.monotonic() >= next_note:
                next_note += 1.0
                self.note_progress(k, stamp)

    def catch_up(self, k: int, stamp: int) -> bool:
        """A missed period in wall mode: the output in force is applied again (a simulator
        steps the period with it); no sample is sent, the angle is read for the record."""
        self.counters["catch_up_steps"] += 1
        y = self.read_angle(k, stamp)
        return self.tick(k, stamp, y, check_age=True, publish=False)

    # -- reporting ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        values: dict[str, Any] = dict(self.counters)
        values["unauthenticated_commands"] = self.command_receiver.counters["unauthenticated"]
        values["replayed_commands"] = self.command_receiver.counters["replayed"]
        values.update(self.requests.values())
        values.update(self.safety.counters)
        values["state"] = self.safety.state
        values["disarm_reason"] = self.safety.disarm_reason
        elapsed = time.monotonic() - (self.first_tick_wall or time.monotonic())
        values["rate_hz"] = self.counters["ticks"] / elapsed if elapsed > 0 else 0.0
        values.update({f"period_{k}_us": v for k, v in self.jitter.summary_us().items()})
        values.update(self.health())
        return values

    def note_progress(self, done: int, stamp: int) -> None:
        """1 Hz: diagnostics (subclasses add more)."""
        state = self.safety.state
        level = 0 if state == "armed" else (2 if state in ("estop", "blocked", "fault") else 1)
        reason = self.safety.disarm_reason
        text = state if not reason else f"{state}: {reason}"
        if self.auth_alarm(self.command_receiver.refused):
            level = 2
            text += (
                f"; {TOPIC_COMMAND}: a stream of unauthenticated or replayed commands (ignored; "
                "someone on the domain forges or replays them)"
            )
        refused = self.requests.alarm_text()
        if refused:
            level, text = 2, text + refused
        name = f"ehs: {self.section}"
        values = self.status()
        self.pub_diag.publish(
            diagnostic_array(stamp, name, type(self).__name__, level, text, values)
        )
        self.record.flush()

    def close(self) -> None:
        """Power off, release the hardware, keep the full-rate record (``ros.record``)."""
        self.shutdown()
        path = self.cfg.get("ros.record")
        if path:
            meta = {
                "node": self.node.get_name(),
                "section": self.section,
                "mode": self.mode,
                "period": self.period,
                "counters": self.status(),
                "stopped_early": self.driver.stopped_early or None,
            }
            self.record.save(path, meta)
        self.log.info(f"stopped after {self.counters['ticks']} ticks")

    def shutdown(self) -> None:
        """Disarm and power off (the pump at 0 V) before the node goes away; say so on
        ``/ehs/driver/armed`` (the controller then expects no more samples)."""
        self.safety.disarm("shutdown")
        self.powered = False
        self.disable()
        self.pub_armed.publish(self._Bool(data=False))
        self.driver.close()


def _noop(_: Any) -> None:
    """Placeholder callback: the wait loop dispatches messages itself."""
