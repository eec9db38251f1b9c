"""``ehs view`` for every client of the Foxglove WebSocket protocol, and the stack seen as a
robot through it (issue 31): a headless client built on Foxglove's own npm libraries
(``FoxgloveClient`` of ``@foxglove/ws-protocol`` 0.8.0, offering only the published
subprotocol ``foxglove.websocket.v1``, as Lichtblick does; CDR decoded by
``@foxglove/rosmsg2-serialization`` from the advertised schema) connects, subscribes and decodes.
Skips where node/npm are missing or npm cannot install the client."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_control.core.params import defaults
from ehs_control.ros.contract import CONTROLLER_STATE_FIELDS, JOINT_NAME
from ehs_control.ros.robot import LINK_FRAME, PIVOT_HEIGHT, REFERENCE_JOINT
from ehs_sim.core.verdict import EXIT_INVALID_RUN

EHS = Path(sys.prefix) / "bin" / "ehs"
CLIENT = Path(__file__).with_name("foxglove_ws_client.js")
#: exact versions: the newest ws-protocol on npm (its client offers only foxglove.websocket.v1)
NPM_PACKAGES = (
    "@foxglove/ws-protocol@0.8.0",
    "ws@8.18.3",
    "@foxglove/rosmsg@5.0.5",
    "@foxglove/rosmsg2-serialization@3.1.0",
)
LATCHED = ("/ehs/sim/config", "/ehs/controller/config", "/ehs/reference/preview")


@pytest.fixture(scope="session")
def npm_client(npm_modules) -> Path:  # noqa: ANN001
    """A folder with the npm packages' node_modules and ``CLIENT`` (installed once)."""
    return npm_modules("foxglove-ws-client", "ehs-view-client", NPM_PACKAGES, CLIENT)


def _client(where: Path, port: int, topics: list[str], seconds: float) -> dict:
    """Run the npm client until each topic brought a message (or ``seconds``)."""
    done = subprocess.run(
        ["node", str(where / CLIENT.name), f"ws://127.0.0.1:{port}", str(seconds),
         ",".join(topics)],
        cwd=where, capture_output=True, text=True, timeout=seconds + 60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_v1_client_that_connects_after_start_up_gets_the_one_off_channels(
    ros_env, tmp_path: Path, reap, npm_client: Path, ehs_view
) -> None:
    """The run is over (its one-off messages were published once, before any client came):
    two clients in turn, each offering only foxglove.websocket.v1, both get them."""
    pytest.importorskip("rclpy")
    pytest.importorskip("foxglove")
    log = tmp_path / "run"
    done = subprocess.run([str(EHS), "simulate", "--duration", "0.2", "--no-plots", "--quiet",
                           "--out", str(log)], env=ros_env, capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    port = ehs_view(300)
    replayed = subprocess.run([str(EHS), "replay", str(log / "run.mcap"), "--quiet"],
                              env=ros_env, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert replayed.returncode == 0, replayed.stderr
    for _ in range(2):
        got = _client(npm_client, port, list(LATCHED), 20)
        assert got["subprotocol"] == "foxglove.websocket.v1" and not got["errors"], got
        channels = got["channels"]
        assert {t: channels.get(t, {}).get("count", 0) >= 1 for t in LATCHED} == dict.fromkeys(
            LATCHED, True
        ), channels
        assert channels["/ehs/sim/config"]["last"]["data"].startswith("plant:")
        assert channels["/ehs/controller/config"]["last"]["data"].startswith("controller:")
        preview = channels["/ehs/reference/preview"]["last"]
        assert preview["joint_names"] == [JOINT_NAME] and len(preview["points"]) > 10


def _check_robot(got: dict, urdf_dir: Path) -> None:
    """/joint_states, /tf, robot_description and the named controller state as decoded."""
    yourdfpy = pytest.importorskip("yourdfpy")
    cfg = defaults()["controller"]
    limit, length = cfg["safety.angle_limit"], cfg["nominal.link_length"]
    assert got["subprotocol"] == "foxglove.websocket.v1" and not got["errors"], got
    ch = got["channels"]
    js = ch["/joint_states"]["last"]
    assert ch["/joint_states"]["schemaName"] == "sensor_msgs/msg/JointState"
    assert js["name"] == [JOINT_NAME, REFERENCE_JOINT]
    assert all(math.isfinite(p) and abs(p) <= limit for p in js["position"]), js
    assert len(js["velocity"]) == 2  # ofnbsmc's observer gives x2h
    assert js["header"]["stamp"]["sec"] * 10**9 + js["header"]["stamp"]["nanosec"] > 0
    path = urdf_dir / "robot.urdf"
    path.write_text(ch["/robot_description"]["last"]["data"])
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    joint = robot.joint_map[JOINT_NAME]
    assert (joint.limit.lower, joint.limit.upper) == (-limit, limit)
    tf = {t["child_frame_id"]: t for t in ch["/tf"]["last"]["transforms"]}
    assert ch["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage"
    arm = tf[LINK_FRAME]
    assert arm["header"]["frame_id"] == "base_link"
    move = arm["transform"]
    assert move["translation"] == {"x": 0, "y": 0, "z": pytest.approx(PIVOT_HEIGHT * length)}
    angle = 2 * math.atan2(move["rotation"]["x"], move["rotation"]["w"])
    assert abs(angle) <= limit
    state = ch["/ehs/named/controller_state"]["last"]
    assert ch["/ehs/named/controller_state"]["schemaName"] == "ehs_msgs/msg/ControllerState"
    assert list(state) == list(CONTROLLER_STATE_FIELDS)
    assert abs(state["y_meas"]) <= limit and state["t"] > 0


@pytest.mark.parametrize(
    ("driver", "run"),
    [("topic", ["--duration", "0.5"]), ("sim", ["--mode", "wall", "--duration", "3"])],
)
def test_the_robot_reaches_a_v1_client_through_ehs_view(
    ros_env, tmp_path: Path, reap, npm_client: Path, ehs_view, driver: str, run: list[str]
) -> None:
    """A lockstep run of the topic controller (``--driver topic``), a wall-clock run of the
    in-process executive (``--driver sim``; a lockstep one is over before DDS discovery):
    the client decodes the joints, their transforms and the URDF."""
    pytest.importorskip("rclpy")
    pytest.importorskip("foxglove")
    port = ehs_view(300)
    client = subprocess.Popen(
        ["node", str(npm_client / CLIENT.name), f"ws://127.0.0.1:{port}", "150",
         "/joint_states=3,/tf=3,/robot_description,/ehs/named/controller_state=3"],
        cwd=npm_client, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    reap(client)
    up = subprocess.run([str(EHS), "up", "--driver", driver, *run, "--no-record",
                         "--no-plots", "--quiet", "--out",
                         str(tmp_path / "up")], env=ros_env, capture_output=True, text=True,
                        timeout=540)  # fmt: skip
    # a wall-clock run on a loaded machine may miss periods (an invalid verdict: its exit
    # code); what is checked here is what reached the client, not the run's quality
    assert up.returncode in (0, EXIT_INVALID_RUN), up.stderr[-2000:]
    out, err = client.communicate(timeout=200)
    assert client.returncode == 0, err
    _check_robot(json.loads(out.strip().splitlines()[-1]), tmp_path)


def test_the_shim_translates_only_a_legacy_only_handshake() -> None:
    from ehs_sim.stack.view_shim import translate_request, translate_response

    def head(protocols: str) -> bytes:
        return (f"GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Key: k\r\n"
                f"Sec-WebSocket-Protocol: {protocols}\r\n\r\n").encode()  # fmt: skip

    legacy, translated = translate_request(head("foxglove.websocket.v1"))
    assert translated and b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n" in legacy
    assert legacy.endswith(b"\r\n\r\n") and b"foxglove.websocket.v1" not in legacy
    both = head("foxglove.sdk.v1, foxglove.websocket.v1")
    assert translate_request(both) == (both, False)  # the SDK's server chooses
    other = head("chat")
    assert translate_request(other) == (other, False)  # refused by the server, as before
    answer = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
    assert b"Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n" in translate_response(answer)
