"""``ehs view``: a running stack, live in the Foxglove app.

A lean ROS node takes the contract's topics as serialized messages (nothing is decoded) and
serves them with foxglove-sdk's WebSocket server (Foxglove's own protocol, the app's "Foxglove
WebSocket" connection): each channel carries the raw CDR bytes with the ``ros2msg`` schema the
recorder writes into ``run.mcap``, so the app decodes them as it decodes a recording. The
per-tick topics are decimated to ``rate_hz`` per topic (a 10 kHz stream is more than a plot
needs and than a WebSocket should carry); the latched and low-rate topics pass unchanged.
Derived channels (JSON): ``/ehs/view/tracking``, the tracking error e1 = y_meas - y_d [deg]
from the controller's read-out; ``/ehs/view/controller_state``, ``driver_state`` and ``truth``,
the per-tick streams with one named field per column (:data:`NAMED_STREAMS`); ``/tf``, the
joints' ``foxglove.FrameTransforms`` from ``/joint_states`` and the URDF on
``robot_description`` (docs/robot-model.md). Latched channels are sent again to each new
subscriber. Clients of every subprotocol of the protocol connect (:mod:`.view_shim`).

Loopback only by default (the server binds 127.0.0.1); ``config/foxglove_layout.json`` is a
layout for the app (angle vs reference, tracking error, voltage, estimates vs truth).
"""

from __future__ import annotations

import json
import math
import queue
import time
from collections.abc import Callable
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    DRIVER_STATE_FIELDS,
    ROBOT_TOPICS,
    TOPIC_CONTROLLER_STATE,
    TOPIC_DRIVER_STATE,
    TOPIC_JOINT_STATES,
    TOPIC_ROBOT_DESCRIPTION,
    TOPIC_TRUTH,
    TOPICS,
    TRUTH_FIELDS,
    namespaced,
    node_topic,
    qos_for,
)
from ehs_control.ros.wire import decode_string

__all__ = [
    "DEFAULT_PORT",
    "DEFAULT_RATE_HZ",
    "NAMED_STREAMS",
    "TF_TOPIC",
    "TRACKING_TOPIC",
    "frame_transforms",
    "serve",
]

DEFAULT_PORT = 8765
#: Per-tick topics reach the app at most this often per topic [Hz].
DEFAULT_RATE_HZ = 50.0
TRACKING_TOPIC = "/ehs/view/tracking"
_TRACKING_SCHEMA = {
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "tick time [s]"},
        "yd": {"type": "number", "description": "reference [rad]"},
        "y_meas": {"type": "number", "description": "measured angle [rad]"},
        "e1_deg": {"type": "number", "description": "tracking error y_meas - yd [deg]"},
        "u": {"type": "number", "description": "voltage sent [V]"},
    },
}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_FRAME_TRANSFORMS_SCHEMA = {
    "title": "foxglove.FrameTransforms",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": {
                        "type": "object",
                        "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                    },
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": _VEC,
                    "rotation": {
                        "type": "object",
                        "properties": {k: {"type": "number"} for k in "xyzw"},
                    },
                },
            },
        }
    },
}

#: the per-tick Float64MultiArray streams served again as JSON with one named field per column
NAMED_STREAMS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    TOPIC_CONTROLLER_STATE: (
        "/ehs/view/controller_state",
        "ehs.ControllerState",
        CONTROLLER_STATE_FIELDS,
    ),
    TOPIC_DRIVER_STATE: ("/ehs/view/driver_state", "ehs.DriverState", DRIVER_STATE_FIELDS),
    TOPIC_TRUTH: ("/ehs/view/truth", "ehs.SimTruth", TRUTH_FIELDS),
}
#: the joints' transforms (foxglove.FrameTransforms, JSON), from /joint_states and the URDF
TF_TOPIC = "/tf"


def _named_schema(foxglove: Any, name: str, fields: tuple[str, ...]) -> Any:
    """A JSON schema with one number (or null: not finite) per column of a stream."""
    props = {f: {"type": ["number", "null"]} for f in fields}
    text = json.dumps({"title": name, "type": "object", "properties": props})
    return foxglove.Schema(name=name, encoding="jsonschema", data=text.encode())


def _named_row(fields: tuple[str, ...], row: Any) -> dict[str, float | None]:
    """A row as ``{field: value}``; a non-finite value is ``null`` (JSON has no NaN)."""
    values = row.tolist()
    return {f: (v if math.isfinite(v) else None) for f, v in zip(fields, values, strict=True)}


def frame_transforms(joints: list[Any], positions: dict[str, float], stamp_ns: int) -> dict:
    """``foxglove.FrameTransforms`` (JSON) of every URDF joint: a fixed joint at its origin, a
    revolute one rotated by its position in ``positions`` [rad] (joints without one: left out)."""
    from ehs_control.ros.robot import rotation

    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    out = []
    for j in joints:
        if j.kind != "fixed" and j.name not in positions:
            continue
        qx, qy, qz, qw = rotation(j.axis, positions.get(j.name, 0.0))
        out.append(
            {
                "timestamp": {"sec": sec, "nsec": nsec},
                "parent_frame_id": j.parent,
                "child_frame_id": j.child,
                "translation": dict(zip("xyz", j.xyz, strict=True)),
                "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
            }
        )
    return {"transforms": out}


class _Latch:
    """Latched channels for late joiners: the newest message of each, sent again when a client
    subscribes (foxglove-sdk's ``ServerListener.on_subscribe``, called on the server's thread;
    the view's loop sends it, to every subscriber of that channel: harmless for a latched
    topic, whose every message is the state in force)."""

    def __init__(self) -> None:
        self.newest: dict[int, tuple[Any, bytes]] = {}
        self.asked: queue.SimpleQueue[int] = queue.SimpleQueue()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.asked.put(channel.id)

    def keep(self, channel: Any, data: bytes) -> None:
        self.newest[channel.id()] = (channel, data)

    def resend(self) -> int:
        """Send the newest message again on each channel a client subscribed to since the last
        call; returns how many were sent."""
        n = 0
        while not self.asked.empty():
            kept = self.newest.get(self.asked.get_nowait())
            if kept is not None:
                kept[0].log(kept[1], log_time=time.time_ns())
                n += 1
        return n


class _View:
    """The view's channels and what each incoming message does (decimate, derive, latch)."""

    def __init__(self, foxglove: Any, rate_hz: float) -> None:
        self.fg = foxglove
        self.sent: dict[str, int] = {}
        self.min_gap_ns = int(1e9 / rate_hz)
        self.latch = _Latch()
        self.tracking = foxglove.Channel(TRACKING_TOPIC, schema=_TRACKING_SCHEMA)
        self.named = {
            t: (name, fields, foxglove.Channel(
                name, schema=_named_schema(foxglove, kind, fields), message_encoding="json"
            ))
            for t, (name, kind, fields) in NAMED_STREAMS.items()
        }  # fmt: skip
        tf_schema = foxglove.Schema(
            name="foxglove.FrameTransforms", encoding="jsonschema",
            data=json.dumps(_FRAME_TRANSFORMS_SCHEMA).encode(),
        )  # fmt: skip
        self.tf = foxglove.Channel(TF_TOPIC, schema=tf_schema, message_encoding="json")
        self.joints: list[Any] = []

    def count(self, name: str) -> None:
        self.sent[name] = self.sent.get(name, 0) + 1

    def handler(self, topic: str, channel: Any, kind: str) -> Callable[[bytes], None]:
        last = [-(1 << 62)]

        def on_message(data: bytes) -> None:
            now = time.time_ns()
            if kind == "stream" and now - last[0] < self.min_gap_ns:
                return
            last[0] = now
            channel.log(data, log_time=now)
            self.count(channel.topic())
            if kind == "latched":
                self.latch.keep(channel, data)
            self.derive(topic, data, now)

        return on_message

    def derive(self, topic: str, data: bytes, now: int) -> None:
        """The derived channels of a message of contract ``topic``."""
        from ehs_control.ros.robot import urdf_joints
        from ehs_control.ros.wire import WireError, decode_float64_array, decode_joint_state

        try:
            if topic in self.named:
                name, fields, channel = self.named[topic]
                _, row = decode_float64_array(data)
                if row.size == len(fields):
                    channel.log(_named_row(fields, row), log_time=now)
                    self.count(name)
                if topic == TOPIC_CONTROLLER_STATE:
                    self.log_tracking(row, now)
            elif topic == TOPIC_ROBOT_DESCRIPTION:
                self.joints = urdf_joints(decode_string(data))
            elif topic == TOPIC_JOINT_STATES and self.joints:
                js = decode_joint_state(data)
                at = dict(zip(js.names, js.position, strict=False))
                msg = frame_transforms(self.joints, at, js.stamp_ns)
                self.tf.log(msg, log_time=now)
                self.count(TF_TOPIC)
        except (WireError, ValueError, AttributeError, SyntaxError):
            pass  # a malformed message from someone else: the view shows what it can

    def log_tracking(self, row: Any, now: int) -> None:
        i_yd, i_y, i_u = (CONTROLLER_STATE_FIELDS.index(f) for f in ("yd", "y_meas", "u"))
        if row.size == len(CONTROLLER_STATE_FIELDS) and math.isfinite(row[i_y]):
            self.tracking.log(
                {
                    "t": float(row[0]),
                    "yd": float(row[i_yd]),
                    "y_meas": float(row[i_y]),
                    "e1_deg": math.degrees(float(row[i_y] - row[i_yd])),
                    "u": float(row[i_u]),
                },
                log_time=now,
            )
            self.count(TRACKING_TOPIC)


def serve(
    namespace: str = "/",
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    rate_hz: float = DEFAULT_RATE_HZ,
    should_stop: Callable[[], bool] = lambda: False,
    duration: float | None = None,
    ready: Callable[[int], None] | None = None,
) -> dict[str, int]:
    """Serve the stack in ``namespace`` until ``should_stop()`` (or ``duration`` s); returns
    the messages sent per channel. ``ready(port)`` is called once the server listens."""
    try:
        import foxglove
    except ImportError as err:
        raise EhsError("ehs view needs foxglove-sdk (pip install foxglove-sdk)") from err
    import rclpy

    from ehs_control.ros.bag import message_definition
    from ehs_control.ros.loop import WaitLoop
    from ehs_control.ros.messages import message_class
    from ehs_control.ros.tool_node import LEAN_NODE
    from ehs_sim.stack.view_shim import SubprotocolShim

    if not rate_hz > 0:
        raise EhsError(f"--rate must be > 0, got {rate_hz}")
    view = _View(foxglove, rate_hz)
    # the SDK's server on an ephemeral loopback port, behind the shim on the public one
    server = foxglove.start_server(
        name="ehs view", host="127.0.0.1", port=0, server_listener=view.latch
    )
    try:
        shim = SubprotocolShim(host, port, server.port)
    except EhsError:
        server.stop()
        raise
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("ehs_view", namespace=namespace, context=context, **LEAN_NODE)
    loop = WaitLoop(node)
    loop.install_signal_handlers()
    try:
        for topic, (type_name, kind) in {**TOPICS, **ROBOT_TOPICS}.items():
            schema = foxglove.Schema(
                name=type_name, encoding="ros2msg", data=message_definition(type_name).encode()
            )
            name = namespaced(topic, namespace)
            channel = foxglove.Channel(name, schema=schema, message_encoding="cdr")
            sub = node.create_subscription(
                message_class(type_name), node_topic(topic), lambda _: None, qos_for(kind),
                raw=True,
            )  # fmt: skip
            loop.add(sub, view.handler(topic, channel, kind))
        if ready is not None:
            ready(shim.port)
        end = math.inf if duration is None else time.monotonic() + duration
        while not (loop.stop_requested or should_stop()) and time.monotonic() < end:
            loop.spin_once(0.05)
            view.latch.resend()
    finally:
        node.destroy_node()
        context.try_shutdown()
        shim.stop()
        server.stop()
    return dict(view.sent)


def layout() -> dict[str, Any]:
    """The Foxglove layout of ``config/foxglove_layout.json`` (generated from here)."""

    def plot(title: str, paths: list[tuple[str, str]]) -> dict[str, Any]:
        return {
            "title": title,
            "paths": [
                {"value": v, "label": label, "enabled": True, "timestampMethod": "receiveTime"}
                for v, label in paths
            ],
            "showLegend": True,
            "legendDisplay": "floating",
            "xAxisVal": "timestamp",
            "isSynced": True,
        }

    est = {f: CONTROLLER_STATE_FIELDS.index(f) for f in ("x3h", "xe1h", "f2h")}
    return {
        "configById": {
            "Plot!angle": plot(
                "angle vs reference [rad]",
                [
                    ("/ehs/angle.position[0]", "y measured"),
                    (f"/ehs/controller/state.data[{CONTROLLER_STATE_FIELDS.index('yd')}]", "y_d"),
                    ("/ehs/sim/truth.data[1]", "phi (truth)"),
                ],
            ),
            "Plot!error": plot(
                "tracking error [deg]", [(f"{TRACKING_TOPIC}.e1_deg", "e1 = y - y_d")]
            ),
            "Plot!voltage": plot(
                "pump voltage [V]",
                [
                    ("/ehs/pump_voltage.effort[0]", "u sent"),
                    ("/ehs/driver/state.data[2]", "u applied"),
                ],
            ),
            "Plot!estimates": plot(
                "estimates vs truth",
                [
                    (f"/ehs/controller/state.data[{est['x3h']}]", "x3h"),
                    (f"/ehs/controller/state.data[{est['xe1h']}]", "xe1h"),
                    (f"/ehs/controller/state.data[{est['f2h']}]", "f2h"),
                    ("/ehs/sim/truth.data[6]", "load torque (truth)"),
                ],
            ),
            "RawMessages!diag": {"topicPath": "/diagnostics", "expansion": "none"},
            "3D!arm": _arm_panel(),
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": {
                "direction": "column",
                "first": "Plot!angle",
                "second": "Plot!error",
                "splitPercentage": 50,
            },
            "second": {
                "direction": "column",
                "first": {
                    "direction": "column",
                    "first": "Plot!voltage",
                    "second": "Plot!estimates",
                },  # fmt: skip
                "second": {
                    "direction": "row",
                    "first": "3D!arm",
                    "second": "RawMessages!diag",
                    "splitPercentage": 60,
                },
                "splitPercentage": 60,
            },
        },
    }


def _arm_panel() -> dict[str, Any]:
    """The 3D panel: the URDF of ``/robot_description`` (the arm and, translucent, the
    reference's ghost) posed by the view's ``/tf``, seen from +x (REP 103: forward)."""
    from ehs_control.ros.robot import BASE_FRAME

    urdf_layer = {
        "visible": True,
        "frameLocked": True,
        "label": "EHS actuator (robot_description)",
        "instanceId": "ehs-urdf",
        "layerId": "foxglove.Urdf",
        "sourceType": "topic",
        "topic": TOPIC_ROBOT_DESCRIPTION,
        "framePrefix": "",
        "displayMode": "visual",
        "fallbackColor": "#ffffff",
        "order": 1,
    }
    return {
        "followTf": BASE_FRAME,
        "followMode": "follow-pose",
        "scene": {"enableStats": False, "transforms": {"showLabel": True, "axisScale": 0.5}},
        "transforms": {},
        "topics": {TOPIC_ROBOT_DESCRIPTION: {"visible": True}, TF_TOPIC: {"visible": True}},
        "layers": {
            "ehs-grid": {
                "visible": True,
                "layerId": "foxglove.Grid",
                "instanceId": "ehs-grid",
                "frameId": BASE_FRAME,
                "size": 2,
                "divisions": 20,
                "order": 0,
            },
            "ehs-urdf": urdf_layer,
        },  # fmt: skip
        "cameraState": {
            "perspective": True,
            "distance": 2.5,
            "phi": 80,
            "thetaOffset": 90,
            "targetOffset": [0, 0, 0.4],
            "target": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.01,
            "far": 100,
        },
        "publish": {"type": "point"},
        "imageMode": {},
    }


def layout_text() -> str:
    return json.dumps(layout(), indent=2) + "\n"
