"""``ehs view``: a stack served live to the Foxglove app over its WebSocket protocol (issue
14), checked with a WebSocket client that speaks the protocol and decodes what it receives
with rosbags (an independent CDR decoder)."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ehs_sim.stack.view import layout_text

ROOT = Path(__file__).resolve().parents[2]
EHS = Path(sys.prefix) / "bin" / "ehs"


def test_the_layout_file_is_the_generated_one() -> None:
    assert (ROOT / "config" / "foxglove_layout.json").read_text() == layout_text()
    layout = json.loads(layout_text())
    panels = set(layout["configById"])
    assert {"Plot!angle", "Plot!error", "Plot!voltage", "Plot!estimates", "3D!arm"} <= panels
    arm = layout["configById"]["3D!arm"]
    assert arm["followTf"] == "base_link"
    assert arm["layers"]["ehs-urdf"]["topic"] == "/robot_description"


async def _first_messages(port: int, topic: str, seconds: float) -> tuple[dict, list[bytes]]:
    """``topic``'s channel, and the messages the client got in the ``seconds`` after the first
    one (which may take up to 30 s: the bridge subscribes only now, and discovery is slow on a
    loaded machine)."""
    import websockets

    uri = f"ws://127.0.0.1:{port}"
    async with websockets.connect(
        uri, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None
    ) as ws:
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 30
        while topic not in channels:
            assert time.monotonic() < deadline, f"{topic} never advertised: {sorted(channels)}"
            frame = await asyncio.wait_for(ws.recv(), timeout=30)
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
        channel = channels[topic]
        subscription = {"id": 7, "channelId": channel["id"]}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
        payloads: list[bytes] = []
        end = time.monotonic() + 30  # until the first message, then ``seconds`` after it
        while time.monotonic() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(end - time.monotonic(), 0.01))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, bytes) and frame[0] == 0x01:  # message data
                (sub_id,) = struct.unpack_from("<I", frame, 1)
                assert sub_id == 7
                if not payloads:
                    end = time.monotonic() + seconds
                payloads.append(frame[1 + 4 + 8 :])
        return channel, payloads


def test_a_live_stack_reaches_a_foxglove_client(ros_env, tmp_path: Path, reap, ehs_view) -> None:
    pytest.importorskip("rclpy")
    pytest.importorskip("foxglove")
    pytest.importorskip("websockets")
    from rosbags.typesys import Stores, get_typestore

    deserialize_cdr = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr

    log = tmp_path / "run"
    done = subprocess.run([str(EHS), "simulate", "--duration", "1", "--no-plots", "--quiet",
                           "--out", str(log)], env=ros_env, capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    port = ehs_view(60)
    replay = subprocess.Popen([str(EHS), "replay", str(log / "run.mcap"), "--loop", "--quiet"],
                              env=ros_env)  # fmt: skip
    reap(replay)
    channel, payloads = asyncio.run(_first_messages(port, "/ehs/angle", 3.0))
    assert channel["encoding"] == "cdr" and channel["schemaName"] == "sensor_msgs/msg/JointState"
    assert channel["schemaEncoding"] == "ros2msg" and "MSG: std_msgs/Header" in channel["schema"]
    assert payloads, "no message reached the client"
    msg = deserialize_cdr(payloads[-1], "sensor_msgs/msg/JointState")
    assert list(msg.name) == ["ehs_joint"] and abs(msg.position[0]) < 1.2
    # decimated: 10 kHz in, at most about --rate out (3 s, 20 Hz)
    assert len(payloads) <= 3 * 20 + 10, len(payloads)
    _, tracking = asyncio.run(_first_messages(port, "/ehs/view/tracking", 1.5))
    assert tracking and "e1_deg" in json.loads(tracking[-1])
