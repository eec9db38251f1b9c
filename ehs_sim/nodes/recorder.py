"""The recorder node (``ros2 run ehs_sim recorder``): the stack's topics into one MCAP file.

Writes what rosbag2's MCAP storage writes (profile ``ros2``, ``cdr`` messages, ``ros2msg``
schemas with dependencies, ``offered_qos_profiles`` per channel, the ``rosbag2`` metadata
record, zstd chunks, a summary with statistics), so ``ros2 bag``, Foxglove, rosbags and the
``mcap`` tools open it, and ``ehs report``/``replay``/``rerun`` work on it.

- Messages are taken serialized (raw subscriptions) and never decoded; the taking thread only
  appends them to a queue, a writer thread compresses and writes. Recorded: the contract's
  topics and the robot's (``/joint_states``, ``/robot_description``); derived on the writer
  thread (:class:`Derived`): the named-field twin of each Float64MultiArray message
  (:mod:`ehs_control.ros.named`) and the joints' ``/tf`` of each ``/joint_states``.
- Times: in ``sim`` mode log time is the run's simulated clock when the message was taken (the
  newest stamp seen on ``/clock`` or ``/ehs/angle``) and publish time the message's own stamp
  where it has one; in ``wall`` mode rmw's receive and source timestamps (system time).
- Per-tick subscriptions have a deep history (``recorder.queue_depth``). By default they
  are best effort, as the publishers of wall mode and ``ehs replay`` offer (a reliable reader
  would not match them): nothing waits for the recorder, and what it misses is counted from
  the publication sequence numbers (on ``/diagnostics`` and in the log's ``ehs_recorder``
  metadata).
- Lockstep (``sim`` mode) is complete by construction: the per-tick writers are reliable
  there (``stream_qos(lockstep=True)``; the control path's readers stay best effort), the
  recorder's readers are reliable too (``recorder.reliable_streams``, set by ``ehs up``), so a
  sample the transport drops is repaired and each topic arrives in order; and the recorder
  publishes how far it has taken the stamped streams
  (``/ehs/recorder/progress``: [id, stamp ns], the *oldest* of the newest stamps of angle and
  command, on every advance, at most every ``PROGRESS_EVERY_S``, and as a heartbeat), while
  the plant runs at most ``plant.ros.recorder_window`` ticks ahead of it, so no writer history
  (:data:`~ehs_control.ros.contract.LOCKSTEP_DEPTH`) is overwritten before it was taken. At
  the end, each node waits before it goes away until its reliable readers have acknowledged
  what it sent (:func:`~ehs_control.ros.loop.flush_publishers`): the plant ends up to a window
  ahead of the recorder, and a destroyed writer cannot repair a sample its reader missed.
- Crash safety: a chunk is closed when it reaches ``recorder.chunk_size`` bytes or is
  ``recorder.flush_period`` s old, and handed to the OS. A SIGKILL loses at most that period
  (plus the queue, milliseconds); the rest reads without the summary. SIGINT/SIGTERM drain the
  subscriptions and finish the file (summary, statistics, rosbag2 record). The file is written
  as ``<stem>.incomplete.mcap`` and renamed to ``recorder.path`` only once finished whole: a
  killed recorder, or one stopped by a full disk, leaves its readable part under that name.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.ros import wire
from ehs_control.ros.bag import BagWriter, QosYaml, incomplete_path
from ehs_control.ros.contract import (
    ROBOT_TOPICS,
    TOPIC_ANGLE,
    TOPIC_CLOCK,
    TOPIC_COMMAND,
    TOPIC_DIAGNOSTICS,
    TOPIC_ESTOP,
    TOPIC_JOINT_STATES,
    TOPIC_RECORDER_PROGRESS,
    TOPIC_ROBOT_DESCRIPTION,
    TOPIC_TF,
    TOPICS,
    estop_qos,
    node_topic,
    qos_for,
)
from ehs_control.ros.diagnostics import diagnostic_array
from ehs_control.ros.loop import WaitLoop, run_node
from ehs_control.ros.messages import message_class
from ehs_control.ros.named import DERIVED_TOPICS, NAMED_STREAMS
from ehs_control.ros.node_params import declare_sections, usage_text
from ehs_control.ros.robot import tf_message, urdf_joints
from ehs_control.ros.wire import header_stamp

__all__ = ["RecorderNode", "main"]

NODE_NAME = "recorder"
#: Types whose serialized form starts with a stamp (Header or Time): publish time = that stamp.
_STAMPED = {
    "sensor_msgs/msg/JointState",
    "diagnostic_msgs/msg/DiagnosticArray",
    "trajectory_msgs/msg/JointTrajectory",
    "rosgraph_msgs/msg/Clock",
}
#: After a stop request, keep taking until the topics are quiet this long [s] (at most 2 s).
_DRAIN_QUIET_S = 0.2
#: Lockstep progress: published on an advance at most this often, else as a heartbeat [s].
PROGRESS_EVERY_S = 0.0005
PROGRESS_HEARTBEAT_S = 0.02
#: Joint states kept until the URDF comes (then their transforms are written).
_PENDING_JOINTS = 1000
#: The stamped per-tick topics whose progress the recorder acknowledges (lockstep).
_ACKED = (TOPIC_ANGLE, TOPIC_COMMAND)


#: What the recorder takes from DDS: the contract's topics and the robot's.
RECORDED: dict[str, tuple[str, str]] = {**TOPICS, **ROBOT_TOPICS}


def parse_topics(text: str) -> list[str]:
    """``recorder.topics``: comma-separated topics of the stack (:data:`RECORDED`), '' = all."""
    topics = [t.strip() for t in text.split(",") if t.strip()]
    for t in topics:
        if t not in RECORDED:
            raise ConfigError(
                f"recorder.topics: {t!r} is not a topic of the stack (known: {', '.join(RECORDED)})"
            )
    return topics or list(RECORDED)


class Derived:
    """The log's messages derived from what is taken (on the writer thread): the named-field
    twin of each Float64MultiArray stream (:mod:`ehs_control.ros.named`) and, from
    ``/joint_states`` and the URDF on ``/robot_description``, the joints' ``/tf``."""

    def __init__(self, writer: BagWriter, topics: Sequence[str]) -> None:
        self.w = writer
        self.twins = {t: NAMED_STREAMS[t] for t in topics if t in NAMED_STREAMS}
        for source, twin in self.twins.items():
            kind = TOPICS[source][1]
            writer.add_topic(twin.topic, twin.type_name, QosYaml.for_kind(kind))
        self.tf = TOPIC_JOINT_STATES in topics and TOPIC_ROBOT_DESCRIPTION in topics
        if self.tf:
            writer.add_topic(TOPIC_TF, DERIVED_TOPICS[TOPIC_TF][0], QosYaml.for_kind("reliable"))
        self.sources = frozenset(self.twins) | (
            {TOPIC_JOINT_STATES, TOPIC_ROBOT_DESCRIPTION} if self.tf else frozenset()
        )
        self.joints: list[Any] = []
        #: joint states taken before the URDF (their transforms follow it)
        self.pending: deque[tuple[int, bytes, int]] = deque(maxlen=_PENDING_JOINTS)

    def write(self, topic: str, log_time: int, data: bytes, publish_time: int) -> None:
        """What ``data`` of ``topic`` (one of :attr:`sources`) gives; a message that does not
        decode gives nothing (it is in the log as it came)."""
        twin = self.twins.get(topic)
        if twin is not None:
            named = twin.from_array(data)
            if named is not None:
                self.w.write(twin.topic, log_time, named, publish_time)
            return
        try:
            if topic == TOPIC_ROBOT_DESCRIPTION:
                self.joints = urdf_joints(wire.decode_string(data))
                while self.pending and self.joints:
                    self._transforms(*self.pending.popleft())
            elif self.joints:
                self._transforms(log_time, data, publish_time)
            else:
                self.pending.append((log_time, data, publish_time))
        except (wire.WireError, ValueError, AttributeError, SyntaxError):
            pass

    def _transforms(self, log_time: int, data: bytes, publish_time: int) -> None:
        """``/tf`` of a serialized ``/joint_states`` (at its log and publish times)."""
        js = wire.decode_joint_state(data)
        at = dict(zip(js.names, js.position, strict=False))
        self.w.write(TOPIC_TF, log_time, tf_message(self.joints, at, js.stamp_ns), publish_time)


class RecorderNode:
    """Subscriptions, queue and writer thread (built by :func:`main`)."""

    def __init__(self, node: Any, args: Sequence[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Int64MultiArray

        self.node = node
        self.log = node.get_logger()
        self.cfg = cfg = declare_sections(node, NODE_NAME, args=args)[NODE_NAME]
        self.mode = cfg["ros.clock_mode"]
        if cfg["nice"]:
            os.nice(int(cfg["nice"]))  # this process and the writer thread started below
        self.topics = parse_topics(cfg["topics"])
        self.reliable = bool(cfg["reliable_streams"])
        self.path = Path(cfg["path"] or time.strftime("ehs_%Y%m%d-%H%M%S.mcap"))
        self.flush_period = float(cfg["flush_period"])
        self.writer = BagWriter(
            self.path, chunk_size=int(cfg["chunk_size"]), namespace=node.get_namespace(),
            recoverable=True,
        )  # fmt: skip
        self.writer.add_metadata("ehs_run", {"source": "recorder", "clock": self.mode})
        self.queue: deque[tuple[str, int, bytes, int]] = deque()
        self.received = dict.fromkeys(self.topics, 0)
        self.lost = dict.fromkeys(self.topics, 0)
        #: per sequenced topic, how many messages its publisher had sent before the first one
        #: this recorder took (a recorder that joined late; or, right after discovery, samples
        #: sent before the reader had matched the writer): not counted as lost
        self.before_first: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}
        self.clock_ns = 0
        self.max_queue = 0
        self.loop = WaitLoop(node)
        self.loop.install_signal_handlers()
        for topic in self.topics:
            type_name, kind = RECORDED[topic]
            self.writer.add_topic(topic, type_name, QosYaml.for_kind(kind, self.reliable))
            # (/clock in lockstep: as many in flight as the streams, a tenth of them)
            deep = kind == "stream" or (self.reliable and topic == TOPIC_CLOCK)
            depth = int(cfg["queue_depth"]) if deep else 100
            qos = qos_for(kind, depth, lockstep=self.reliable)
            if topic == TOPIC_ESTOP:  # the volatile reader matches every e-stop publisher
                qos = estop_qos()[1]
            sub = node.create_subscription(
                message_class(type_name), node_topic(topic), _noop, qos, raw=True
            )
            self.loop.add(sub, self._handler(topic, type_name), with_info=True)
        self.derived = Derived(self.writer, self.topics)
        self.pub_diag = node.create_publisher(DiagnosticArray, node_topic(TOPIC_DIAGNOSTICS), 10)
        # lockstep flow control: the newest stamp taken per acknowledged stream [ns]
        self.newest_ns: dict[str, int] = {}
        self.acks_anything = any(t in _ACKED for t in self.topics)
        self.pub_progress = node.create_publisher(
            Int64MultiArray, node_topic(TOPIC_RECORDER_PROGRESS), 10
        )
        self.progress = Int64MultiArray()  # data = [this recorder's pid, taken_ns]
        self._progress_sent, self._progress_ns = 0.0, -2
        self.stop_writing = threading.Event()
        self.write_error: BaseException | None = None
        self.thread = threading.Thread(target=self._write_loop, name="mcap-writer", daemon=True)
        self.thread.start()
        self.log.info(f"recording {len(self.topics)} topics to {self.path} ({self.mode} clock)")

    def _handler(self, topic: str, type_name: str) -> Any:
        stamped = type_name in _STAMPED
        drives_clock = topic in (TOPIC_ANGLE, TOPIC_CLOCK)
        acked = topic in _ACKED
        sequenced = RECORDED[topic][1] == "stream" or topic == TOPIC_CLOCK  # one publisher each
        queue, received, lost, last = self.queue, self.received, self.lost, self._last_seq
        before = self.before_first
        sim = self.mode == "sim"

        def on_message(data: bytes, info: dict[str, Any]) -> None:
            received[topic] += 1
            if sequenced:
                seq = info.get("publication_sequence_number")
                if seq is not None:
                    prev = last.get(topic)
                    if prev is None:  # messages of this publisher before the first one taken
                        before[topic] = seq - 1
                    elif seq > prev + 1:
                        lost[topic] += seq - prev - 1
                    last[topic] = seq
            if sim:
                stamp = header_stamp(data) if stamped else None
                if drives_clock and stamp is not None and stamp > self.clock_ns:
                    self.clock_ns = stamp
                if acked and stamp is not None and stamp > self.newest_ns.get(topic, -1):
                    self.newest_ns[topic] = stamp
                log_time = self.clock_ns
                queue.append((topic, log_time, data, log_time if stamp is None else stamp))
            else:
                log_time = info.get("received_timestamp") or time.time_ns()
                queue.append((topic, log_time, data, info.get("source_timestamp") or log_time))

        return on_message

    def _write_loop(self) -> None:
        """Writer thread: queue -> MCAP; closes a chunk at least every ``flush_period``."""
        q, w = self.queue, self.writer
        derive, sources = self.derived.write, self.derived.sources
        next_flush = time.monotonic() + self.flush_period
        try:
            while True:
                n = len(q)
                self.max_queue = max(self.max_queue, n)
                for _ in range(min(n, 4096)):
                    topic, log_time, data, publish_time = q.popleft()
                    # MCAP times are unsigned: a stamp before the epoch is written as 0
                    log_time, publish_time = max(log_time, 0), max(publish_time, 0)
                    w.write(topic, log_time, data, publish_time)
                    if topic in sources:
                        derive(topic, log_time, data, publish_time)
                now = time.monotonic()
                if now >= next_flush:
                    w.flush()
                    next_flush = now + self.flush_period
                if n == 0:
                    if self.stop_writing.is_set() and not q:
                        return
                    time.sleep(0.002)
        except BaseException as err:  # noqa: BLE001 - reported by close()
            self.write_error = err

    def publish_progress(self, now: float) -> None:
        """Lockstep: [id, stamp taken] on an advance (rate-limited) and as a heartbeat.

        The stamp taken is the oldest of the newest stamps per stream seen so far (each
        stream arrives in order, reliably: everything before it has been taken too). A
        recorder of none of the stamped streams acknowledges everything (int64 max)."""
        newest = self.newest_ns
        taken = (min(newest.values()) if newest else -1) if self.acks_anything else 2**63 - 1
        since = now - self._progress_sent
        if since < PROGRESS_EVERY_S or (
            taken == self._progress_ns and since < PROGRESS_HEARTBEAT_S
        ):
            return
        self.progress.data = [os.getpid(), taken]
        self.pub_progress.publish(self.progress)
        self._progress_sent, self._progress_ns = now, taken

    def run(self) -> None:
        next_diag = time.monotonic() + 1.0
        sim = self.mode == "sim"
        while not self.loop.stop_requested:
            self.loop.spin_once(PROGRESS_HEARTBEAT_S if sim else 0.05)
            if sim:
                self.publish_progress(time.monotonic())
            if self.write_error is not None:
                raise EhsError(f"cannot write {self.path}: {self.write_error}")
            if time.monotonic() >= next_diag:
                next_diag += 1.0
                self.publish_diagnostics()
        # take what is still queued in DDS before finishing the file
        deadline = time.monotonic() + 2.0
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < _DRAIN_QUIET_S:
            if self.loop.spin_once(0.02):
                quiet_since = time.monotonic()

    def stats(self) -> dict[str, Any]:
        return {
            "received": sum(self.received.values()),
            "written": sum(self.writer.counts().values()),
            "lost": sum(self.lost.values()),
            "queue": len(self.queue),
            "max_queue": self.max_queue,
            **{f"lost {t}": n for t, n in self.lost.items() if n},
        }

    def publish_diagnostics(self) -> None:
        values = self.stats()
        level = 1 if values["lost"] else 0
        text = f"{values['lost']} messages lost" if level else "recording"
        stamp = self.clock_ns if self.mode == "sim" else time.time_ns()
        self.pub_diag.publish(
            diagnostic_array(stamp, "ehs: recorder", str(self.path), level, text, values)
        )

    def close(self) -> None:
        self.stop_writing.set()
        self.thread.join()
        stats = self.stats()
        self.writer.add_metadata(
            "ehs_recorder",
            {
                "received": str(stats["received"]),
                "lost": str(stats["lost"]),
                **{f"lost {t}": str(n) for t, n in self.lost.items() if n},
                **{f"before first {t}": str(n) for t, n in self.before_first.items() if n},
            },
        )
        try:
            self.writer.close()
        except OSError as err:  # (a full disk): one line, the readable part under its name
            raise EhsError(
                f"cannot finish {self.path}: {err.strerror or err}; what was written stays "
                f"readable in {incomplete_path(self.path)}"
            ) from err
        self.log.info(f"wrote {self.path}: {self.writer.counts()}; lost {self.lost}")


def _noop(_: Any) -> None:
    """Placeholder callback: the wait loop dispatches messages itself."""


USAGE = usage_text(
    "ros2 run ehs_sim recorder [--ros-args --params-file FILE -p name:=value ...]\n\n"
    "Records the stack's topics (recorder.topics, default all) into recorder.path (MCAP in\n"
    "rosbag2's layout) as STEM.incomplete.mcap, renamed to recorder.path when Ctrl-C finishes\n"
    "the file; a killed recorder's incomplete file stays readable.",
    NODE_NAME,
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ehs_sim recorder``."""
    args = list(sys.argv if argv is None else argv)
    return run_node(NODE_NAME, lambda node: RecorderNode(node, args), USAGE, args)


if __name__ == "__main__":
    sys.exit(main())
