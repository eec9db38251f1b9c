"""The topic contract between the controller and "the actuator side" (simulated or real).

This is what a real pump driver implements; the README's "Topic contract" table is written from
these constants. All times are in the run's clock: simulated time in lockstep mode (the plant
owns it and publishes ``/clock``), ROS (system) time in wall-clock mode.

========================  ===============================  ========================================
topic                     type                             content
========================  ===============================  ========================================
/ehs/angle                sensor_msgs/msg/JointState       name [ehs_joint], position [y] rad;
                                                           stamp = sample time
/ehs/pump_voltage         sensor_msgs/msg/JointState       name [ehs_pump], effort [u] V (voltage is
                                                           the effort variable of the motor);
                                                           stamp = stamp of the angle it answers
/ehs/controller/state     std_msgs/msg/Float64MultiArray   CONTROLLER_STATE_FIELDS (label of dim 0)
/ehs/sim/truth            std_msgs/msg/Float64MultiArray   TRUTH_FIELDS (simulation only)
/ehs/reference/spec       std_msgs/msg/String              YAML: the trajectory section + start_ns
/ehs/reference/preview    trajectory_msgs/JointTrajectory  the reference at 100 Hz, for display
/ehs/controller/config    std_msgs/msg/String              YAML: the controller section in force
/ehs/sim/config           std_msgs/msg/String              YAML: the plant and run sections (sim)
/ehs/driver/state         std_msgs/msg/Float64MultiArray   DRIVER_STATE_FIELDS: what the actuator
                                                           side received and applied
/ehs/driver/armed         std_msgs/msg/Bool                the actuator side follows (latched)
/ehs/estop                std_msgs/msg/Bool                true = stop now (latched), false = off
/diagnostics              diagnostic_msgs/DiagnosticArray  1 Hz health and timing
/clock                    rosgraph_msgs/msg/Clock          lockstep mode only
/ehs/recorder/progress    std_msgs/msg/Int64MultiArray     [recorder id, newest per-tick stamp
                                                           taken, ns]: lockstep flow control
/joint_states             sensor_msgs/msg/JointState       the joint and its reference ghost at
                                                           50 Hz (:mod:`ehs_control.ros.robot`)
/robot_description        std_msgs/msg/String              the actuator's URDF (latched)
========================  ===============================  ========================================

The actuator streams (``/ehs/angle``, ``/ehs/pump_voltage``) are authenticated: their
``frame_id`` is ``<session token>:<sequence, 16 hex>:<HMAC-SHA256 tag, 32 hex>`` over the
stream, token, sequence, stamp and value, with the key the stack's processes share (``auth.*``;
:class:`ehs_control.ros.wire.SignedValueCodec`, docs/security.md). The session token is the
driver's (the controller answers with it); receivers ignore a message without a valid tag or
with a sequence number not above the last one. The e-stop is open to anyone; what lets the
pump move again (arm, reset, the e-stop's release) is a request signed with the same key on
``/<node>/request`` (std_msgs/String), answered on ``/<node>/request_answer``
(:mod:`ehs_control.ros.requests`); the plain ``~/arm``, ``~/reset`` Triggers and an unsigned
``/ehs/estop`` false are refused while a key is in use.

The names above are those of a stack in the root namespace (what logs show). Nodes use them
relative to their namespace (:func:`node_topic`), so ``--ros-args -r __ns:=/ehs1`` moves the
whole contract to ``/ehs1/ehs/angle``, ``/ehs1/clock`` and so on, and two stacks run side by
side on one domain; only ``/diagnostics`` stays global, as ROS's diagnostic aggregator expects.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.laws import ESTIMATE_NAMES, TRUTH_NAMES

NS_PER_S = 1_000_000_000

#: The stack's Fast DDS profile as installed (``config/fastdds.xml``: a 2 s participant lease,
#: so crashed nodes leave the graph quickly); ``FASTRTPS_DEFAULT_PROFILES_FILE`` points to it.
FASTDDS_PROFILE = Path(sys.prefix) / "share" / "ehs_stack" / "config" / "fastdds.xml"

TOPIC_ANGLE = "/ehs/angle"
TOPIC_COMMAND = "/ehs/pump_voltage"
TOPIC_CONTROLLER_STATE = "/ehs/controller/state"
TOPIC_TRUTH = "/ehs/sim/truth"
TOPIC_REFERENCE_SPEC = "/ehs/reference/spec"
TOPIC_REFERENCE_PREVIEW = "/ehs/reference/preview"
TOPIC_CONTROLLER_CONFIG = "/ehs/controller/config"
TOPIC_SIM_CONFIG = "/ehs/sim/config"
TOPIC_DRIVER_STATE = "/ehs/driver/state"
TOPIC_DRIVER_ARMED = "/ehs/driver/armed"
TOPIC_ESTOP = "/ehs/estop"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_CLOCK = "/clock"
#: Lockstep flow control, not recorded: each recorder says how far it has taken the per-tick
#: streams; the lockstep driver keeps at most ``ros.recorder_window`` ticks ahead of it.
TOPIC_RECORDER_PROGRESS = "/ehs/recorder/progress"

#: Every topic of the stack: (type, QoS kind). ``stream`` = :func:`stream_qos`, ``latched`` =
#: :func:`latched_qos`, ``reliable`` = rclpy's default (reliable, volatile, depth 10). The
#: recorder records these; the offline engine writes the same into ``run.mcap``.
TOPICS: dict[str, tuple[str, str]] = {
    TOPIC_ANGLE: ("sensor_msgs/msg/JointState", "stream"),
    TOPIC_COMMAND: ("sensor_msgs/msg/JointState", "stream"),
    TOPIC_CONTROLLER_STATE: ("std_msgs/msg/Float64MultiArray", "stream"),
    TOPIC_TRUTH: ("std_msgs/msg/Float64MultiArray", "stream"),
    TOPIC_REFERENCE_SPEC: ("std_msgs/msg/String", "latched"),
    TOPIC_REFERENCE_PREVIEW: ("trajectory_msgs/msg/JointTrajectory", "latched"),
    TOPIC_CONTROLLER_CONFIG: ("std_msgs/msg/String", "latched"),
    TOPIC_SIM_CONFIG: ("std_msgs/msg/String", "latched"),
    TOPIC_DRIVER_STATE: ("std_msgs/msg/Float64MultiArray", "stream"),
    TOPIC_DRIVER_ARMED: ("std_msgs/msg/Bool", "latched"),
    TOPIC_ESTOP: ("std_msgs/msg/Bool", "latched"),
    TOPIC_DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", "reliable"),
    TOPIC_CLOCK: ("rosgraph_msgs/msg/Clock", "reliable"),
}

TOPIC_JOINT_STATES = "/joint_states"
TOPIC_ROBOT_DESCRIPTION = "/robot_description"
#: The actuator seen as a robot (:mod:`ehs_control.ros.robot`): the controller side publishes
#: its URDF (latched) and its joints at a decimated rate, in every mode and shell. Named as
#: ROS tools expect them (robot_state_publisher's topics), relative like the contract's.
ROBOT_TOPICS: dict[str, tuple[str, str]] = {
    TOPIC_JOINT_STATES: ("sensor_msgs/msg/JointState", "reliable"),
    TOPIC_ROBOT_DESCRIPTION: ("std_msgs/msg/String", "latched"),
}

#: The joints' transforms (tf2_msgs/TFMessage): in the logs (no tf2_msgs wheel is on PyPI, so
#: not on DDS) and in the live view. Global, as tf2's ``/tf`` is.
TOPIC_TF = "/tf"

#: Topics that keep their absolute name in any namespace.
GLOBAL_TOPICS = frozenset({TOPIC_DIAGNOSTICS, TOPIC_TF})


def node_topic(topic: str) -> str:
    """The name a node gives ``topic`` of the contract: relative (it resolves in the node's
    namespace), except :data:`GLOBAL_TOPICS`."""
    return topic if topic in GLOBAL_TOPICS else topic.lstrip("/")


def namespaced(topic: str, namespace: str = "/") -> str:
    """The absolute name of contract ``topic`` in ``namespace`` (``/ehs1``): what a node in
    that namespace publishes on, and the channel name a log of that stack uses."""
    if topic in GLOBAL_TOPICS:
        return topic
    ns = "/" + namespace.strip("/")
    return (ns.rstrip("/") + "/" + topic.lstrip("/")) if ns != "/" else "/" + topic.lstrip("/")


def canonical(name: str) -> tuple[str, str]:
    """``(contract topic, namespace)`` of an absolute topic name: ``/ehs1/ehs/angle`` ->
    ``("/ehs/angle", "/ehs1")``; a name outside the contract comes back as it is, with ``/``."""
    for topic in TOPICS:
        if name == topic:
            return topic, "/"
        if topic not in GLOBAL_TOPICS and name.endswith(topic):
            namespace = name[: -len(topic)]
            if namespace.startswith("/"):
                return topic, namespace
    return name, "/"


def sim_time_args(mode: str, namespace: str = "/") -> tuple[str, ...]:
    """Node arguments (``--ros-args``) for the node's ROS time in clock mode ``mode``.

    Lockstep (``sim``): ``use_sim_time`` true, so rclpy's time source, and any ROS tool run the
    same way, follow the stack's ``/clock``. The stack's clock is the global ``/clock`` in the
    root namespace; in a namespace it is ``<ns>/clock`` (two lockstep stacks on one domain have
    two clocks, and may share the domain's ``/clock`` only if they share one clock), so the time
    source's ``/clock`` is remapped there. Wall clock: nothing (system time)."""
    if mode != "sim":
        return ()
    clock = namespaced(TOPIC_CLOCK, namespace)
    remap = () if clock == TOPIC_CLOCK else ("-r", f"{TOPIC_CLOCK}:={clock}")
    return ("-p", "use_sim_time:=true", *remap)


def lockstep_recording(mode: str) -> dict[str, dict[str, Any]]:
    """Per node (plant, controller, recorder), what a run in clock mode ``mode`` that records
    sets so that every tick reaches the log: in lockstep, the plant and the controller hold
    tick 0 until the recorders listen and run at most ``ros.recorder_window`` ticks ahead of
    them, over reliable streams (else a loaded machine drops messages the log then lacks).
    Wall clock: nothing (the loop does not wait for anyone)."""
    if mode != "sim":
        return {"plant": {}, "controller": {}, "recorder": {}}
    return {
        "plant": {"ros.wait_for_recorders": 1},
        "controller": {"ros.wait_for_recorders": 1},
        "recorder": {"reliable_streams": True},
    }


def namespace_of(value: str) -> str:
    """A namespace as given on a command line (``ehs1``, ``/ehs1/``) -> ``/ehs1`` (``/``: none);
    ``ConfigError`` unless it is a valid ROS name."""
    ns = "/" + value.strip().strip("/")
    parts = [p for p in ns.split("/") if p]
    for part in parts:
        if not (part[0].isalpha() or part[0] == "_") or not all(
            c.isalnum() or c == "_" for c in part
        ):
            raise ConfigError(
                f"namespace {value!r}: each part must start with a letter or '_' and hold only "
                "letters, digits and '_'"
            )
    return ns if parts else "/"


JOINT_NAME = "ehs_joint"
PUMP_NAME = "ehs_pump"

#: Per-tick controller read-out: tick time [s], the reference used, the measurement, the voltage
#: sent, then the law's estimates (``ehs_control.core.laws.ESTIMATE_NAMES``).
CONTROLLER_STATE_FIELDS = (
    "t",
    "yd",
    "yd_dot",
    "yd_ddot",
    "yd_dddot",
    "y_meas",
    "u",
    *ESTIMATE_NAMES,
)
#: Simulated truth at the sample time t [s] (``ehs_control.core.laws.TRUTH_NAMES``).
TRUTH_FIELDS = ("t", *TRUTH_NAMES)
#: Per-tick actuator-side read-out: tick time [s], the command in force as received [V] (NaN
#: before the first), the voltage applied [V], and the state code (DRIVER_STATES index).
DRIVER_STATE_FIELDS = ("t", "u_received", "u_applied", "state")
#: Actuator-side states: the pump moves only when ``armed``.
DRIVER_STATES = ("disarmed", "armed", "estop", "blocked", "fault")


#: Depth of the per-tick topics: in lockstep one message is in flight per topic; in wall-clock
#: mode readers keep only the newest sample.
STREAM_DEPTH = 10
#: Writer history of the per-tick topics in lockstep (:func:`stream_qos`): more ticks than the
#: largest ``plant.ros.recorder_window`` (1000) can hold in flight.
LOCKSTEP_DEPTH = 2000


def period_ns(period_s: float) -> int:
    """The control period as whole nanoseconds; rejects periods that are not (stamps are ns)."""
    ns = round(period_s * NS_PER_S)
    if ns <= 0 or abs(ns / NS_PER_S - period_s) > 1e-12 * max(period_s, 1e-9):
        raise ConfigError(f"period {period_s!r} s is not a whole number of nanoseconds")
    return ns


def stream_qos(lockstep: bool = False):  # noqa: ANN201 - rclpy types are imported lazily
    """QoS of the per-tick topics: best effort, volatile, keep last ``STREAM_DEPTH``.

    Sensor-data style, as a real driver streams at 10 kHz: a late sample is worth nothing, so it
    is never retransmitted. Every subscriber on the control path asks for this.

    ``lockstep=True``: the profile of the per-tick *writers* in lockstep (``ros.clock_mode =
    sim``) and of the recorder's readers there: reliable, keep last :data:`LOCKSTEP_DEPTH`.
    DDS matches a reliable writer with best-effort readers (the controller and the driver still
    get sensor-data delivery, nothing is repeated to them) and with reliable ones (the
    recorder: a sample the transport drops is sent again, and samples arrive in order). With
    the lockstep flow control keeping the plant at most ``plant.ros.recorder_window`` (<= 1000)
    ticks ahead of the recorder, no writer history overflows, so the log of a lockstep run
    holds every tick by construction.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=LOCKSTEP_DEPTH if lockstep else STREAM_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if lockstep else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def qos_for(kind: str, depth: int | None = None, lockstep: bool = False):  # noqa: ANN201
    """The QoS profile of a :data:`TOPICS` kind; ``depth`` overrides the history depth,
    ``lockstep`` selects the lockstep stream profile (see :func:`stream_qos`)."""
    from rclpy.qos import QoSProfile

    if kind == "stream":
        qos = stream_qos(lockstep)
    elif kind == "latched":
        qos = latched_qos()
    else:
        qos = QoSProfile(depth=10)
    if depth is not None:
        qos.depth = depth
    return qos


def latched_qos():  # noqa: ANN201
    """QoS of the reference topics: reliable, transient local (late joiners get the last one)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def estop_qos():  # noqa: ANN201
    """The e-stop's two readers: transient local (a latched e-stop from a transient-local
    publisher reaches a node that starts later) and volatile (``ros2 topic pub /ehs/estop
    std_msgs/msg/Bool "{data: true}"`` offers volatile durability, which a transient-local reader
    does not match: an operator's first e-stop must work with the tool's defaults). Both
    reliable; a transient-local publisher reaches both, which is harmless (idempotent)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    volatile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )
    return (latched_qos(), volatile)
