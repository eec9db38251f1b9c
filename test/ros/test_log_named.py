"""Named fields, ``/joint_states``, ``/tf`` and ``robot_description`` in every writer's
``run.mcap`` (issue 31): ``ehs simulate`` (the engine), ``ehs up`` (the recorder node) and
``ehs up --driver sim`` (the in-process executive's streamer), read by rosbags, by
mcap-ros2-support and by Foxglove's own npm readers (``@mcap/core`` + ``@foxglove/rosmsg2-
serialization``, as the Foxglove app opens a file). The references are independent of the
twins' encoder: the Float64MultiArray columns at the same stamps, the run's own arrays, and
rosbags' own ``tf2_msgs/TFMessage`` serializer."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.laws import ESTIMATE_NAMES
from ehs_control.core.params import load_config
from ehs_control.ros.contract import JOINT_NAME
from ehs_control.ros.named import NAMED_STREAMS
from ehs_control.ros.robot import (
    LINK_FRAME,
    PIVOT_HEIGHT,
    REFERENCE_FRAME,
    REFERENCE_JOINT,
    RobotModel,
    joint_state_every,
)

pytest.importorskip("rosbags")
EHS = Path(sys.prefix) / "bin" / "ehs"
READER = Path(__file__).with_name("mcap_npm_reader.js")
NPM_PACKAGES = (
    "@mcap/core@2.2.2",
    "@mcap/support@1.1.0",
    "@mcap/nodejs@1.0.2",
    "@foxglove/rosmsg@5.0.5",
    "@foxglove/rosmsg2-serialization@3.1.0",
)
TWINS = {s.topic: s for s in NAMED_STREAMS.values()}
DURATION = 0.3
N = int(round(DURATION / 1e-4)) + 1


def _rosbags(path: Path, namespace: str = "") -> dict[str, list[tuple[int, object, bytes]]]:
    """(log time, message, raw bytes) per topic (the namespace taken off), read with rosbags:
    the types come from the file's own schema records."""
    from rosbags.highlevel import AnyReader

    got: dict[str, list[tuple[int, object, bytes]]] = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t, raw in reader.messages():
            topic = conn.topic.removeprefix(namespace)
            got.setdefault(topic, []).append((t, reader.deserialize(raw, conn.msgtype), raw))
    got["types"] = types  # type: ignore[assignment]
    return got


def _stamp(msg: object) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec  # type: ignore[attr-defined]


def _check_twins(got: dict) -> None:
    """Each twin: one message per message of its Float64MultiArray source, at the same log
    times, its fields equal to the source's columns by name."""
    for source, twin in NAMED_STREAMS.items():
        if source not in got:
            continue
        src, tw = got[source], got[twin.topic]
        assert got["types"][next(t for t in got["types"] if t.endswith(twin.topic))] == (
            twin.type_name
        )
        assert [t for t, _, _ in tw] == [t for t, _, _ in src] and len(tw) > 10
        label = src[0][1].layout.dim[0].label.split(",")
        assert label == list(twin.fields)
        columns = np.array([m.data for _, m, _ in src])
        named = np.array([[getattr(m, f) for f in label] for _, m, _ in tw])
        assert np.array_equal(named, columns, equal_nan=True), source


def _check_joints(got: dict, cfg: dict) -> np.ndarray:
    """``/joint_states`` every ``joint_state_every`` ticks: positions the measured angle and
    the reference of the controller state at its stamp, velocities x2h and yd'; ``/tf`` at
    the same stamps rotates the link by those angles; the URDF is the controller's. Returns
    the joint states' stamps [ns]."""
    ctl = cfg["controller"]
    state = {round(m.t * 1e9): m for _, m, _ in got["/ehs/named/controller_state"]}
    joints = got["/joint_states"]
    stamps = np.array([_stamp(m) for _, m, _ in joints])
    every_ns = joint_state_every(float(ctl["period"])) * round(float(ctl["period"]) * 1e9)
    assert len(joints) >= 3 and np.all(stamps % every_ns == 0), stamps
    for (_, js, _), s in zip(joints, stamps, strict=True):
        row = state[int(s)]
        assert list(js.name) == [JOINT_NAME, REFERENCE_JOINT]
        assert list(js.position) == [row.y_meas, row.yd]
        assert list(js.velocity) == [row.x2h, row.yd_dot]
    tfs = got["/tf"]
    assert [[_stamp(t) for t in m.transforms] for _, m, _ in tfs] == [[s] * 3 for s in stamps]
    length = float(ctl["nominal.link_length"])
    for (_, tf, _), (_, js, _) in zip(tfs, joints, strict=True):
        by_child = {t.child_frame_id: t for t in tf.transforms}
        assert {t.header.frame_id for t in tf.transforms} == {"base_link"}
        for frame, angle in ((LINK_FRAME, js.position[0]), (REFERENCE_FRAME, js.position[1])):
            tr = by_child[frame].transform
            assert (tr.translation.x, tr.translation.y) == (0.0, 0.0)
            assert tr.translation.z == pytest.approx(PIVOT_HEIGHT * length, abs=1e-12)
            assert (tr.rotation.y, tr.rotation.z) == (0.0, 0.0)
            assert 2 * math.atan2(tr.rotation.x, tr.rotation.w) == pytest.approx(angle, abs=1e-12)
    urdf = RobotModel.from_controller(ctl).urdf(float(ctl["safety.max_rate"]))
    assert [m.data for _, m, _ in got["/robot_description"]] == [urdf]
    return stamps


def _check_tf_bytes(got: dict) -> None:
    """Our TFMessage bytes are what rosbags' own serializer (its tf2_msgs, not ours) gives."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for _, _, raw in got["/tf"]:
        msg = store.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage")
        assert bytes(store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")) == raw


@pytest.fixture(scope="module")
def engine_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, dict, Path]:
    from ehs_sim.core.engine import simulate
    from ehs_sim.log.run_log import write_run_log

    cfg = load_config([], [f"run.duration={DURATION}", "plant.noise.seed=3"])
    result = simulate(cfg)
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_run_log(result, path, chunk_size=64 * 1024)
    return result, cfg, path


def test_the_engine_log_names_the_fields_and_holds_the_robot(engine_log) -> None:
    result, cfg, path = engine_log
    got = _rosbags(path)
    _check_twins(got)
    ctl = got["/ehs/named/controller_state"]
    assert len(ctl) == N
    # against the run itself
    assert np.array_equal([m.y_meas for _, m, _ in ctl], result.y_meas)
    assert np.array_equal([m.u for _, m, _ in ctl], result.u)
    x2h = ESTIMATE_NAMES.index("x2h")
    assert np.array_equal([m.x2h for _, m, _ in ctl], result.est[:, x2h], equal_nan=True)
    assert np.array_equal([m.w for _, m, _ in got["/ehs/named/truth"]], result.x[:, 1])
    assert [t for t, _, _ in ctl] == [k * 100_000 for k in range(N)]
    stamps = _check_joints(got, cfg)
    k = stamps // 100_000
    assert np.array_equal([m.position[0] for _, m, _ in got["/joint_states"]], result.y_meas[k])
    _check_tf_bytes(got)


def test_mcap_ros2_support_decodes_the_twins_and_the_transforms(engine_log) -> None:
    from mcap_ros2.reader import read_ros2_messages

    result, _, path = engine_log
    topics = ["/ehs/named/controller_state", "/tf"]
    got: dict[str, list] = {t: [] for t in topics}
    for m in read_ros2_messages(str(path), topics=topics):
        got[m.channel.topic].append(m.ros_msg)
    assert [m.y_meas for m in got["/ehs/named/controller_state"]] == result.y_meas.tolist()
    assert got["/tf"][0].transforms[1].child_frame_id == LINK_FRAME


@pytest.fixture(scope="session")
def npm_reader(npm_modules) -> Path:  # noqa: ANN001
    """A folder with the npm packages' node_modules and ``READER`` (installed once)."""
    return npm_modules("foxglove-mcap-reader", "ehs-mcap-reader", NPM_PACKAGES, READER)


def _npm(where: Path, path: Path, topics: list[str]) -> dict:
    done = subprocess.run(["node", str(where / READER.name), str(path), ",".join(topics)],
                          cwd=where, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def _number(v: object) -> float:
    return math.nan if v == "NaN" else float(v)  # type: ignore[arg-type]


def _check_npm(where: Path, path: Path, namespace: str = "") -> None:
    """Foxglove's readers: the twins' named fields equal the arrays' columns at the same log
    times; /joint_states and /tf decode with the stamps and angles rosbags reads."""
    sources = ["/ehs/controller/state", "/ehs/driver/state"]
    topics = [*sources, *(NAMED_STREAMS[s].topic for s in sources), "/joint_states", "/tf"]
    got = _npm(where, path, [t if t == "/tf" else namespace + t for t in topics])
    got = {t.removeprefix(namespace): v for t, v in got.items()}
    for source in sources:
        twin = NAMED_STREAMS[source]
        assert got[twin.topic]["schemaName"] == twin.type_name
        assert got[twin.topic]["logTimes"] == got[source]["logTimes"]
        columns = np.array([[_number(v) for v in m["data"]] for m in got[source]["messages"]])
        named = [[_number(m[f]) for f in twin.fields] for m in got[twin.topic]["messages"]]
        assert np.array_equal(np.array(named), columns, equal_nan=True)
    state = {
        round(m["t"] * 1e9): m for m in got["/ehs/named/controller_state"]["messages"]
    }  # fmt: skip
    joints = got["/joint_states"]["messages"]
    assert got["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage" and joints
    for js, tf in zip(joints, got["/tf"]["messages"], strict=True):
        s = js["header"]["stamp"]["sec"] * 10**9 + js["header"]["stamp"]["nanosec"]
        assert js["position"] == [state[s]["y_meas"], state[s]["yd"]]
        link = next(t for t in tf["transforms"] if t["child_frame_id"] == LINK_FRAME)
        assert link["header"]["stamp"] == js["header"]["stamp"]
        q = link["transform"]["rotation"]
        assert 2 * math.atan2(q["x"], q["w"]) == pytest.approx(js["position"][0], abs=1e-12)


def test_foxglove_npm_readers_find_the_named_fields_and_the_robot(engine_log, npm_reader):
    _, _, path = engine_log
    _check_npm(npm_reader, path)


@pytest.mark.parametrize("driver", ["topic", "sim"])
def test_a_recorded_stack_log_names_the_fields_and_holds_the_robot(
    ros_env, tmp_path: Path, npm_reader: Path, driver: str
) -> None:
    """``ehs up`` in lockstep: the recorder node's log (``--driver topic``) and the in-process
    executive's streamer's (``--driver sim``), in a namespace (the twins and the joints move
    into it, ``/tf`` stays global)."""
    pytest.importorskip("rclpy")
    out = tmp_path / "up"
    done = subprocess.run([str(EHS), "up", "--driver", driver, "--mode", "sim", "--duration",
                           str(DURATION), "--namespace", "ehs_n", "--no-plots", "--quiet",
                           "--out", str(out)], env=ros_env,
                          capture_output=True, text=True, timeout=540)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    path = out / "run.mcap"
    got = _rosbags(path, "/ehs_n")
    assert all(t.startswith("/ehs_n/") or t in ("/tf", "/diagnostics") for t in got["types"])
    _check_twins(got)
    assert len(got["/ehs/named/controller_state"]) >= N
    from ehs_sim.log.reader import read_log
    from ehs_sim.log.run_log import config_from_log

    _check_joints(got, config_from_log(read_log(path)))
    _check_tf_bytes(got)
    _check_npm(npm_reader, path, "/ehs_n")
