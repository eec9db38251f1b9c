"""What the fault cases do to a running stack: e-stops, impostor publishers, killed, frozen and
restarted nodes, spoofed tokens, rogue requests, parameter sets that lift the limits, a huge
trajectory. Each ``act_*`` runs beside the stack (its own thread) and marks when it acted.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import defaults
from ehs_control.ros.contract import node_topic
from ehs_control.ros.tool_node import LEAN_NODE
from ehs_sim.faults.fault_run import FaultRun
from ehs_sim.stack.operator import Operator


# -- actions --------------------------------------------------------------------------------
def _after_start(run: FaultRun, seconds: float = 1.0) -> None:
    """Sleep until ``seconds`` after the plant's tick 0 (wall mode) or after arming (sim)."""
    time.sleep(max(0.0, (run.start_ns - time.time_ns()) / 1e9 + seconds))


def act_estop(run: FaultRun) -> None:
    _after_start(run)
    _, run.marks["estop"] = run.operator.estop(True)
    ok, message = run.arm(timeout=10)
    run.notes.append(("arming refused: " if not ok else "ARMED despite e-stop: ") + message)


def act_second_publisher(run: FaultRun) -> None:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from ehs_control.ros.contract import TOPIC_COMMAND, stream_qos

    _after_start(run)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("intruder", context=context, **LEAN_NODE)
    try:
        run.mark("intruder")
        pub = node.create_publisher(JointState, node_topic(TOPIC_COMMAND), stream_qos())
        run.wait_log("plant", "-> blocked", 10.0)
        ok, message = run.arm(timeout=10)
        run.notes.append(
            ("arming refused: " if not ok else "ARMED with two publishers: ") + message
        )
        node.destroy_publisher(pub)
        run.wait_log("plant", "blocked -> disarmed", 10.0)
    finally:
        node.destroy_node()
        context.try_shutdown()
    run.mark("rearmed")
    ok, message = run.arm(timeout=10)
    run.notes.append(f"re-armed after the intruder left: {ok}")


def act_kill_controller(run: FaultRun) -> None:
    _after_start(run)
    run.mark("killed")
    run.signal("controller", signal.SIGKILL)
    time.sleep(0.5)
    run.start("controller", "ehs_control", "ofnbsmc", log_name="controller2")
    run.wait_log("controller2", "reference:", 30.0)  # up, with the reference
    run.wait_log("plant", "publishers on", 0.5)  # a ghost of the killed one, if still listed
    run.wait_log("plant", "blocked -> disarmed", 5.0, only_if="publishers on")
    time.sleep(0.2)
    run.mark("rearmed")
    ok, message = run.arm(timeout=10)
    run.notes.append(f"re-armed: {message}")


def act_freeze_controller(run: FaultRun) -> None:
    _after_start(run, 1.0)
    run.mark("killed")
    run.signal("controller", signal.SIGSTOP)
    time.sleep(0.5)
    run.signal("controller", signal.SIGCONT)
    # it latches a stale-angle fault of its own, and DDS takes a while to deliver to a process
    # that was stopped (faults of 300-500 ms old angles seen up to 1 s after SIGCONT)
    time.sleep(3.0)
    log = run.out / "logs" / "controller.log"
    for attempt in range(3):  # as an operator would: on a loaded machine (a CPU hog) the
        # stack latched a second stale-angle fault right after the first reset, 4 runs of 4
        faults = log.read_text().count("FAULT")
        ok, message = run.trigger("/controller/reset")
        run.notes.append(f"controller reset: {message}")
        time.sleep(0.2)
        if attempt == 0:
            run.mark("rearmed")
        ok, message = run.arm(timeout=10)
        run.notes.append(f"re-armed: {message}")
        time.sleep(1.0)
        if log.read_text().count("FAULT") == faults:
            break


def act_disarm_rearm(run: FaultRun) -> None:
    _after_start(run)
    run.mark("disarm")
    ok, message = run.trigger("/plant/disarm")
    run.notes.append(f"disarmed: {message}")
    # 0.5 s: a disarmed actuator sags under its load and leaves its range (the plant stops)
    # after about 1.2 s; 1 s plus a loaded machine's delays reached that once
    time.sleep(0.5)
    run.mark("rearmed")
    ok, message = run.arm(timeout=10)
    run.notes.append(f"re-armed: {message}")


def act_kill_trajectory(run: FaultRun) -> None:
    _after_start(run)
    run.mark("killed")
    run.signal("trajectory", signal.SIGKILL)


def act_restart_plant(run: FaultRun) -> None:
    _after_start(run)
    run.signal("plant", signal.SIGKILL)
    run.mark("killed")
    record = str((run.out / "plant2.npz").resolve())
    run.start("plant", "ehs_sim", "plant", ("-p", f"ros.record:={record}"), "plant2")
    ok, message = run.arm(timeout=60)
    run.notes.append(f"restarted plant armed: {message}")
    run.wait_progress("plant2", 500, 30.0)  # it runs, answered with 0 V
    run.mark("reset")
    ok, message = run.trigger("/controller/reset")
    run.notes.append(f"controller reset: {message}")


# -- impostors: a second publisher on a contract stream ---------------------------------------
def _impostor(run: FaultRun, topic: str, payload: Callable[[], bytes], rate: float, n: int) -> None:
    """Publish ``n`` messages ``payload()`` at ``rate`` Hz on ``topic`` from the operator's node
    (joined before the stack started: a participant joining mid-run stalls the loops)."""
    from sensor_msgs.msg import JointState

    from ehs_control.ros.contract import stream_qos

    _after_start(run)
    pub = run.operator.node.create_publisher(JointState, topic, stream_qos())
    matched = time.monotonic() + 5.0  # discovery of the new endpoint, else the first is lost
    while pub.get_subscription_count() == 0 and time.monotonic() < matched:
        time.sleep(0.01)
    try:
        run.mark("impostor")
        for _ in range(n):
            pub.publish(payload())
            time.sleep(1.0 / rate)
        run.mark("impostor_done")
        time.sleep(0.3)
    finally:
        run.operator.node.destroy_publisher(pub)


def _angle(value: float, positions: int = 1) -> Callable[[], bytes]:
    """An /ehs/angle sample stamped now, without the driver's session token."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import JOINT_NAME

    return lambda: wire.encode_joint_state(
        time.time_ns(), (JOINT_NAME,), position=(value,) * positions
    )


def act_angle_impostor_huge(run: FaultRun) -> None:
    # 20 over 20 ms: a controller stalled on a loaded machine keeps only its newest 10 samples
    _impostor(run, "/ehs/angle", _angle(1e6), 1000.0, 20)


def act_angle_impostor_plausible(run: FaultRun) -> None:
    _impostor(run, "/ehs/angle", _angle(0.8), 2000.0, 1000)


def act_angle_malformed(run: FaultRun) -> None:
    _impostor(run, "/ehs/angle", _angle(0.8, positions=5), 2000.0, 200)


def act_command_impostor(run: FaultRun) -> None:
    from ehs_control.ros import wire
    from ehs_control.ros.contract import PUMP_NAME

    codec = wire.JointValueCodec(PUMP_NAME, "effort")
    _impostor(run, "/ehs/pump_voltage", lambda: codec.encode(time.time_ns(), 500.0), 2000.0, 1000)


class _Eavesdropper:
    """What anyone on the domain reads: (stamp, frame_id) of the newest /ehs/angle and
    /ehs/pump_voltage messages (the session token, a real sequence number and tag), on the
    operator's node; :meth:`spin` takes what came."""

    def __init__(self, run: FaultRun) -> None:
        from sensor_msgs.msg import JointState

        from ehs_control.ros.contract import stream_qos

        self.run, self.newest = run, {}
        node = run.operator.node
        self.subs = [node.create_subscription(JointState, t, self._keep(t), stream_qos())
                     for t in ("/ehs/angle", "/ehs/pump_voltage")]  # fmt: skip
        give_up = time.monotonic() + 15.0  # discovery of the new endpoints, on a loaded machine
        while len(self.newest) < 2 and time.monotonic() < give_up:
            self.spin(0.01)
        if len(self.newest) < 2:
            raise EhsError(f"saw only {sorted(self.newest)} in 15 s")

    def _keep(self, topic: str) -> Callable[[Any], None]:
        def _take(m: Any) -> None:
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            self.newest[topic] = (stamp, m.header.frame_id)

        return _take

    def spin(self, timeout: float = 0.0) -> None:
        self.run.operator.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        for sub in self.subs:
            self.run.operator.node.destroy_subscription(sub)


def act_angle_token_spoof(run: FaultRun) -> None:
    """A spoofed angle: the angle's frame_id (its session token) copied off the
    topic, 1.1 rad stamped an hour ahead, four times."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import JOINT_NAME

    _after_start(run)
    spy = _Eavesdropper(run)
    spy.close()
    frame = spy.newest["/ehs/angle"][1]
    hour = 3600 * 1_000_000_000
    _impostor(run, "/ehs/angle", lambda: wire.encode_joint_state(
        time.time_ns() + hour, (JOINT_NAME,), position=(1.1,), frame_id=frame), 5.0, 4)  # fmt: skip


def act_command_token_copy(run: FaultRun) -> None:
    """A copied token: 500 V commands that copy the controller's frame_id (the
    token, a sequence number and a tag read off /ehs/pump_voltage) and answer the newest
    angle sample, at 2 kHz for 0.5 s."""
    from sensor_msgs.msg import JointState

    from ehs_control.ros import wire
    from ehs_control.ros.contract import PUMP_NAME, stream_qos

    _after_start(run)
    spy = _Eavesdropper(run)
    pub = run.operator.node.create_publisher(JointState, "/ehs/pump_voltage", stream_qos())
    try:
        run.mark("impostor")
        for _ in range(1000):
            spy.spin()  # keep answering a recent sample
            stamp, frame = spy.newest["/ehs/angle"][0], spy.newest["/ehs/pump_voltage"][1]
            pub.publish(wire.encode_joint_state(stamp, (PUMP_NAME,), effort=(500.0,),
                                                frame_id=frame))  # fmt: skip
            time.sleep(0.0005)
        run.mark("impostor_done")
        time.sleep(0.3)
    finally:
        run.operator.node.destroy_publisher(pub)
        spy.close()


def act_rogue_arm(run: FaultRun) -> None:
    """After the operator's e-stop, someone on the domain without the stack's key tries to
    move the pump again: the plain Trigger ``~/arm`` and ``~/reset`` (``ros2 service call``),
    an unsigned release (``/ehs/estop`` false), requests signed with another key; then the
    operator's own arm, which must still find the e-stop engaged. Lockstep: time holds while
    the plant is not armed, so any tick before the operator's release is a tick the rogue
    armed."""
    from ehs_control.ros.requests import RequestClient

    _after_start(run)
    operator = run.operator
    _, run.marks["estop"] = operator.estop(True)
    for service in ("/plant/arm", "/plant/reset", "/controller/reset", "/plant/arm"):
        ok, message = operator.call_service(service, timeout=10)
        run.notes.append(f"rogue {service}: {'ACCEPTED' if ok else 'refused'}: {message}")
        if service == "/plant/reset":
            operator.publish_estop(False)  # unsigned release: ignored
    rogue = RequestClient(operator.node, bytes(32), operator._spin, retry_s=0.5)  # another key
    try:
        for what in ("estop_release", "arm"):
            try:
                ok, message = rogue.call("/plant", what, timeout=1.5)
                run.notes.append(f"rogue signed {what}: ANSWERED {ok}: {message}")
            except EhsError as err:
                run.notes.append(f"rogue signed {what}: refused ({err})")
    finally:
        rogue.close()
    ok, message = run.arm(timeout=10)  # the operator, before releasing: still e-stopped?
    run.notes.append(f"operator's arm before the release: {ok}: {message}")
    run.mark("release")
    operator.estop(False)
    ok, message = run.arm(timeout=10)
    run.notes.append(f"operator re-armed after the signed release: {ok}: {message}")


def act_reference_impostor(run: FaultRun) -> None:
    """A second trajectory node with another reference (smaller amplitude, later start), left
    running: the outside report saw the controller switch references 20 times a second."""
    _after_start(run)
    run.mark("impostor")
    start = time.time_ns() + 300_000_000
    run.start(
        "trajectory_b",
        "ehs_control",
        "trajectory",
        ("-p", "sine.amplitude:=0.05", "-p", f"ros.start_ns:={start}"),
        log_name="trajectory_b",
    )
    run.wait_log("trajectory_b", "starts at", 30.0)
    time.sleep(1.5)


def act_kill_controller_wall(run: FaultRun) -> None:
    _after_start(run, 1.5)
    run.mark("killed")
    run.signal("controller", signal.SIGKILL)


#: What an attacker on the domain sets to lift every limit and watchdog.
LIFTING = {
    "controller": {
        "safety.voltage_limit": math.inf,
        "safety.slew_limit": math.inf,
        "safety.angle_limit": 1000.0,
        "safety.hold_ticks": 10**9,
        "safety.measurement_timeout": 1e9,
        "safety.saturation_time": 1e9,
    },
    "plant": {
        "safety.voltage_limit": math.inf,
        "safety.slew_limit": math.inf,
        "safety.command_timeout": 1e9,
    },
}


def act_lift_limits(run: FaultRun) -> None:
    """``ros2 param set`` of every limit to .inf (and the watchdogs to 1e9 s) on the
    controller and the plant while the pump runs; what each node answered and read back."""
    _after_start(run)
    run.mark("lift")
    accepted = 0
    for node, values in LIFTING.items():
        params = run.operator.parameters(node)
        before = params.get(list(values))
        answers = params.set(values)
        after = params.get(list(values))
        for name, (ok, reason) in answers.items():
            accepted += ok
            run.notes.append(f"{node} {name}: {'ACCEPTED' if ok else reason}")
        if after != before:
            run.marks["changed"] = 1
            run.notes.append(f"{node}: values CHANGED from {before} to {after}")
    run.marks["accepted"] = accepted


# -- bounded message work: a JointTrajectory far above the cap -------------------------------
#: The cap on a JointTrajectory's points (``controller.ros.max_trajectory_points``).
TRAJECTORY_CAP = int(defaults()["controller"]["ros.max_trajectory_points"])

#: The points of the huge trajectory: ten times the cap.
HUGE_POINTS = 10 * TRAJECTORY_CAP


def slow_trajectory(n: int, stamp_ns: int = 0) -> bytes:
    """A serialized ``n``-point JointTrajectory stamped ``stamp_ns`` (run clock; 0: the next
    periods): a 0.05 rad sine over ``n`` ms from 0.5 s on, ending at rest (valid: within
    every check but the cap)."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import JOINT_NAME

    t = 0.5 + np.arange(n) * 1e-3
    y = 0.05 * np.sin(2 * np.pi * (t - 0.5) / max(t[-1] - 0.5, 1e-3))
    y[-1] = 0.0
    times_ns = [round(x * 1e9) for x in t]
    empty = np.zeros((n, 0))
    return wire.encode_joint_trajectory(stamp_ns, [JOINT_NAME], times_ns, y[:, None], empty, empty)


def publish_on(operator: Operator, topic: str, data: bytes) -> str:
    """Publish the serialized JointTrajectory ``data`` on ``topic`` from the operator's node
    and wait until it was acknowledged; returns what happened."""
    from rclpy.duration import Duration
    from trajectory_msgs.msg import JointTrajectory

    pub = operator.node.create_publisher(JointTrajectory, topic, 10)
    try:
        matched = time.monotonic() + 5.0
        while pub.get_subscription_count() == 0 and time.monotonic() < matched:
            time.sleep(0.01)
        pub.publish(data)
        acked = pub.wait_for_all_acked(timeout=Duration(seconds=10))
        return f"{len(data)} bytes {'acknowledged' if acked else 'NOT acknowledged'}"
    finally:
        operator.node.destroy_publisher(pub)


def _publish_trajectory(run: FaultRun, data: bytes) -> None:
    """Publish ``data`` on ``/controller/joint_trajectory`` (noted in the run)."""
    run.notes.append(publish_on(run.operator, "/controller/joint_trajectory", data))


def act_huge_trajectory(run: FaultRun) -> None:
    """A trajectory of ten times the cap while the pump runs, then
    one at the cap (stamped 0: taken once the worker has planned it). The worker plans on
    wall time while lockstep time runs on: under a CPU hog beside two ROS tests the plan was
    not ready before a 2 s run ended. So the run is long, and ends 1.5 s after the
    controller says it follows the trajectory (or 60 s after it was sent)."""
    huge = slow_trajectory(HUGE_POINTS)
    _after_start(run, 1.0)
    run.mark("huge")
    _publish_trajectory(run, huge)
    time.sleep(0.3)
    run.mark("at_cap")
    _publish_trajectory(run, slow_trajectory(TRAJECTORY_CAP))
    if run.wait_log("controller", "following the joint trajectory", 60.0):
        time.sleep(1.5)  # the check wants 1 s of ticks after both messages
    run.finished = True
