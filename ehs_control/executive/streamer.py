"""The executive's streamer: its own process, reading the loop's shared ring.

Every row goes to the MCAP log (``executive.mcap``: the topics, types and layout of a topic-stack
log, written by :class:`ehs_control.ros.tick_log.TickMessages`); every ``publish_every``-th row
is published on the contract topics, except while the streamer is behind the loop (the ring
more than an eighth full: lockstep outrunning what DDS takes, or in wall mode a machine too
busy for the streamer): the topics are a live view and are thinned then (rows counted as
``publish_skipped_rows`` in the log's metadata), the log is complete. Being another process,
its encoding, compression and DDS calls never hold the loop's GIL. It ends once the loop says
it is done and the ring is empty, then waits for the loop's final figures (written as the log's
``ehs_executive`` metadata). If the loop's process dies (SIGKILL), it finishes the log with
what the ring holds, so the run's record is kept.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.executive.ring import TickRing
from ehs_control.ros import wire
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    DRIVER_STATE_FIELDS,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_CLOCK,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_CONTROLLER_STATE,
    TOPIC_DRIVER_STATE,
    TOPIC_REFERENCE_SPEC,
    TOPIC_SIM_CONFIG,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
)
from ehs_control.ros.loop import background_priority

__all__ = ["StreamPlan", "own_ros_args", "stream_main"]

#: take at most this many rows per pass
_BATCH = 4096
#: a batch is not published while the ring holds more than 1/_BEHIND of its capacity: the
#: streamer is behind (lockstep runs faster than DDS takes messages) and the log comes first
_BEHIND = 8


@dataclass(frozen=True)
class StreamPlan:
    """What the streamer process needs (picklable: passed to a spawned process)."""

    ring_name: str
    fields: tuple[str, ...]
    capacity: int
    mcap: str  # '' = no log
    publish_every: int  # 0 = no topics
    frame_id: str  # the angle's frame_id (the session token)
    clock_every: int  # /clock in the log every N ticks (lockstep), 0 = none
    mode: str
    source: str
    spec_text: str
    controller_text: str
    sim_text: str  # '' = hardware (no /ehs/sim/config, no truth)
    truth: bool = True  # the simulator gives the true state (a simulated CANopen drive: no)
    avoid_cpu: int = -1  # the loop's CPU (executive.cpu): the streamer runs on the others
    namespace: str = "/"  # the controller node's: topics and log channels live there
    robot_text: str = ""  # the URDF on /robot_description ('' = none)
    joint_every: int = 0  # /joint_states every N ticks (0 = none)


#: the remap sources that rename a node (``__name`` is the older spelling)
_NODE_NAME_REMAPS = ("__node", "__name")


def own_ros_args(argv: Sequence[str]) -> list[str]:
    """The streamer's rcl arguments: the controller's command line (``sys.argv``, which a
    spawned process inherits: topic remaps and log levels apply to it too) without the remaps
    of the node's name (``-r __node:=controller``, as ``ros2 launch`` passes them; also with a
    node prefix, ``-r controller:__node:=x``), so the streamer stays ``ehs_streamer`` beside
    the controller instead of a second node of the controller's name."""
    out: list[str] = []
    args = list(argv)
    j = 0
    while j < len(args):
        if args[j] in ("-r", "--remap") and j + 1 < len(args):
            source = args[j + 1].split(":=", 1)[0].rsplit(":", 1)[-1]
            if source not in _NODE_NAME_REMAPS:
                out += args[j : j + 2]
            j += 2
        else:
            out.append(args[j])
            j += 1
    return out


def _columns(fields: tuple[str, ...]) -> dict[str, Any]:
    i = {name: j for j, name in enumerate(fields)}
    ctl = [i[f] for f in ("yd", "yd_dot", "yd_ddot", "yd_dddot", "y_meas", "u_cmd")]
    ctl += [i[f] for f in CONTROLLER_STATE_FIELDS[7:]]
    cols = {
        "i": i,
        "ctl": ctl,
        "drv": [i["u_cmd"], i["u_applied"], i["state"]],
        "truth": [i[f] for f in TRUTH_FIELDS[1:]],
    }
    assert len(cols["ctl"]) == len(CONTROLLER_STATE_FIELDS) - 1
    assert len(cols["drv"]) == len(DRIVER_STATE_FIELDS) - 1
    return cols


class _Publisher:
    """The per-tick contract topics on DDS (a node of its own)."""

    def __init__(self, plan: StreamPlan, cols: dict[str, Any]) -> None:
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        from ehs_control.ros.contract import (
            TOPIC_JOINT_STATES,
            TOPIC_ROBOT_DESCRIPTION,
            latched_qos,
            node_topic,
            stream_qos,
        )

        # the loop's process ends the run (Ctrl-C reaches it too): rclpy must not shut this
        # context down under the streamer on SIGINT
        rclpy.init(args=own_ros_args(sys.argv), signal_handler_options=SignalHandlerOptions.NO)
        self.rclpy = rclpy
        self.node = rclpy.create_node(
            "ehs_streamer", namespace=plan.namespace, start_parameter_services=False
        )
        qos = stream_qos()

        def pub(kind: Any, topic: str) -> Any:
            return self.node.create_publisher(kind, node_topic(topic), qos)

        self.angle = pub(JointState, TOPIC_ANGLE)
        self.command = pub(JointState, TOPIC_COMMAND)
        self.state = pub(Float64MultiArray, TOPIC_CONTROLLER_STATE)
        self.driver = pub(Float64MultiArray, TOPIC_DRIVER_STATE)
        self.truth = pub(Float64MultiArray, TOPIC_TRUTH) if plan.sim_text and plan.truth else None
        self.angle_codec = wire.JointValueCodec(JOINT_NAME, "position", plan.frame_id)
        self.command_codec = wire.JointValueCodec(PUMP_NAME, "effort", plan.frame_id)
        self.state_enc = wire.Float64ArrayEncoder(CONTROLLER_STATE_FIELDS)
        self.driver_enc = wire.Float64ArrayEncoder(DRIVER_STATE_FIELDS)
        self.truth_enc = wire.Float64ArrayEncoder(TRUTH_FIELDS)
        self.every = plan.publish_every
        self.cols = cols
        # the actuator as a robot (ehs_control.ros.robot), off the loop's process
        self.robot = self.node.create_publisher(
            String, node_topic(TOPIC_ROBOT_DESCRIPTION), latched_qos()
        )
        if plan.robot_text:
            self.robot.publish(String(data=plan.robot_text))
        self.joints = self.node.create_publisher(JointState, node_topic(TOPIC_JOINT_STATES), 10)
        self.joint_every = plan.joint_every
        # lockstep: the run's clock for the nodes' and ROS tools' sim time (use_sim_time), at
        # the topics' rate
        self.clock = None
        if plan.clock_every:
            from rosgraph_msgs.msg import Clock

            self.clock = self.node.create_publisher(Clock, node_topic(TOPIC_CLOCK), 10)

    def publish(self, stamps: np.ndarray, rows: np.ndarray) -> None:
        c, i = self.cols, self.cols["i"]
        ticks = rows[:, i["tick"]].astype(np.int64)
        ran = rows[:, i["ran"]] > 0  # a missed period: nothing to publish
        for j in np.flatnonzero((ticks % self.every == 0) & ran).tolist():
            s, r = int(stamps[j]), rows[j]
            t = s / 1e9
            if self.clock is not None:
                self.clock.publish(wire.encode_clock(s))
            if r[i["sampled"]]:
                self.angle.publish(self.angle_codec.encode(s, float(r[i["y_meas"]])))
            self.command.publish(self.command_codec.encode(s, float(r[i["u_cmd"]])))
            self.state.publish(self.state_enc.encode(np.r_[t, r[c["ctl"]]]))
            self.driver.publish(self.driver_enc.encode(np.r_[t, r[c["drv"]]]))
            if self.truth is not None:
                self.truth.publish(self.truth_enc.encode(np.r_[t, r[c["truth"]]]))
        if self.joint_every:
            self.publish_joints(stamps, rows, ticks, ran)

    def publish_joints(
        self, stamps: np.ndarray, rows: np.ndarray, ticks: np.ndarray, ran: np.ndarray
    ) -> None:
        """``/joint_states`` of the rows every ``joint_every`` ticks with a finite angle."""
        from ehs_control.ros.robot import joint_state_message, joint_state_ticks

        i = self.cols["i"]
        for j in joint_state_ticks(ticks, ran, rows[:, i["y_meas"]], self.joint_every).tolist():
            r = rows[j]
            msg = joint_state_message(
                int(stamps[j]), r[i["y_meas"]], r[i["yd"]], r[i["x2h"]], r[i["yd_dot"]]
            )
            self.joints.publish(msg)

    def close(self) -> None:
        self.node.destroy_node()
        if self.rclpy.ok():
            self.rclpy.shutdown()


def _open_log(plan: StreamPlan) -> tuple[Any, Any]:
    """The log's writer with its latched settings written, and the per-tick messages' encoder
    (:class:`~ehs_control.ros.tick_log.TickMessages`); (None, None) without a log."""
    from ehs_control.ros import mcap_writer
    from ehs_control.ros.bag import BagWriter
    from ehs_control.ros.tick_log import RobotMessages, TickMessages, add_log_topics

    if not plan.mcap:
        return None, None
    # as the recorder: STEM.incomplete.mcap until closed whole, then the final name
    writer = BagWriter(Path(plan.mcap), namespace=plan.namespace, recoverable=True)
    writer.add_metadata("ehs_run", {"source": plan.source, "clock": plan.mode})
    add_log_topics(writer)
    stamp = 0 if plan.mode == "sim" else time.time_ns()
    writer.write(TOPIC_REFERENCE_SPEC, stamp, wire.encode_string(plan.spec_text))
    writer.write(TOPIC_CONTROLLER_CONFIG, stamp, wire.encode_string(plan.controller_text))
    if plan.sim_text:
        writer.write(TOPIC_SIM_CONFIG, stamp, wire.encode_string(plan.sim_text))
    robot = None
    if plan.robot_text and plan.joint_every:
        robot = RobotMessages(plan.robot_text, plan.joint_every)
    ticks = TickMessages(writer, plan.clock_every, plan.frame_id, robot=robot)
    mcap_writer.warm_up()  # a first compile at idle priority would lag the log by seconds
    return writer, ticks


def _log_rows(plan: StreamPlan, ticks: Any, cols: dict[str, Any], stamps: Any, rows: Any) -> None:
    """One batch of the ring's rows into the log."""
    i = cols["i"]
    ticks.write(
        stamps.tolist(), rows[:, i["y_meas"]], rows[:, i["u_cmd"]], rows[:, cols["drv"]],
        rows[:, cols["ctl"]], rows[:, cols["truth"]] if plan.sim_text and plan.truth else None,
        k0=int(rows[0, i["tick"]]), sampled=rows[:, i["sampled"]] > 0, ran=rows[:, i["ran"]] > 0,
    )  # fmt: skip


def _stream(
    plan: StreamPlan, ring: TickRing, ticks: Any, publisher: _Publisher | None, parent: int
) -> tuple[int, int, str]:
    """Take the ring's rows until the loop is done (or gone) and the ring empty: each into the
    log, the topics while not behind. Returns (rows streamed, rows not published, error)."""
    cols = _columns(plan.fields)
    streamed = skipped = 0
    try:
        while True:
            # the loop's process gone (SIGKILL): finish the log with what the ring holds
            done = ring.done or os.getppid() != parent  # read before taking: no row left behind
            stamps, rows = ring.take(_BATCH)
            if len(stamps):
                if ticks is not None:
                    _log_rows(plan, ticks, cols, stamps, rows)
                if publisher is not None:
                    if len(ring) < ring.capacity // _BEHIND:
                        publisher.publish(stamps, rows)
                    else:  # behind the loop (lockstep outruns DDS): the log comes first
                        skipped += len(stamps)
                streamed += len(stamps)
            elif done:
                break
            else:
                time.sleep(0.002)
    except BaseException as err:  # noqa: BLE001 - reported to the loop's process
        return streamed, skipped, f"{type(err).__name__}: {err}"
    return streamed, skipped, ""


def _final_figures(conn: Connection, parent: int) -> dict[str, str]:
    """The loop's final figures (``{}`` if it is gone; then the log says it stopped early)."""
    final: dict[str, str] = {}
    try:
        if os.getppid() == parent and conn.poll(30.0):
            final = conn.recv()
    except (OSError, EOFError):
        final = {}
    if os.getppid() != parent:
        final = final | {"stopped_early": "the controller's process died; the log ends there"}
    return final


def _close_log(plan: StreamPlan, writer: Any, figures: dict[str, str]) -> str:
    """Write the ``ehs_executive`` metadata and finish the log; an error text or ''."""
    from ehs_control.ros.bag import incomplete_path

    try:
        writer.add_metadata("ehs_executive", figures)
        writer.close()
    except OSError as err:  # a full disk: what was written stays under the incomplete name
        writer.abort()
        return (
            f"cannot finish {plan.mcap}: {err.strerror or err}; what was written stays "
            f"readable in {incomplete_path(plan.mcap)}"
        )
    return ""


def stream_main(plan: StreamPlan, conn: Connection) -> None:
    """The streamer process: ring -> log and topics; the final figures from ``conn``."""
    # Ctrl-C in a terminal signals the whole process group: the loop's process stops the
    # run and tells the streamer, which must finish the log, not die half-way through it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # runs only when a CPU is idle, off the loop's CPU when it is pinned: the streamer has
    # the ring to catch up with, the loop its deadline
    background_priority(19, True, plan.avoid_cpu)
    ring = TickRing.attach(plan.ring_name, plan.fields, plan.capacity)
    writer, ticks = _open_log(plan)
    publisher = _Publisher(plan, _columns(plan.fields)) if plan.publish_every else None
    conn.send("ready")  # the loop starts once its streamer is up (imports cost ~1 s of CPU)
    parent = os.getppid()
    streamed, skipped, error = _stream(plan, ring, ticks, publisher, parent)
    background_priority(19, idle=False)  # the loop is done: the log's end without waiting
    final = _final_figures(conn, parent)
    if writer is not None:
        figures = {"streamed": str(streamed), "publish_skipped_rows": str(skipped)}
        closing = _close_log(plan, writer, final | figures)
        error = error or closing
    if publisher is not None:
        publisher.close()
    try:
        conn.send({"streamed": streamed, "publish_skipped_rows": skipped, "error": error})
    except OSError:
        pass  # nobody left to tell
    ring.close()
