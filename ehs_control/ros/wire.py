"""CDR (XCDR1, little endian) encoding of the stack's per-tick messages, in plain Python.

The 10 kHz topics are published and taken as serialized bytes (``publish(bytes)``,
``create_subscription(..., raw=True)``): building and converting rclpy message objects costs
more than the control law itself (README, "Where the time goes"). This module writes and reads
exactly the bytes rmw_fastrtps produces for

- ``sensor_msgs/msg/JointState`` (angle, pump command),
- ``std_msgs/msg/Float64MultiArray`` (controller state, simulated truth),
- ``rosgraph_msgs/msg/Clock``.

The decoders accept any valid message of the type (any frame_id, names, lengths), so a real
driver built on other tools interoperates; the tests compare both directions with rclpy's own
serialization. No rclpy import: this is pure byte layout.
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ehs_control.core.errors import EhsError

__all__ = [
    "ENCAPSULATION",
    "JointSample",
    "TrajectoryData",
    "MAC_BYTES",
    "SignedSample",
    "SignedValueCodec",
    "TransformStamped",
    "WireError",
    "decode_clock",
    "decode_float64_array",
    "decode_joint_state",
    "decode_joint_trajectory",
    "decode_string",
    "encode_clock",
    "encode_clocks",
    "encode_joint_state",
    "encode_joint_trajectory",
    "encode_string",
    "encode_tf_message",
    "header_stamp",
    "peek_joint_trajectory",
    "Float64ArrayEncoder",
    "JointValueCodec",
    "sample_mac",
    "split_ns",
]

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE, no options
#: the 4-byte encapsulation header every serialized message here starts with
ENCAPSULATION = _ENCAPSULATION
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


class WireError(EhsError):
    """A serialized message that does not decode as the expected type."""


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a time in integer nanoseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nsec


def _pad(buf: bytearray, align: int) -> None:
    """Zero padding so the next field starts at a multiple of ``align`` (after the header)."""
    buf += b"\x00" * (-(len(buf) - 4) % align)


def _put_string(buf: bytearray, text: str) -> None:
    raw = text.encode()
    _pad(buf, 4)
    buf += _U32.pack(len(raw) + 1) + raw + b"\x00"


def _put_doubles(buf: bytearray, values: Sequence[float]) -> None:
    _pad(buf, 4)
    buf += _U32.pack(len(values))
    if len(values):
        _pad(buf, 8)
        buf += np.asarray(values, dtype="<f8").tobytes()


def encode_joint_state(
    stamp_ns: int,
    names: Sequence[str],
    position: Sequence[float] = (),
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
    frame_id: str = "",
) -> bytes:
    """Serialized ``sensor_msgs/msg/JointState``."""
    buf = bytearray(_ENCAPSULATION)
    buf += _STAMP.pack(*split_ns(stamp_ns))
    _put_string(buf, frame_id)
    _pad(buf, 4)
    buf += _U32.pack(len(names))
    for name in names:
        _put_string(buf, name)
    for values in (position, velocity, effort):
        _put_doubles(buf, values)
    return bytes(buf)


def encode_joint_trajectory(
    stamp_ns: int,
    joint_names: Sequence[str],
    times_ns: Sequence[int],
    positions: np.ndarray,
    velocities: np.ndarray,
    accelerations: np.ndarray,
) -> bytes:
    """Serialized ``trajectory_msgs/msg/JointTrajectory``: one point per ``times_ns`` entry
    (time_from_start), each with the (N, joints) rows of positions, velocities, accelerations
    and no effort."""
    buf = bytearray(_ENCAPSULATION)
    buf += _STAMP.pack(*split_ns(stamp_ns))
    _put_string(buf, "")
    _pad(buf, 4)
    buf += _U32.pack(len(joint_names))
    for name in joint_names:
        _put_string(buf, name)
    _pad(buf, 4)
    buf += _U32.pack(len(times_ns))
    for i, t in enumerate(times_ns):
        for values in (positions[i], velocities[i], accelerations[i], ()):
            _put_doubles(buf, values)
        _pad(buf, 4)
        buf += _STAMP.pack(*split_ns(t))
    return bytes(buf)


class TransformStamped(NamedTuple):
    """One ``geometry_msgs/TransformStamped``: the child frame in the parent frame at a time."""

    stamp_ns: int
    parent: str
    child: str
    translation: tuple[float, float, float]  # [m]
    rotation: tuple[float, float, float, float]  # unit quaternion (x, y, z, w)


def encode_tf_message(transforms: Sequence[TransformStamped]) -> bytes:
    """Serialized ``tf2_msgs/msg/TFMessage`` (a sequence of ``geometry_msgs/TransformStamped``:
    header, child_frame_id, translation, rotation)."""
    buf = bytearray(_ENCAPSULATION)
    buf += _U32.pack(len(transforms))
    for tf in transforms:
        _pad(buf, 4)
        buf += _STAMP.pack(*split_ns(tf.stamp_ns))
        _put_string(buf, tf.parent)
        _put_string(buf, tf.child)
        _pad(buf, 8)
        buf += np.asarray((*tf.translation, *tf.rotation), dtype="<f8").tobytes()
    return bytes(buf)


@dataclass(frozen=True)
class JointSample:
    """A decoded JointState: stamp [ns] and its arrays (names index the arrays)."""

    stamp_ns: int
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    frame_id: str = ""


class _Reader:
    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise WireError(f"{what}: not little-endian CDR (header {bytes(data[:4])!r})")
        self.data, self.pos, self.what = data, 4, what

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def take(self, fmt: struct.Struct) -> tuple:
        if self.pos + fmt.size > len(self.data):
            raise WireError(f"{self.what}: truncated at byte {self.pos} of {len(self.data)}")
        out = fmt.unpack_from(self.data, self.pos)
        self.pos += fmt.size
        return out

    def u32(self) -> int:
        self.align(4)
        return self.take(_U32)[0]

    def string(self) -> str:
        n = self.u32()
        end = self.pos + n
        if n == 0 or end > len(self.data):
            raise WireError(f"{self.what}: bad string length {n} at byte {self.pos}")
        text = bytes(self.data[self.pos : end - 1]).decode(errors="replace")
        self.pos = end
        return text

    def doubles(self) -> tuple[float, ...]:
        n = self.u32()
        if n == 0:
            return ()
        self.align(8)
        end = self.pos + 8 * n
        if end > len(self.data):
            raise WireError(f"{self.what}: sequence of {n} doubles runs past the end")
        out = struct.unpack_from(f"<{n}d", self.data, self.pos)
        self.pos = end
        return out


def decode_joint_state(data: bytes) -> JointSample:
    """Decode a serialized ``sensor_msgs/msg/JointState``; raises :class:`WireError`."""
    r = _Reader(data, "JointState")
    sec, nsec = r.take(_STAMP)
    frame_id = r.string()
    names = tuple(r.string() for _ in range(r.u32()))
    position, velocity, effort = r.doubles(), r.doubles(), r.doubles()
    return JointSample(sec * 1_000_000_000 + nsec, names, position, velocity, effort, frame_id)


@dataclass(frozen=True)
class TrajectoryData:
    """A decoded JointTrajectory: header stamp [ns], joint names and, per point, its
    ``time_from_start`` (sec, nanosec) and its positions, velocities, accelerations, effort."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    times: tuple[tuple[int, int], ...]
    fields: dict[str, tuple[tuple[float, ...], ...]]


_POINT_FIELDS = ("positions", "velocities", "accelerations", "effort")


def peek_joint_trajectory(data: bytes) -> tuple[int, int, int]:
    """(header stamp [ns], number of joint names, number of points) of a serialized
    ``trajectory_msgs/msg/JointTrajectory``, read from its first bytes without decoding the
    points (a few microseconds, whatever the size); raises :class:`WireError`."""
    r = _Reader(data, "JointTrajectory")
    sec, nsec = r.take(_STAMP)
    r.string()  # frame_id
    n_names = r.u32()
    if n_names > 1:
        return sec * 1_000_000_000 + nsec, n_names, 0
    for _ in range(n_names):
        r.string()
    return sec * 1_000_000_000 + nsec, n_names, r.u32()


def decode_joint_trajectory(data: bytes) -> TrajectoryData:
    """Decode a serialized ``trajectory_msgs/msg/JointTrajectory``; raises :class:`WireError`."""
    r = _Reader(data, "JointTrajectory")
    sec, nsec = r.take(_STAMP)
    r.string()  # frame_id
    names = tuple(r.string() for _ in range(r.u32()))
    n = r.u32()
    if n > (len(data) - r.pos) // 20:  # a point is at least 4 lengths and a Duration
        raise WireError(f"JointTrajectory: {n} points cannot fit in {len(data)} bytes")
    times: list[tuple[int, int]] = []
    fields: dict[str, list[tuple[float, ...]]] = {f: [] for f in _POINT_FIELDS}
    for _ in range(n):
        for name in _POINT_FIELDS:
            fields[name].append(r.doubles())
        r.align(4)
        times.append(r.take(_STAMP))
    frozen = {k: tuple(v) for k, v in fields.items()}
    return TrajectoryData(sec * 1_000_000_000 + nsec, names, tuple(times), frozen)


class JointValueCodec:
    """Fast path for the stack's single-value JointState messages (angle, pump command).

    ``field`` is ``position``, ``velocity`` or ``effort``; ``frame_id`` is the header's frame,
    which carries the actuator side's session token (see the contract). Encoding patches stamp
    and value into a template; decoding reads stamp, value and frame at fixed offsets when the
    message has the template's layout (our own publishers, any frame of the same length) and
    otherwise falls back to :func:`decode_joint_state`, so any valid JointState carrying
    ``name`` is understood. Strict: ``name`` exactly once, and the field's array as long as
    ``names`` (ROS's JointState rule), else :class:`WireError`.
    """

    _SENTINEL = struct.pack("<d", 1.2345678901234567e-300)
    _D = struct.Struct("<d")

    def __init__(self, name: str, field: str, frame_id: str = "") -> None:
        if field not in ("position", "velocity", "effort"):
            raise ValueError(f"unknown JointState field {field!r}")
        self.name, self.field, self.frame_id = name, field, frame_id
        arrays = {"position": (), "velocity": (), "effort": ()}
        arrays[field] = (self._D.unpack(self._SENTINEL)[0],)
        template = encode_joint_state(0, (name,), **arrays, frame_id=frame_id)
        self._off = template.index(self._SENTINEL)
        self._frame = slice(16, 16 + len(frame_id.encode()))  # after the u32 length
        self._len_field = template[12:16]
        self._head = template[self._frame.stop : self._off]
        self._tail = template[self._off + 8 :]
        self._template = bytearray(template)
        self._len = len(template)

    def encode_many(self, stamps_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
        """:meth:`encode` of many messages at once: a (k, L) ``uint8`` array, row i the bytes of
        the message at ``stamps_ns[i]`` holding ``values[i]``."""
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        rows = np.tile(np.frombuffer(bytes(self._template), np.uint8), (stamps.size, 1))
        _put_stamps(rows, 4, stamps)
        rows[:, self._off : self._off + 8] = (
            np.asarray(values, dtype="<f8").reshape(-1, 1).view(np.uint8)
        )
        return rows

    def fits(self, data: bytes) -> bool:
        """Whether ``data`` has this codec's length (then :meth:`decode_framed` reads it at
        fixed offsets; a message of another length is decoded field by field, ~10x slower)."""
        return len(data) == self._len

    def with_frame(self, frame_id: str) -> JointValueCodec:
        """The same codec encoding ``frame_id``."""
        return JointValueCodec(self.name, self.field, frame_id)

    def encode(self, stamp_ns: int, value: float) -> bytes:
        """Serialized JointState with ``name`` and ``field = [value]`` at ``stamp_ns``."""
        buf = self._template
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        _STAMP.pack_into(buf, 4, sec, nsec)
        self._D.pack_into(buf, self._off, value)
        return bytes(buf)

    def decode_rows(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`decode` of many messages of one length at once (an (n, L) ``uint8`` array,
        one message per row): (stamps [ns] int64, values, ``ok``), where ``ok`` marks the rows
        of this codec's layout (any frame of its frame's length); the others are for
        :meth:`decode`."""
        n = rows.shape[0]
        if rows.ndim != 2 or rows.shape[1] != self._len:
            return np.zeros(n, np.int64), np.full(n, np.nan), np.zeros(n, bool)
        off = self._off
        tmpl = np.frombuffer(bytes(self._template), np.uint8)
        fixed = np.r_[0:2, 12:16, self._frame.stop : off, off + 8 : self._len]
        ok = np.all(rows[:, fixed] == tmpl[fixed], axis=1)
        stamps = _stamps_of(rows, 4)
        values = np.ascontiguousarray(rows[:, off : off + 8]).view("<f8").reshape(-1)
        return stamps, values.astype(np.float64), ok

    def decode(self, data: bytes) -> tuple[int, float]:
        """(stamp [ns], value of ``name`` in ``field``); raises :class:`WireError`."""
        stamp, value, _ = self.decode_framed(data)
        return stamp, value

    def decode_framed(self, data: bytes) -> tuple[int, float, str]:
        """(stamp [ns], value, header frame_id); raises :class:`WireError`."""
        off = self._off
        if (
            len(data) == self._len
            and data[12:16] == self._len_field
            and data[self._frame.stop : off] == self._head
            and data[off + 8 :] == self._tail
            and data[:2] == b"\x00\x01"
        ):
            sec, nsec = _STAMP.unpack_from(data, 4)
            try:
                frame = data[self._frame].decode()
            except UnicodeDecodeError:
                raise WireError("JointState frame_id is not UTF-8") from None
            return sec * 1_000_000_000 + nsec, self._D.unpack_from(data, off)[0], frame
        sample = decode_joint_state(data)
        values = getattr(sample, self.field)
        if sample.names.count(self.name) != 1 or len(values) != len(sample.names):
            raise WireError(
                f"JointState needs {self.name!r} once and one {self.field} per name "
                f"(names {sample.names}, {len(values)} {self.field} values)"
            )
        return sample.stamp_ns, values[sample.names.index(self.name)], sample.frame_id


class Float64ArrayEncoder:
    """Serialized ``std_msgs/msg/Float64MultiArray`` with a fixed one-dimensional layout.

    The layout (one dimension labelled with the comma-separated field names) is encoded once;
    each call appends only the data.
    """

    def __init__(self, fields: Sequence[str]) -> None:
        self.fields = tuple(fields)
        n = len(self.fields)
        buf = bytearray(_ENCAPSULATION)
        buf += _U32.pack(1)  # layout.dim: one dimension
        _put_string(buf, ",".join(self.fields))
        _pad(buf, 4)
        buf += _U32.pack(n) + _U32.pack(n)  # size, stride
        buf += _U32.pack(0)  # data_offset
        buf += _U32.pack(n)
        if n:
            _pad(buf, 8)
        self._head = bytes(buf)
        self._n = n

    @property
    def head(self) -> bytes:
        """The bytes before the data (header, layout, data length)."""
        return self._head

    def encode_rows(self, rows: np.ndarray) -> np.ndarray:
        """:meth:`encode` of each row of a (k, fields) array at once: a (k, L) ``uint8`` array."""
        data = np.ascontiguousarray(rows, dtype="<f8")
        if data.ndim != 2 or data.shape[1] != self._n:
            raise ValueError(f"expected rows of {self._n} values, got shape {data.shape}")
        head = np.frombuffer(self._head, np.uint8)
        return np.hstack((np.tile(head, (data.shape[0], 1)), data.view(np.uint8)))

    def decode_rows(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The data of many messages of one length at once (an (n, L) ``uint8`` array, one
        message per row): ((n, fields) values, ``ok``), where ``ok`` marks the rows of this
        layout; the others are for :func:`decode_float64_array`."""
        n, head = rows.shape[0], len(self._head)
        if rows.ndim != 2 or rows.shape[1] != head + 8 * self._n:
            return np.full((n, self._n), np.nan), np.zeros(n, bool)
        ok = np.all(rows[:, :head] == np.frombuffer(self._head, np.uint8), axis=1)
        values = np.ascontiguousarray(rows[:, head:]).view("<f8")
        return values.astype(np.float64), ok

    def encode(self, values: np.ndarray | Sequence[float]) -> bytes:
        """Bytes of the message holding ``values`` (length must match the fields)."""
        data = np.asarray(values, dtype="<f8")
        if data.shape != (self._n,):
            raise ValueError(f"expected {self._n} values, got shape {data.shape}")
        return self._head + data.tobytes()


def decode_float64_array(data: bytes) -> tuple[tuple[str, ...], np.ndarray]:
    """(field names from the first dimension's label, data) of a ``Float64MultiArray``."""
    r = _Reader(data, "Float64MultiArray")
    labels = []
    for _ in range(r.u32()):
        labels.append(r.string())
        r.u32()
        r.u32()
    r.u32()  # data_offset
    values = np.array(r.doubles(), dtype=float)
    fields = tuple(labels[0].split(",")) if labels and labels[0] else ()
    return fields, values


def _stamps_of(rows: np.ndarray, at: int) -> np.ndarray:
    """The ``builtin_interfaces/Time`` (int32 sec, uint32 nsec) at byte ``at`` of each row, as
    int64 ns."""
    sec = np.ascontiguousarray(rows[:, at : at + 4]).view("<i4").reshape(-1).astype(np.int64)
    nsec = np.ascontiguousarray(rows[:, at + 4 : at + 8]).view("<u4").reshape(-1)
    return sec * 1_000_000_000 + nsec.astype(np.int64)


def encode_string(text: str) -> bytes:
    """Serialized ``std_msgs/msg/String``."""
    buf = bytearray(_ENCAPSULATION)
    _put_string(buf, text)
    return bytes(buf)


def decode_string(data: bytes) -> str:
    """Text of a serialized ``std_msgs/msg/String``."""
    return _Reader(data, "String").string()


def header_stamp(data: bytes) -> int | None:
    """Stamp [ns] of a serialized message that starts with a Header or a Time (JointState,
    DiagnosticArray, JointTrajectory, Clock); None if too short."""
    if len(data) < 12:
        return None
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def encode_clock(stamp_ns: int) -> bytes:
    """Serialized ``rosgraph_msgs/msg/Clock``."""
    return _ENCAPSULATION + _STAMP.pack(*split_ns(stamp_ns))


def encode_clocks(stamps_ns: np.ndarray) -> np.ndarray:
    """:func:`encode_clock` of many stamps at once: a (k, 12) ``uint8`` array."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    rows = np.zeros((stamps.size, len(_ENCAPSULATION) + _STAMP.size), np.uint8)
    rows[:, :4] = np.frombuffer(_ENCAPSULATION, np.uint8)
    _put_stamps(rows, 4, stamps)
    return rows


def _put_stamps(rows: np.ndarray, at: int, stamps_ns: np.ndarray) -> None:
    """builtin_interfaces/Time (int32 sec, uint32 nanosec) of each stamp into rows[:, at:at+8]."""
    sec, nsec = np.divmod(stamps_ns, 1_000_000_000)
    rows[:, at : at + 4] = sec.astype("<i4").reshape(-1, 1).view(np.uint8)
    rows[:, at + 4 : at + 8] = nsec.astype("<u4").reshape(-1, 1).view(np.uint8)


def decode_clock(data: bytes) -> int:
    """Time [ns] carried by a serialized ``rosgraph_msgs/msg/Clock``."""
    sec, nsec = _Reader(data, "Clock").take(_STAMP)
    return sec * 1_000_000_000 + nsec


#: Bytes of the HMAC-SHA256 tag kept on each signed sample (the leading half, as RFC 2104
#: section 5 and NIST SP 800-107 permit): 128 bits, so a forger's chance per message is
#: 2^-128, and the frame_id stays 66 characters (token, sequence, tag in hex).
MAC_BYTES = 16
_MAC_FIELDS = struct.Struct("<Qqd")  # sequence, stamp [ns], value
_SEQ_HEX = 16
_TAG_HEX = 2 * MAC_BYTES


def sample_mac(key: bytes, prefix: bytes, seq: int, stamp_ns: int, value: float) -> bytes:
    """HMAC-SHA256 tag (truncated to :data:`MAC_BYTES`) of one sample: ``prefix`` (the
    stream's joint/field and the session token, :meth:`SignedValueCodec.prefix_of`), then the
    sequence number, the stamp [ns] and the value as little-endian u64, i64, f64."""
    data = prefix + _MAC_FIELDS.pack(seq, stamp_ns, value)
    return hmac.digest(key, data, "sha256")[:MAC_BYTES]


class SignedSample(NamedTuple):
    """A decoded signed sample: stamp [ns], value, the session token and sequence number from
    its frame_id, and whether its tag is valid (``ok``; False also for an unsigned frame)."""

    stamp_ns: int
    value: float
    token: str
    seq: int
    ok: bool


class SignedValueCodec:
    """:class:`JointValueCodec` whose ``frame_id`` carries a message authentication code.

    frame_id = ``<session token>:<sequence, 16 hex digits>:<tag, 32 hex digits>``, the tag
    :func:`sample_mac` over the stream (joint name and field), the token, the sequence, the
    stamp and the value. The message stays a standard ``sensor_msgs/JointState`` (logs,
    rosbags and Foxglove read it as before). ``key``: the stack's shared secret. Encoding
    numbers the messages from ``first_seq`` on (each call the next); decoding checks the tag
    only (the sequence rule is the receiver's, :class:`ehs_control.ros.auth.SequenceCheck`).
    """

    def __init__(
        self, name: str, field: str, key: bytes, token: str = "", first_seq: int = 0
    ) -> None:
        if not key:
            raise ValueError("a signed codec needs a key")
        self.key, self.token, self.seq = key, token, int(first_seq)
        self.stream = f"{name}/{field}\0".encode()
        frame = f"{token}:{'0' * _SEQ_HEX}:{'0' * _TAG_HEX}"
        self.plain = JointValueCodec(name, field, frame)
        self._buf = bytearray(self.plain.encode(0, 0.0))
        self._seq_at = 16 + len(token.encode()) + 1
        self._mac_at = self._seq_at + _SEQ_HEX + 1
        self._prefix = self.prefix_of(token)
        self._value_at = self.plain._off
        self._keyed = hmac.new(key, None, hashlib.sha256)  # copied per message (faster)
        self._fields = bytearray(self._prefix + bytes(_MAC_FIELDS.size))  # what the tag covers
        self._prefixes = {token: self._prefix}

    def tag(self, prefix: bytes, seq: int, stamp_ns: int, value: float) -> bytes:
        """:func:`sample_mac` with this codec's key."""
        mac = self._keyed.copy()
        mac.update(prefix)
        mac.update(_MAC_FIELDS.pack(seq, stamp_ns, value))
        return mac.digest()[:MAC_BYTES]

    def prefix_of(self, token: str) -> bytes:
        """The bytes the tag covers before the numbers: the stream, then the token."""
        return self.stream + token.encode()

    def with_frame(self, token: str) -> SignedValueCodec:
        """The same stream signed for session ``token``, continuing the sequence (as
        :meth:`JointValueCodec.with_frame` gives another frame_id)."""
        name, field = self.stream[:-1].decode().split("/")
        return SignedValueCodec(name, field, self.key, token, self.seq)

    def encode(self, stamp_ns: int, value: float) -> bytes:
        """Serialized JointState holding ``value`` at ``stamp_ns``, signed, next sequence."""
        seq = self.seq
        self.seq = seq + 1
        buf, fields = self._buf, self._fields
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        _STAMP.pack_into(buf, 4, sec, nsec)
        JointValueCodec._D.pack_into(buf, self._value_at, value)
        _MAC_FIELDS.pack_into(fields, len(fields) - _MAC_FIELDS.size, seq, stamp_ns, value)
        mac = self._keyed.copy()
        mac.update(fields)  # = self.tag(self._prefix, seq, stamp_ns, value), without copies
        buf[self._seq_at : self._seq_at + _SEQ_HEX] = b"%016x" % seq
        buf[self._mac_at : self._mac_at + _TAG_HEX] = binascii.hexlify(mac.digest()[:MAC_BYTES])
        return bytes(buf)

    def decode(self, data: bytes) -> SignedSample:
        """The sample and whether its tag is valid; raises :class:`WireError` when ``data``
        is no JointState for this stream (any valid one is read, any frame)."""
        stamp, value, frame = self.plain.decode_framed(data)
        token, seq, tag = _split_frame(frame)
        if tag is None:
            return SignedSample(stamp, value, token, seq, False)
        prefix = self._prefixes.get(token)
        if prefix is None:  # a session token seen first (kept for the few there are)
            prefix = self.prefix_of(token)
            if len(self._prefixes) < 16:
                self._prefixes[token] = prefix
        good = self.tag(prefix, seq, stamp, value)
        return SignedSample(stamp, value, token, seq, hmac.compare_digest(good, tag))


def _split_frame(frame: str) -> tuple[str, int, bytes | None]:
    """(token, sequence, tag) of a signed frame_id; (frame, -1, None) if it is not one."""
    n = len(frame) - _SEQ_HEX - _TAG_HEX - 2  # the token's length
    if n < 0 or frame[n] != ":" or frame[-_TAG_HEX - 1] != ":":
        return frame, -1, None
    try:
        return frame[:n], int(frame[n + 1 : n + 1 + _SEQ_HEX], 16), bytes.fromhex(frame[-_TAG_HEX:])
    except ValueError:
        return frame, -1, None
