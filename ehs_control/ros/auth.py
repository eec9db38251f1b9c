"""Authenticated actuator streams: the stack's shared key and the receiving side's checks.

The Fast DDS in the PyPI wheels is built without DDS-Security (docs/security.md), so the
actuator streams (``/ehs/angle``, ``/ehs/pump_voltage``) carry a message authentication code
in their ``frame_id`` (:class:`ehs_control.ros.wire.SignedValueCodec`), keyed by a secret the
stack's processes share through a file only their user can read:

- :func:`load_key`: the key file's rules (a regular file of this user, no group or other
  permission bits, at least :data:`MIN_KEY_BYTES` bytes as hex text); a clear
  :class:`ConfigError` naming the file otherwise.
- :func:`create_key`: a fresh key file (mode 0600, written whole before it appears).
- :func:`node_key`: what a node uses from its section's ``auth.*`` parameters: the given file,
  or the user's default key (:func:`default_key_path`, created on first use), or no key at all
  when ``auth.insecure`` is set.
- :class:`StreamReceiver`: decode, verify the tag and the increasing sequence (replays), count
  what it refuses; :class:`FailureAlarm`: a stream of refusals raises a diagnostic.
- The signed operator requests (arm, reset, e-stop release; docs/security.md "Arming and
  reset"): :class:`RequestSigner` (the client's side), :class:`RequestReceiver` (the node's:
  tag, freshness, replay), both over the text of a ``std_msgs/String``.

Pure: no rclpy.
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
import time
from collections import OrderedDict, deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from ehs_control.core.errors import ConfigError
from ehs_control.ros import wire

__all__ = [
    "FailureAlarm",
    "MIN_KEY_BYTES",
    "REQUEST_FRESH_S",
    "REQUEST_OPS",
    "Request",
    "RequestReceiver",
    "RequestSigner",
    "StreamReceiver",
    "create_key",
    "default_key_path",
    "load_key",
    "node_key",
    "sender",
]

#: Shortest key accepted [bytes] (128 bits); :func:`create_key` writes 32.
MIN_KEY_BYTES = 16
KEY_BYTES = 32
#: A stream of refused messages: at least this many within :data:`ALARM_WINDOW_S`.
ALARM_COUNT = 10
ALARM_WINDOW_S = 1.0


def default_key_path() -> Path:
    """``$XDG_CONFIG_HOME/ehs/stack.key`` (``~/.config/ehs/stack.key``): the key of the
    nodes started by hand (``ros2 run``) with no ``auth.key_file``."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "ehs" / "stack.key"


def create_key(path: Path) -> Path:
    """Write a fresh random key (hex text, mode 0600) at ``path`` unless one is there; its
    directory is created with mode 0700. The file appears complete (written to a temporary
    name, then linked), so a node starting at the same moment never reads half a key."""
    path = Path(path)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, (secrets.token_hex(KEY_BYTES) + "\n").encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    try:
        os.link(tmp, path)
    except FileExistsError:
        pass  # another process made it first: use theirs
    finally:
        tmp.unlink()
    return path


def load_key(path: Path) -> bytes:
    """The key in ``path``; :class:`ConfigError` naming the file unless it is a regular file
    owned by this user, without group/other permission bits (``chmod 600``), holding at
    least :data:`MIN_KEY_BYTES` bytes as hex text."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise ConfigError(f"auth.key_file {str(path)!r}: no such file") from None
    except OSError as err:
        raise ConfigError(f"auth.key_file {str(path)!r}: {err.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(f"auth.key_file {str(path)!r} is not a regular file")
        if info.st_uid != os.getuid():
            raise ConfigError(f"auth.key_file {str(path)!r} belongs to another user")
        if info.st_mode & 0o077:
            raise ConfigError(
                f"auth.key_file {str(path)!r} has mode {stat.S_IMODE(info.st_mode):04o}: "
                f"readable or writable by others; refused (chmod 600 {path})"
            )
        text = os.read(fd, 4096).decode(errors="replace").strip()
    finally:
        os.close(fd)
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ConfigError(f"auth.key_file {str(path)!r} does not hold a hex key") from None
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(
            f"auth.key_file {str(path)!r}: {len(key)} key bytes, at least {MIN_KEY_BYTES} needed"
        )
    return key


def node_key(section: Mapping[str, Any]) -> tuple[bytes | None, str]:
    """(key, where it came from) for a node's section: ``auth.insecure`` -> (None, ...);
    ``auth.key_file`` set -> that file (never created: a mistyped path must not make a key
    the other nodes do not share); empty -> :func:`default_key_path`, created if missing."""
    if section.get("auth.insecure", False):
        return None, "auth.insecure: unauthenticated actuator streams"
    given = str(section.get("auth.key_file", "") or "")
    path = Path(given).expanduser() if given else default_key_path()
    if not given and not path.exists():
        create_key(path)
    return load_key(path), str(path)


def sender(name: str, field: str, key: bytes | None, token: str = "") -> Any:
    """The encoder of one actuator stream: signed with ``key`` (sequence numbers from the
    system clock in ns, so a restarted sender continues above its predecessor), or plain
    (the token as frame_id) without one. Both have ``encode(stamp, value)`` and
    ``with_frame(token)`` (the same stream for another session token)."""
    if key is None:
        return wire.JointValueCodec(name, field, token)
    return wire.SignedValueCodec(name, field, key, token, time.time_ns())


class StreamReceiver:
    """The receiving side of one actuator stream: :meth:`take` returns (stamp, value, token)
    of a message to act on, or None for one to ignore, counted in :attr:`counters`:
    ``unauthenticated`` (no valid tag; ``key`` given), ``replayed`` (a valid tag, but a
    sequence number not above the last one of its session token). Without a key, the frame is
    the token and nothing is verified. Raises :class:`~ehs_control.ros.wire.WireError` for a
    message that is no JointState of the stream."""

    #: session tokens whose last sequence number is kept (the newest ones)
    SESSIONS = 8

    def __init__(self, name: str, field: str, key: bytes | None) -> None:
        self.codec = wire.SignedValueCodec(name, field, key) if key else None
        self.plain = wire.JointValueCodec(name, field)
        self.last_seq: OrderedDict[str, int] = OrderedDict()
        self.counters = {"unauthenticated": 0, "replayed": 0}

    def take(self, data: bytes) -> tuple[int, float, str] | None:
        if self.codec is None:
            taken = self.plain.decode_framed(data)
            if not self.plain.fits(data):  # the sender's frame: decoded at fixed offsets now on
                self.plain = self.plain.with_frame(taken[2])
            return taken
        s = self.codec.decode(data)
        if s.ok and not self.codec.plain.fits(data):
            self.codec = self.codec.with_frame(s.token)  # (as above)
        if not s.ok:
            self.counters["unauthenticated"] += 1
            return None
        last = self.last_seq.get(s.token, -1)
        if s.seq <= last:
            self.counters["replayed"] += 1
            return None
        self.last_seq[s.token] = s.seq
        self.last_seq.move_to_end(s.token)
        if len(self.last_seq) > self.SESSIONS:
            self.last_seq.popitem(last=False)
        return s.stamp_ns, s.value, s.token

    @property
    def refused(self) -> int:
        """Messages refused so far (unauthenticated + replayed)."""
        return self.counters["unauthenticated"] + self.counters["replayed"]


class FailureAlarm:
    """A stream of refused messages: :meth:`__call__` (with the receiver's running total of
    refusals) is True when at least :data:`ALARM_COUNT` were refused since the call
    :data:`ALARM_WINDOW_S` or more ago (monotonic clock; the first baseline is 0 at
    creation), so a stray message raises nothing. :attr:`raised` counts the rising edges."""

    def __init__(self, count: int = ALARM_COUNT, window_s: float = ALARM_WINDOW_S) -> None:
        self.count, self.window_s = count, window_s
        self.marks: deque[tuple[float, int]] = deque([(time.monotonic(), 0)])
        self.raised = 0
        self.active = False

    def __call__(self, total: int, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        self.marks.append((now, total))
        while len(self.marks) > 1 and self.marks[1][0] <= now - self.window_s:
            self.marks.popleft()
        active = total - self.marks[0][1] >= self.count
        if active and not self.active:
            self.raised += 1
        self.active = active
        return active


#: Operations of the signed request channel: the ones that let the pump move again. Stopping
#: (disarm, e-stop engage) needs no request: it stays open to anyone.
REQUEST_OPS = ("arm", "reset", "estop_release")
#: A request stamped further than this from the receiving node's system clock is refused as
#: stale (or from the future) [s]; within it, each (client nonce, sequence) acts at most once.
REQUEST_FRESH_S = 10.0
#: Bytes of the HMAC-SHA256 tag kept (as for the streams: 128 bits, RFC 2104 section 5).
TAG_BYTES = 16
_VERSION = "ehs1"


class Request(NamedTuple):
    """One verified request: operation, the client's nonce and sequence, its stamp [ns]."""

    op: str
    nonce: str
    seq: int
    stamp_ns: int


def _tag(key: bytes | None, kind: str, target: str, fields: tuple[str, ...]) -> str:
    """HMAC-SHA256(key, kind NUL target NUL field NUL ...)[:TAG_BYTES] as hex; ``-`` without
    a key. ``target`` is the resolved request topic (``/plant/request``), so a request for one
    node means nothing to another."""
    if key is None:
        return "-"
    text = "\0".join((kind, target, *fields)).encode()
    return hmac.digest(key, text, "sha256")[:TAG_BYTES].hex()


class RequestSigner:
    """The client's side of one node's request channel (``target`` = its resolved
    ``~/request`` topic): :meth:`request` signs ``op`` with a fresh sequence number under
    this client's random nonce; :meth:`answer` verifies the node's signed answer.

    Request text: ``ehs1 <op> <nonce> <seq> <stamp_ns> <tag>``; answer text:
    ``ehs1 <op> <nonce> <seq> <ok 0|1> <tag> <message>``. The tags cover every field and the
    target (:func:`_tag`)."""

    def __init__(self, key: bytes | None, target: str) -> None:
        self.key, self.target = key, target
        self.nonce = secrets.token_hex(8)
        self.seq = 0

    def request(self, op: str, stamp_ns: int | None = None) -> tuple[int, str]:
        """(sequence number, text) of a new request for ``op``; stamped now by default."""
        self.seq += 1
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        fields = (op, self.nonce, str(self.seq), str(stamp))
        return self.seq, " ".join(
            (_VERSION, *fields, _tag(self.key, "request", self.target, fields))
        )

    def answer(self, text: str) -> tuple[str, int, bool, str] | None:
        """(op, seq, ok, message) of an answer to this client, or None (another client's, or
        without a valid tag)."""
        parts = text.split(" ", 6)
        if len(parts) < 6 or parts[0] != _VERSION or parts[2] != self.nonce:
            return None
        _, op, nonce, seq, ok, tag = parts[:6]
        message = parts[6] if len(parts) > 6 else ""
        want = _tag(self.key, "answer", self.target, (op, nonce, seq, ok, message))
        if not hmac.compare_digest(tag, want) or not seq.isdigit() or ok not in ("0", "1"):
            return None
        return op, int(seq), ok == "1", message


class RequestReceiver:
    """The node's side of its request channel: :meth:`take` returns the :class:`Request` to
    act on, or None for one refused and counted in :attr:`counters`: ``malformed`` (not a
    request text), ``unauthenticated`` (no valid tag), ``stale`` (stamped more than
    ``fresh_s`` from the receiving clock), ``replayed`` (a sequence number of its nonce not
    above the last one taken). A captured request is thus refused both within the window
    (its sequence) and after it (its stamp). Without a key, nothing is verified."""

    #: client nonces whose last sequence number is kept (only key holders create entries)
    CLIENTS = 1024

    def __init__(self, target: str, key: bytes | None, fresh_s: float = REQUEST_FRESH_S) -> None:
        self.target, self.key = target, key
        self.fresh_ns = int(fresh_s * 1e9)
        self.last_seq: OrderedDict[str, int] = OrderedDict()
        self.counters = {"malformed": 0, "unauthenticated": 0, "stale": 0, "replayed": 0}

    def take(self, text: str, now_ns: int | None = None) -> Request | None:
        parts = text.split(" ")
        if len(parts) != 6 or parts[0] != _VERSION or not (parts[3] + parts[4]).isdigit():
            self.counters["malformed"] += 1
            return None
        op, nonce, seq, stamp, tag = parts[1:]
        if self.key is not None:
            want = _tag(self.key, "request", self.target, (op, nonce, seq, stamp))
            if not hmac.compare_digest(tag, want):
                self.counters["unauthenticated"] += 1
                return None
        now = time.time_ns() if now_ns is None else now_ns
        if abs(now - int(stamp)) > self.fresh_ns:
            self.counters["stale"] += 1
            return None
        if int(seq) <= self.last_seq.get(nonce, 0):
            self.counters["replayed"] += 1
            return None
        self.last_seq[nonce] = int(seq)
        self.last_seq.move_to_end(nonce)
        if len(self.last_seq) > self.CLIENTS:
            self.last_seq.popitem(last=False)
        return Request(op, nonce, int(seq), int(stamp))

    def answer(self, request: Request, ok: bool, message: str) -> str:
        """The signed answer text to ``request``."""
        fields = (request.op, request.nonce, str(request.seq), "1" if ok else "0", message)
        tag = _tag(self.key, "answer", self.target, fields)
        return " ".join((_VERSION, *fields[:4], tag, message))

    @property
    def refused(self) -> int:
        """Requests refused so far (every counter)."""
        return sum(self.counters.values())
