"""``ehs view``: a running stack, live in the Foxglove app.

A lean ROS node takes the contract's topics as serialized messages (nothing is decoded) and
serves them with foxglove-sdk's WebSocket server (Foxglove's own protocol, the app's "Foxglove
WebSocket" connection): each channel carries the raw CDR bytes with the ``ros2msg`` schema the
recorder writes into ``run.mcap``, so the app decodes them as it decodes a recording. The
per-tick topics are decimated to ``rate_hz`` per topic (a 10 kHz stream is more than a plot
needs and than a WebSocket should carry); the latched and low-rate topics pass unchanged.
One derived channel, ``/ehs/view/tracking`` (JSON), carries what no topic holds by itself: the
tracking error e1 = y_meas - y_d [deg] from the controller's read-out.

Loopback only by default (the server binds 127.0.0.1); ``config/foxglove_layout.json`` is a
layout for the app (angle vs reference, tracking error, voltage, estimates vs truth).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    TOPIC_CONTROLLER_STATE,
    TOPICS,
    namespaced,
    node_topic,
    qos_for,
)

__all__ = ["DEFAULT_PORT", "DEFAULT_RATE_HZ", "TRACKING_TOPIC", "serve"]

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
    from ehs_control.ros.wire import decode_float64_array
    from ehs_sim.tools.ops import LEAN_NODE

    if not rate_hz > 0:
        raise EhsError(f"--rate must be > 0, got {rate_hz}")
    server = foxglove.start_server(name="ehs view", host=host, port=port)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("ehs_view", namespace=namespace, context=context, **LEAN_NODE)
    loop = WaitLoop(node)
    loop.install_signal_handlers()
    sent: dict[str, int] = {}
    min_gap_ns = int(1e9 / rate_hz)
    tracking = foxglove.Channel(TRACKING_TOPIC, schema=_TRACKING_SCHEMA)
    i_yd, i_y, i_u = (CONTROLLER_STATE_FIELDS.index(f) for f in ("yd", "y_meas", "u"))

    def handler(topic: str, channel: Any, decimate: bool) -> Callable[[bytes], None]:
        last = [-(1 << 62)]

        def on_message(data: bytes) -> None:
            now = time.time_ns()
            if decimate and now - last[0] < min_gap_ns:
                return
            last[0] = now
            channel.log(data, log_time=now)
            sent[topic] = sent.get(topic, 0) + 1
            if topic == TOPIC_CONTROLLER_STATE:
                _, row = decode_float64_array(data)
                if row.size == len(CONTROLLER_STATE_FIELDS) and math.isfinite(row[i_y]):
                    tracking.log(
                        {
                            "t": float(row[0]),
                            "yd": float(row[i_yd]),
                            "y_meas": float(row[i_y]),
                            "e1_deg": math.degrees(float(row[i_y] - row[i_yd])),
                            "u": float(row[i_u]),
                        },
                        log_time=now,
                    )
                    sent[TRACKING_TOPIC] = sent.get(TRACKING_TOPIC, 0) + 1

        return on_message

    try:
        for topic, (type_name, kind) in TOPICS.items():
            schema = foxglove.Schema(
                name=type_name, encoding="ros2msg", data=message_definition(type_name).encode()
            )
            name = namespaced(topic, namespace)
            channel = foxglove.Channel(name, schema=schema, message_encoding="cdr")
            sub = node.create_subscription(
                message_class(type_name), node_topic(topic), lambda _: None, qos_for(kind),
                raw=True,
            )  # fmt: skip
            loop.add(sub, handler(name, channel, kind == "stream"))
        if ready is not None:
            ready(server.port)
        end = math.inf if duration is None else time.monotonic() + duration
        while not (loop.stop_requested or should_stop()) and time.monotonic() < end:
            loop.spin_once(0.05)
    finally:
        node.destroy_node()
        context.try_shutdown()
        server.stop()
    return dict(sent)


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
                "second": "RawMessages!diag",
                "splitPercentage": 75,
            },
        },
    }


def layout_text() -> str:
    return json.dumps(layout(), indent=2) + "\n"
