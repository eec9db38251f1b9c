"""MCAP files in rosbag2's layout, read back by two independent readers (rosbags, mcap_ros2)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("mcap")
from ehs_control.ros import wire  # noqa: E402
from ehs_control.ros.bag import BagWriter, QosYaml, message_definition  # noqa: E402
from ehs_control.ros.contract import CONTROLLER_STATE_FIELDS  # noqa: E402


def test_definitions_carry_every_dependency_once() -> None:
    text = message_definition("sensor_msgs/msg/JointState")
    assert text.count("MSG: std_msgs/Header") == 1
    assert text.count("MSG: builtin_interfaces/Time") == 1
    assert text.startswith("# This is a message that holds data to describe the state")
    text = message_definition("std_msgs/msg/Float64MultiArray")
    assert "MSG: std_msgs/MultiArrayLayout" in text and "MSG: std_msgs/MultiArrayDimension" in text


def _write(path: Path, n: int) -> None:
    angle = wire.JointValueCodec("ehs_joint", "position")
    state = wire.Float64ArrayEncoder(CONTROLLER_STATE_FIELDS)
    with BagWriter(path, chunk_size=4096) as w:
        w.add_topic("/ehs/angle", "sensor_msgs/msg/JointState", QosYaml())
        w.add_topic("/ehs/controller/state", "std_msgs/msg/Float64MultiArray", QosYaml())
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock", QosYaml("reliable"))
        for k in range(n):
            t = k * 100_000
            w.write("/ehs/angle", t, angle.encode(t, k * 1e-3))
            w.write("/ehs/controller/state", t, state.encode([k] * len(CONTROLLER_STATE_FIELDS)))
            if k % 10 == 0:
                w.write("/clock", t, wire.encode_clock(t))


def test_rosbags_reads_counts_and_values(tmp_path: Path) -> None:
    rosbags = pytest.importorskip("rosbags.highlevel")
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path / "run.mcap"
    _write(path, 2000)
    store = get_typestore(Stores.ROS2_JAZZY)
    with rosbags.AnyReader([path], default_typestore=store) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {"/ehs/angle": 2000, "/ehs/controller/state": 2000, "/clock": 200}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        # rosbags parses rosbag2's offered_qos_profiles YAML itself
        assert qos["/ehs/angle"][0].reliability.name == "BEST_EFFORT"
        assert qos["/clock"][0].reliability.name == "RELIABLE"
        assert qos["/clock"][0].depth == 10
        angles = [
            (t, reader.deserialize(raw, c.msgtype))
            for c, t, raw in reader.messages()
            if c.topic == "/ehs/angle"
        ]
    assert [t for t, _ in angles] == [k * 100_000 for k in range(2000)]
    assert [m.position[0] for _, m in angles] == [k * 1e-3 for k in range(2000)]
    assert angles[7][1].header.stamp.nanosec == 700_000


def test_mcap_ros2_decodes_and_finds_the_rosbag2_record(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.reader import read_ros2_messages

    path = tmp_path / "run.mcap"
    _write(path, 500)
    states = [m.ros_msg for m in read_ros2_messages(str(path), topics=["/ehs/controller/state"])]
    assert len(states) == 500
    assert states[-1].layout.dim[0].label == ",".join(CONTROLLER_STATE_FIELDS)
    assert list(states[3].data) == [3.0] * len(CONTROLLER_STATE_FIELDS)
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        summary = reader.get_summary()
    assert "message_count: 1050" in meta["rosbag2"]["serialized_metadata"]
    assert summary.statistics.message_count == 1050
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_a_second_checker_finds_no_error(tmp_path: Path) -> None:
    """pymcap-cli's doctor (an MCAP implementation of its own) passes the files: it flagged
    SUMMARY_OFFSET_WITHOUT_GROUP on every file while the writer kept an empty attachment
    index group in the summary offsets."""
    import shutil
    import subprocess
    import sys

    doctor = shutil.which("pymcap-cli", path=str(Path(sys.prefix) / "bin"))
    if doctor is None:
        pytest.skip("pymcap-cli is not installed (the test extra installs it)")
    from ehs_control.core.params import load_config
    from ehs_sim.core.engine import simulate
    from ehs_sim.log.run_log import write_run_log

    path = tmp_path / "run.mcap"
    write_run_log(simulate(load_config([], ["run.duration=0.05"])), path)
    cmd = [doctor, "doctor", str(path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "0 errors" in done.stdout or "passed" in done.stdout, done.stdout[-2000:]


def test_tick_messages_in_bulk_equal_one_write_per_message(tmp_path: Path) -> None:
    """The per-tick messages encoded and written as columns (TickMessages) give the same file,
    byte for byte, as encoding each message alone and writing it with BagWriter.write in the
    order a tick publishes (clock, truth, angle, command, driver state, controller state, then
    the named-field twins of truth, driver and controller state), including ticks without a
    sample and ticks the controller missed."""
    import numpy as np

    from ehs_control.ros.contract import (
        DRIVER_STATE_FIELDS,
        JOINT_NAME,
        PUMP_NAME,
        TRUTH_FIELDS,
    )  # fmt: skip
    from ehs_control.ros.named import NAMED_STREAMS
    from ehs_control.ros.tick_log import TickMessages, add_log_topics

    rng = np.random.default_rng(5)
    n = 3000
    stamps = (np.arange(n, dtype=np.int64) * 100_000 + 1_999_950_000).tolist()  # crosses 2 s
    y, u = rng.normal(size=n), rng.normal(size=n) * 100
    driver = rng.normal(size=(n, len(DRIVER_STATE_FIELDS) - 1))
    ctrl = rng.normal(size=(n, len(CONTROLLER_STATE_FIELDS) - 1))
    truth = rng.normal(size=(n, len(TRUTH_FIELDS) - 1))
    sampled, ran = rng.random(n) > 0.1, rng.random(n) > 0.2

    def writer(path: Path) -> BagWriter:
        w = BagWriter(path, chunk_size=20_000)
        add_log_topics(w)
        return w

    a = tmp_path / "a" / "run.mcap"
    with writer(a) as w:
        ticks = TickMessages(w, clock_every=7, frame_id="tok")
        for k0 in (0, 1100, 2500):  # batches, as the engine's
            k1 = {0: 1100, 1100: 2500, 2500: n}[k0]
            sl = slice(k0, k1)
            ticks.write(stamps[sl], y[sl], u[sl], driver[sl], ctrl[sl], truth[sl], k0=k0,
                        sampled=sampled[sl], ran=ran[sl])  # fmt: skip
    b = tmp_path / "b" / "run.mcap"
    enc = {f: wire.Float64ArrayEncoder(f) for f in
           (TRUTH_FIELDS, DRIVER_STATE_FIELDS, CONTROLLER_STATE_FIELDS)}  # fmt: skip
    angle = wire.JointValueCodec(JOINT_NAME, "position", "tok")
    command = wire.JointValueCodec(PUMP_NAME, "effort")
    with writer(b) as w:
        for k, s in enumerate(stamps):
            t = s / 1e9
            if k % 7 == 0:
                w.write("/clock", s, wire.encode_clock(s))
            w.write("/ehs/sim/truth", s, enc[TRUTH_FIELDS].encode([t, *truth[k]]))
            if sampled[k] and ran[k]:
                w.write("/ehs/angle", s, angle.encode(s, float(y[k])))
            if ran[k]:
                w.write("/ehs/pump_voltage", s, command.encode(s, float(u[k])))
            w.write("/ehs/driver/state", s, enc[DRIVER_STATE_FIELDS].encode([t, *driver[k]]))
            if ran[k]:
                w.write("/ehs/controller/state", s,
                        enc[CONTROLLER_STATE_FIELDS].encode([t, *ctrl[k]]))  # fmt: skip
            twins = [("/ehs/sim/truth", truth[k]), ("/ehs/driver/state", driver[k])]
            twins += [("/ehs/controller/state", ctrl[k])] if ran[k] else []
            for source, row in twins:
                twin = NAMED_STREAMS[source]
                w.write(twin.topic, s, wire.ENCAPSULATION + np.array([t, *row], "<f8").tobytes())
    assert a.read_bytes() == b.read_bytes()
