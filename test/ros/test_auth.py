"""Authenticated actuator streams (issue 25): the signed JointState codec, the receiver's
checks (tag, replay), the key file's rules, the alarm; and the controller's measurement guard
judging samples on the receiving clock (a future stamp, the held value)."""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import stat
import struct

import numpy as np
import pytest

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import defaults
from ehs_control.core.safety import ControllerSafety, MeasurementGuard
from ehs_control.ros import wire
from ehs_control.ros.auth import (
    FailureAlarm,
    StreamReceiver,
    create_key,
    default_key_path,
    load_key,
    node_key,
    sender,
)

KEY = bytes(range(32))
TOKEN = "ehs-0123456789ab"


def _reference_tag(key: bytes, stream: str, token: str, seq: int, stamp: int, value: float):
    """The tag as the docs specify it, computed here with hmac.new independently."""
    data = f"{stream}\0{token}".encode() + struct.pack("<Qqd", seq, stamp, value)
    return hmac.new(key, data, hashlib.sha256).digest()[:16]


# -- the codec -----------------------------------------------------------------------------
def test_signed_sample_is_a_standard_joint_state_with_the_documented_tag() -> None:
    codec = wire.SignedValueCodec("ehs_joint", "position", KEY, TOKEN, first_seq=41)
    data = codec.encode(1_234_500_000_000, 0.25)
    msg = wire.decode_joint_state(data)  # any JointState reader gets the value and names
    assert msg.names == ("ehs_joint",) and msg.position == (0.25,)
    assert msg.stamp_ns == 1_234_500_000_000
    token, seq, tag = msg.frame_id.split(":")
    assert (token, int(seq, 16)) == (TOKEN, 41)
    assert bytes.fromhex(tag) == _reference_tag(KEY, "ehs_joint/position", TOKEN, 41,
                                                1_234_500_000_000, 0.25)  # fmt: skip
    assert len(msg.frame_id) == len(TOKEN) + 1 + 16 + 1 + 32
    assert codec.decode(data) == (1_234_500_000_000, 0.25, TOKEN, 41, True)
    assert codec.encode(0, 0.0) != data and codec.seq == 43  # numbered on
    other = codec.with_frame("ehs-another")  # another session, the sequence continues
    assert other.decode(other.encode(5, 1.0)) == (5, 1.0, "ehs-another", 43, True)


def test_signed_sample_round_trips_through_rclpy() -> None:
    rclpy_ser = pytest.importorskip("rclpy.serialization")
    from sensor_msgs.msg import JointState

    codec = wire.SignedValueCodec("ehs_pump", "effort", KEY, TOKEN, 7)
    data = codec.encode(5_000_100_000, -12.5)
    msg = rclpy_ser.deserialize_message(data, JointState)
    assert list(msg.effort) == [-12.5] and msg.header.frame_id.startswith(TOKEN + ":")
    # (rclpy's padding bytes after the frame string are not always zero: decode, not compare)
    assert codec.decode(rclpy_ser.serialize_message(msg)) == codec.decode(data)
    assert codec.decode(data).ok


def _tampered(data: bytes, at: int) -> bytes:
    out = bytearray(data)
    out[at] ^= 0x01
    return bytes(out)


def test_any_change_or_another_key_invalidates_the_tag() -> None:
    codec = wire.SignedValueCodec("ehs_pump", "effort", KEY, TOKEN, 1)
    data = codec.encode(5_000_100_000, 3.0)
    assert codec.decode(data).ok
    value_at = data.index(struct.pack("<d", 3.0))
    for at in (4, 8, value_at, 16 + len(TOKEN) + 5):  # sec, nanosec, value, a sequence digit
        assert not codec.decode(_tampered(data, at)).ok, at
    other = wire.SignedValueCodec("ehs_pump", "effort", bytes(32), TOKEN, 1)
    assert not other.decode(data).ok and not codec.decode(other.encode(5_000_100_000, 3.0)).ok
    unsigned = wire.JointValueCodec("ehs_pump", "effort", TOKEN).encode(5_000_100_000, 3.0)
    assert codec.decode(unsigned) == (5_000_100_000, 3.0, TOKEN, -1, False)
    # an angle's tag does not make a command: the stream is covered
    angle = wire.SignedValueCodec("ehs_joint", "position", KEY, TOKEN)
    same = (1, 5_000_100_000, 3.0)
    assert angle.tag(angle.prefix_of(TOKEN), *same) != codec.tag(codec.prefix_of(TOKEN), *same)


def test_receiver_ignores_bad_codes_and_replays_and_counts_them() -> None:
    send = sender("ehs_pump", "effort", KEY, TOKEN)
    rx = StreamReceiver("ehs_pump", "effort", KEY)
    first, second = send.encode(100, 1.0), send.encode(200, 2.0)
    assert rx.take(first) == (100, 1.0, TOKEN)
    assert rx.take(second) == (200, 2.0, TOKEN)
    assert rx.take(second) is None and rx.take(first) is None  # replays: sequence used up
    forged = wire.SignedValueCodec("ehs_pump", "effort", b"x" * 32, TOKEN, 2**60)
    assert rx.take(forged.encode(300, 500.0)) is None
    unsigned = wire.JointValueCodec("ehs_pump", "effort", TOKEN)
    assert rx.take(unsigned.encode(300, 500.0)) is None
    assert rx.counters == {"unauthenticated": 2, "replayed": 2} and rx.refused == 4
    assert rx.take(send.encode(300, 3.0)) == (300, 3.0, TOKEN)  # the real stream goes on
    with pytest.raises(wire.WireError):
        rx.take(b"\x00\x01\x00\x00garbage")
    # a restarted sender numbers from the system clock: above its predecessor
    assert rx.take(sender("ehs_pump", "effort", KEY, TOKEN).encode(400, 4.0)) is not None


def test_receiver_reads_the_senders_frame_at_fixed_offsets_after_the_first() -> None:
    """The first message of a frame length other than the receiver's template is decoded
    field by field; the receiver then adopts its layout (the 10 kHz fast path)."""
    send = sender("ehs_joint", "position", KEY, TOKEN)
    rx = StreamReceiver("ehs_joint", "position", KEY)
    first = send.encode(100, 0.5)
    assert not rx.codec.plain.fits(first)
    assert rx.take(first) == (100, 0.5, TOKEN)
    assert rx.codec.plain.fits(send.encode(200, 0.5))
    assert rx.take(send.encode(200, 0.25)) == (200, 0.25, TOKEN)
    plain_rx = StreamReceiver("ehs_joint", "position", None)
    plain = sender("ehs_joint", "position", None, TOKEN)
    assert plain_rx.take(plain.encode(1, 1.0)) == (1, 1.0, TOKEN)
    assert plain_rx.plain.fits(plain.encode(2, 1.0))


def test_insecure_receiver_takes_the_plain_token() -> None:
    rx = StreamReceiver("ehs_pump", "effort", None)
    plain = sender("ehs_pump", "effort", None, TOKEN)
    assert isinstance(plain, wire.JointValueCodec)
    assert rx.take(plain.encode(100, 1.0)) == (100, 1.0, TOKEN)


def test_a_stream_of_refusals_raises_the_alarm_a_stray_one_does_not() -> None:
    alarm = FailureAlarm(count=10, window_s=1.0)
    t = alarm.marks[0][0]
    assert not alarm(1, t + 1.0)  # one stray message
    assert not alarm(1, t + 2.0)
    assert alarm(12, t + 3.0)  # eleven within a second
    assert alarm.raised == 1 and alarm.active
    assert alarm(25, t + 4.0)
    assert not alarm(25, t + 5.1)  # quiet again
    assert alarm.raised == 1


# -- the key file --------------------------------------------------------------------------
def test_created_key_is_user_only_and_loads(tmp_path) -> None:  # noqa: ANN001
    path = create_key(tmp_path / "sub" / "stack.key")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    assert len(load_key(path)) == 32
    before = path.read_text()
    create_key(path)  # one there already: kept
    assert path.read_text() == before and len(list(path.parent.iterdir())) == 1


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o644])
def test_key_readable_by_others_is_refused_naming_the_file(tmp_path, mode) -> None:  # noqa: ANN001
    path = create_key(tmp_path / "stack.key")
    path.chmod(mode)
    with pytest.raises(ConfigError, match=f"{re.escape(str(path))}.*mode {mode:04o}"):
        load_key(path)


@pytest.mark.parametrize(
    ("text", "why"), [("", "at least 16"), ("00" * 8, "at least 16"), ("zz" * 32, "hex")]
)
def test_bad_key_contents_are_refused(tmp_path, text, why) -> None:  # noqa: ANN001
    path = tmp_path / "stack.key"
    path.write_text(text)
    path.chmod(0o600)
    with pytest.raises(ConfigError, match=why):
        load_key(path)


def test_node_key_default_given_missing_and_insecure(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    default = default_key_path()
    assert default == tmp_path / "cfg" / "ehs" / "stack.key"
    key, where = node_key({"auth.key_file": "", "auth.insecure": False})
    assert where == str(default) and key == load_key(default)  # created on first use
    assert node_key({"auth.key_file": "", "auth.insecure": False})[0] == key  # then shared
    missing = tmp_path / "nope.key"
    with pytest.raises(ConfigError, match="nope.key.*no such file"):
        node_key({"auth.key_file": str(missing), "auth.insecure": False})
    assert not missing.exists()  # a given path is never created
    assert node_key({"auth.key_file": str(missing), "auth.insecure": True})[0] is None
    (tmp_path / "dir.key").mkdir()
    with pytest.raises(ConfigError, match="dir.key"):
        load_key(tmp_path / "dir.key")


def test_key_symlink_is_refused(tmp_path) -> None:  # noqa: ANN001
    real = create_key(tmp_path / "real.key")
    link = tmp_path / "link.key"
    os.symlink(real, link)
    with pytest.raises(ConfigError, match="link.key"):
        load_key(link)


# -- samples judged by when they arrive ------------------------------------------------------
H_NS = 100_000


def _safety(**over: float) -> ControllerSafety:
    section = dict(defaults()["controller"]) | over
    return ControllerSafety(section, H_NS / 1e9)


def test_the_spoofed_future_sample_of_the_report_never_reaches_the_law() -> None:
    """Finding 1: real samples at 0.01 rad every period; one forged 1.1 rad stamped an hour
    ahead arrives in between, four times. The law only ever sees real angles, no fault."""
    safety = _safety()
    seen: list[float] = []
    now = 1_000_000_000_000

    def law(y: float) -> float:
        seen.append(y)
        return 100.0 * y

    k = 0
    for burst in range(4):
        for _ in range(20):  # real samples, each used at its arrival
            now += H_NS
            safety.step(k, now, 0.01, law, np.zeros(1), sample_ns=now - 20_000, received_ns=now)
            k += 1
        now += H_NS
        u = safety.step(k, now, 1.1, law, np.zeros(1), sample_ns=now + 3600 * 10**9,
                        received_ns=now)  # fmt: skip
        assert u == pytest.approx(1.0), burst  # the held real angle, not 1.1 rad
        k += 1
    assert max(seen) == 0.01 and not safety.latch
    assert safety.guard.invalid_total == 4


def test_a_future_stamp_is_invalid_beyond_the_tolerance_only() -> None:
    g = MeasurementGuard(1.2, 10, max_rate=50.0, margin=0.01, future_ns=1_000_000)
    t = 10**12
    assert g.check(0.1, t, t + 900_000) == 0.1  # 0.9 ms ahead: clocks may differ that much
    assert g.check(0.1, t + H_NS, t + H_NS + 1_100_000) == 0.1  # held: 1.1 ms ahead
    assert g.invalid_total == 1
    assert "ahead of its arrival" in g.describe(0.1, t, t + 1_100_000)


def test_the_rate_bound_runs_on_the_receiving_clock_not_the_stamps() -> None:
    """A stamp ahead of the receiving time (within the future tolerance) does not widen the
    bound: 0.05 rad within one period of arrival is too fast, whatever the stamp claims."""
    g = MeasurementGuard(1.2, 10, max_rate=50.0, margin=0.01, future_ns=10**6)
    t = 10**12
    assert g.check(0.0, t) == 0.0
    # received one period later, stamped 0.9 ms later: 0.05 rad in 100 us (500 rad/s) -> held
    assert g.check(0.05, t + H_NS, t + 900_000) == 0.0
    # real motion on the receiving clock: 5 ms later 0.2 rad is plausible (50 rad/s)
    assert g.check(0.2, t + 50 * H_NS, t + 50 * H_NS) == 0.2


def test_a_held_value_never_lets_a_later_outlier_through() -> None:
    """While samples are replaced, the bound is the last *valid* sample's over the receiving
    time since (what the plant could have done), never the held value's or a stamp's."""
    g = MeasurementGuard(1.2, 100, max_rate=50.0, margin=0.01, future_ns=10**6)
    t = 10**12
    g.check(0.0, t)
    for i in range(1, 6):  # five forged 1.1 rad samples, each stamped in the future
        assert g.check(1.1, t + i * H_NS, t + 3600 * 10**9) == 0.0
    # then an outlier 0.3 rad away, stamped plausibly: 600 us since the last valid sample
    # allow 0.04 rad
    assert g.check(0.3, t + 6 * H_NS, t + 6 * H_NS) == 0.0
    assert g.last_valid == 0.0 and g.last_valid_ns == t
    assert g.check(0.02, t + 7 * H_NS) == 0.02  # the real angle is taken again


def test_catch_up_refuses_a_future_stamped_newest_sample() -> None:
    from ehs_control.core.safety import supervised_catch_up

    safety = _safety()
    safety.guard.check(0.0, 10**12)

    class Law:
        estimates = np.zeros(1)

        def catch_up(self, *args: object) -> None:
            raise AssertionError("the law must not run on a future-stamped sample")

    n = supervised_catch_up(safety, Law(), lambda j: np.zeros(4), 10, 5, 0.001, 10**12 + H_NS,
                            0.0, stamp_ns=10**12 + 3600 * 10**9)  # fmt: skip
    assert n == 0 and safety.guard.last_valid == 0.0
