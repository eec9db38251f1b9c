"""The hand-written CDR codec against rclpy's own serialization (the independent reference)."""

from __future__ import annotations

import numpy as np
import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization")
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # noqa: E402

from ehs_control.ros import wire  # noqa: E402

serialize = rclpy_serialization.serialize_message
deserialize = rclpy_serialization.deserialize_message


def _joint_state(stamp_ns, names, position=(), velocity=(), effort=(), frame_id=""):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    m.header.frame_id = frame_id
    m.name, m.position, m.velocity, m.effort = (
        list(names),
        list(position),
        list(velocity),
        list(effort),
    )
    return m


CASES = [
    (123_456_789_012, ("ehs_joint",), (0.25,), (), (), ""),
    (5, ("ehs_pump",), (), (), (-312.5,), ""),
    (10**9, ("a", "bb", "ccc"), (1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (), "base_link"),
    (0, (), (), (), (), "odd_len"),
    (7, ("x",), (), (1e-300,), (np.inf,), "f"),
]


def _fields(m: JointState) -> tuple:
    s = m.header.stamp
    return (s.sec, s.nanosec, m.header.frame_id, list(m.name), list(m.position),
            list(m.velocity), list(m.effort))  # fmt: skip


@pytest.mark.parametrize("case", CASES)
def test_rclpy_reads_what_we_write(case) -> None:
    # Byte equality is not the test: Fast CDR leaves padding uninitialised and pads the end.
    ours = wire.encode_joint_state(*case[:5], frame_id=case[5])
    assert _fields(deserialize(ours, JointState)) == _fields(_joint_state(*case))


@pytest.mark.parametrize("case", CASES)
def test_joint_state_decodes_what_rclpy_writes(case) -> None:
    stamp, names, pos, vel, eff, _ = case
    got = wire.decode_joint_state(serialize(_joint_state(*case)))
    assert (got.stamp_ns, got.names, got.position, got.velocity, got.effort) == (
        stamp,
        names,
        pos,
        vel,
        eff,
    )


def test_value_codec_fast_path_and_fallback() -> None:
    codec = wire.JointValueCodec("ehs_pump", "effort")
    data = codec.encode(1_234_567_890_123, -42.125)
    back = deserialize(data, JointState)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1234, 567_890_123)
    assert list(back.name) == ["ehs_pump"] and list(back.effort) == [-42.125]
    assert codec.decode(data) == (1_234_567_890_123, -42.125)
    # a driver built elsewhere: other joints, a frame id, position and velocity filled in
    other = _joint_state(99, ("fan", "ehs_pump"), (1.0, 2.0), (3.0, 4.0), (5.0, 6.5), "pump")
    assert codec.decode(serialize(other)) == (99, 6.5)
    with pytest.raises(wire.WireError, match="ehs_pump"):
        codec.decode(serialize(_joint_state(1, ("fan",), effort=(1.0,))))
    with pytest.raises(wire.WireError, match="truncated|past the end|string"):
        codec.decode(data[:-9] + b"\x00")


def test_float64_array_and_clock_equal_rclpy() -> None:
    fields = ("t", "phi", "w")
    enc = wire.Float64ArrayEncoder(fields)
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label="t,phi,w", size=3, stride=3)]
    m.data = [0.5, -1.0, 2.0]
    back = deserialize(enc.encode([0.5, -1.0, 2.0]), Float64MultiArray)
    assert [d.label for d in back.layout.dim] == ["t,phi,w"] and list(back.data) == list(m.data)
    names, values = wire.decode_float64_array(serialize(m))
    assert names == fields and values.tolist() == [0.5, -1.0, 2.0]
    c = Clock()
    c.clock.sec, c.clock.nanosec = 12, 300
    back = deserialize(wire.encode_clock(12 * 10**9 + 300), Clock)
    assert (back.clock.sec, back.clock.nanosec) == (12, 300)
    assert wire.decode_clock(serialize(c)) == 12 * 10**9 + 300


def test_garbage_is_a_wire_error() -> None:
    for data in (b"", b"\x01\x00\x00\x00" + b"\x00" * 20, b"\x00\x01\x00\x00\x01"):
        with pytest.raises(wire.WireError):
            wire.decode_joint_state(data)


def test_trajectory_and_string_encoders_read_back_by_rclpy() -> None:
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    rows = np.array([[0.1, 0.2, 0.3], [-1.5, 2.5, 1e-9], [0.0, 0.0, 0.0]])
    data = wire.encode_joint_trajectory(
        3 * 10**9 + 7, ["ehs_joint"], [0, 10_000_000, 2 * 10**9 + 1],
        rows[:, 0:1], rows[:, 1:2], rows[:, 2:3],
    )  # fmt: skip
    m = deserialize(data, JointTrajectory)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (3, 7)
    assert m.joint_names == ["ehs_joint"] and len(m.points) == 3
    assert [p.positions[0] for p in m.points] == [0.1, -1.5, 0.0]
    assert [p.accelerations[0] for p in m.points] == [0.3, 1e-9, 0.0]
    assert list(m.points[1].effort) == []
    assert (m.points[2].time_from_start.sec, m.points[2].time_from_start.nanosec) == (2, 1)
    for text in ("", "a", "start_ns: 0\ntrajectory: {kind: low}\n", "ünïcode"):
        data = wire.encode_string(text)
        assert deserialize(data, String).data == text
        assert wire.decode_string(serialize(String(data=text))) == text


def test_the_trajectory_decoder_reads_what_rclpy_writes() -> None:
    """A JointTrajectory serialized by rclpy (a frame_id, points with and without each array,
    effort): the peek and the full decoder give its stamp, names, point count and values, and
    the points as the message-object reader gives them; a truncated one is refused."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from ehs_control.ros.messages import joint_trajectory_points
    from ehs_control.ros.trajectory_points import joint_trajectory_points_from_bytes

    m = JointTrajectory(joint_names=["ehs_joint"])
    m.header.stamp.sec, m.header.stamp.nanosec = 5, 123
    m.header.frame_id = "odd frame"
    for i in range(7):
        m.points.append(
            JointTrajectoryPoint(
                positions=[0.1 * i], velocities=[0.0] if i == 6 else [0.5], effort=[1.0] * (i % 2),
                time_from_start=Duration(sec=i, nanosec=250_000_000),
            )
        )  # fmt: skip
    data = serialize(m)
    assert wire.peek_joint_trajectory(data) == (5_000_000_123, 1, 7)
    got = wire.decode_joint_trajectory(data)
    assert got.stamp_ns == 5_000_000_123 and got.joint_names == ("ehs_joint",)
    assert got.times == tuple((i, 250_000_000) for i in range(7))
    assert got.fields["positions"] == tuple((0.1 * i,) for i in range(7))
    assert got.fields["effort"] == tuple((1.0,) * (i % 2) for i in range(7))
    assert joint_trajectory_points_from_bytes(data, "ehs_joint") == joint_trajectory_points(m)
    ours = wire.encode_joint_trajectory(0, ["ehs_joint"], [1, 2], *[np.zeros((2, 1))] * 3)
    with pytest.raises(wire.WireError, match="truncated"):
        wire.decode_joint_trajectory(ours[:-3])  # (rclpy's buffer has spare bytes at its end)
    many = JointTrajectory(joint_names=[f"j{i}" for i in range(1000)])
    assert wire.peek_joint_trajectory(serialize(many))[1:] == (1000, 0)


def test_the_bulk_decoders_read_what_rclpy_reads_and_leave_other_layouts_alone() -> None:
    """Rows of messages of one length: ``decode_rows`` gives each row's stamp and value as
    rclpy deserializes them (our encoder's layout, any frame of the codec's frame length) and
    marks as not its layout a message of another name, and rclpy's own serialization
    (which aligns the double differently), all left to ``decode`` one by one."""
    codec = wire.JointValueCodec("ehs_joint", "position", "tok12345")
    ours = [
        codec.encode(10**9 * 3 + 7, 0.125),
        codec.with_frame("other_fr").encode(2**31 * 10**9 - 1, -1e-9),
        wire.JointValueCodec("ehs_jxint", "position", "tok12345").encode(5, 2.0),
    ]
    assert len({len(m) for m in ours}) == 1
    rows = np.frombuffer(b"".join(ours), np.uint8).reshape(len(ours), -1)
    stamps, values, ok = codec.decode_rows(rows)
    assert ok.tolist() == [True, True, False]
    for i in (0, 1):
        m = deserialize(ours[i], JointState)
        assert int(stamps[i]) == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert float(values[i]) == m.position[0]
    theirs = bytes(serialize(_joint_state(7, ("ehs_joint",), (0.5,), frame_id="tok12345")))
    one = np.frombuffer(theirs, np.uint8).reshape(1, -1)
    assert not codec.decode_rows(one)[2][0] and codec.decode(theirs) == (7, 0.5)
    fields = ("t", "a", "b")
    enc = wire.Float64ArrayEncoder(fields)
    good = enc.encode([1.0, -2.5, 1e300])
    other = wire.Float64ArrayEncoder(("t", "a", "c")).encode([4.0, 5.0, 6.0])
    rows = np.frombuffer(good + other, np.uint8).reshape(2, -1)
    got, ok = enc.decode_rows(rows)
    assert ok.tolist() == [True, False]
    np.testing.assert_array_equal(got[0], deserialize(good, Float64MultiArray).data)
