"""Reading MCAP logs, whole or damaged, without a traceback.

The data section is read record by record (MCAP records are an opcode byte and a u64 length).
A record that cannot be read is skipped and reading goes on after it:

- a chunk whose content does not decompress or fails its CRC is skipped by its length;
- where a record header is garbage (invalid opcode, impossible length), reading resumes at the
  next chunk the summary's chunk index lists (when the footer and summary are intact, which
  also gives the messages lost, from the message index records), or else at the next place that
  holds a plausible chunk record whose content decompresses and passes its CRC;
- a file without footer (its writer was killed) reads up to its last complete chunk;
- bytes after the footer's closing magic are reported, the data is used.

Opcode 0x00 and the reserved 0x10-0x7F mark garbage; private records (0x80-0xFF) are skipped.
The file is memory-mapped; records are parsed by ``mcap``'s record classes, except the messages
inside chunks: a compiled scan finds them, and each topic keeps them as columns (times, and
where each payload lies in its chunk's content: :class:`MessageList`), so reading a million
messages costs no Python object per message; the columns' decoders (``ehs_control.ros.wire``)
take a topic's payloads as one array.

Every unreadable region is a :class:`Damage` in :attr:`LogData.damage`; it and every other
problem is described in :attr:`LogData.problems`, in words that name the file, the byte offset
and what was wrong. The tools print these and go on with what was read.
"""

from __future__ import annotations

import io
import mmap
import struct
import zlib
from bisect import bisect_left, bisect_right
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.jit import njit
from ehs_control.ros.contract import canonical

__all__ = [
    "Damage",
    "LogData",
    "LogError",
    "LogMessage",
    "MessageList",
    "describe_problems",
    "iter_log",
    "qos_of",
    "read_log",
]

_MAGIC = b"\x89MCAP0\r\n"
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
#: a Message record: opcode, length, channel id, sequence, log time, publish time, then data
_MESSAGE = struct.Struct("<BQHIQQ")
_FOOTER_SIZE = 9 + 20  # opcode, length, summary start, summary offset start, summary CRC
#: a Chunk record's body before its compression name: start/end time, size, CRC, name length
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4
_MAX_COMPRESSION_NAME = 16


class LogError(EhsError):
    """A log that cannot be read at all (not MCAP, missing, empty)."""


@dataclass(frozen=True)
class LogMessage:
    """One recorded message: serialized CDR bytes and its two times [ns of the run's clock]."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes


class MessageList(Sequence[LogMessage]):
    """A topic's messages in file order, held as columns: per run of messages (one chunk's),
    the bytes they lie in, each payload's start and end there, the log and publish times.
    Behaves as a list of :class:`LogMessage` (made on access); :meth:`log_times` and
    :meth:`fixed_rows` give the columns without making them."""

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self._parts: list[tuple[bytes, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._ends: list[int] = []  # cumulative message counts after each part
        self._n = 0

    def extend_columns(
        self,
        buf: bytes,
        starts: np.ndarray,
        ends: np.ndarray,
        log_times: np.ndarray,
        publish_times: np.ndarray,
    ) -> None:
        """Append the messages whose payloads are ``buf[starts[i]:ends[i]]``."""
        if starts.size:
            self._parts.append((buf, starts, ends, log_times, publish_times))
            self._n += int(starts.size)
            self._ends.append(self._n)

    def __len__(self) -> int:
        return self._n

    def _message(self, part: int, i: int) -> LogMessage:
        buf, starts, ends, log_t, pub_t = self._parts[part]
        return LogMessage(self.topic, int(log_t[i]), int(pub_t[i]), bytes(buf[starts[i] : ends[i]]))

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(self._n))]
        i = int(index) + (self._n if index < 0 else 0)
        if not 0 <= i < self._n:
            raise IndexError(f"message {index} of {self._n}")
        part = bisect_right(self._ends, i)
        return self._message(part, i - (self._ends[part - 1] if part else 0))

    def __iter__(self) -> Iterator[LogMessage]:
        for part, (_, starts, *_rest) in enumerate(self._parts):
            for i in range(starts.size):
                yield self._message(part, i)

    def log_times(self) -> np.ndarray:
        """Every message's log time [ns], uint64 (MCAP's)."""
        return _cat([p[3] for p in self._parts], np.uint64)

    def fixed_rows(self) -> np.ndarray | None:
        """Every payload as a row of one (n, L) uint8 array if all are L bytes long, else None
        (the bulk decoders' input)."""
        if not self._parts:
            return None
        size = int(self._parts[0][2][0] - self._parts[0][1][0])
        rows = []
        for buf, starts, ends, _, _ in self._parts:
            if np.any(ends - starts != size):
                return None
            rows.append(np.frombuffer(buf, np.uint8)[starts[:, None] + np.arange(size)])
        return _cat(rows, np.uint8)


def _cat(arrays: list[np.ndarray], dtype: Any) -> np.ndarray:
    if not arrays:
        return np.zeros(0, dtype=dtype)
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


@dataclass(frozen=True)
class Damage:
    """An unreadable region of a log: ``start`` (the record that failed) to ``end`` (where
    reading went on, or the end of the file) [byte offsets]."""

    start: int
    end: int
    #: ``chunk`` or ``record``
    what: str
    cause: str
    #: messages in the region, from the file's index (None: unknown, no usable index)
    lost: int | None = None

    def describe(self, path: Path, size: int) -> str:
        lost = (
            "messages lost: unknown"
            if self.lost is None
            else f"{self.lost:,} messages lost"
            if self.lost
            else "no message lost"
        )
        to = "the end of the file" if self.end >= size else f"byte {self.end:,}"
        return (
            f"{path}: {self.what} at byte {self.start:,}: {self.cause}; unreadable from about "
            f"byte {self.start:,} to {to} ({lost})"
        )


@dataclass
class LogData:
    """What could be read from a log."""

    path: Path
    #: topic -> message type (``pkg/msg/Type``)
    types: dict[str, str] = field(default_factory=dict)
    #: topic -> the channel's metadata (``offered_qos_profiles``)
    channel_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: topic -> messages in file order
    messages: dict[str, MessageList] = field(default_factory=dict)
    #: metadata records by name (``rosbag2``, ``ehs_run``)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    profile: str = ""
    #: the file ended properly (footer read): it was closed by its writer
    complete: bool = False
    problems: list[str] = field(default_factory=list)
    #: the unreadable regions, in file order (each is also in ``problems``)
    damage: list[Damage] = field(default_factory=list)
    #: the namespace of the stack that wrote it; its contract topics are keyed by their names
    #: in the root namespace (``/ehs1/ehs/angle`` is read as ``/ehs/angle``)
    namespace: str = "/"

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, ()))

    def counts(self) -> dict[str, int]:
        return {t: len(m) for t, m in self.messages.items()}


class _Bad(Exception):
    """A record that cannot be read; the message says why."""


def _parse(cls: Any, body: bytes) -> Any:
    """``cls`` (an mcap record class) read from its record body."""
    from mcap.data_stream import ReadDataStream

    try:
        return cls.read(ReadDataStream(io.BytesIO(body)))
    except Exception as err:  # noqa: BLE001 - garbage fields fail in many ways
        raise _Bad(f"malformed {cls.__name__} record ({type(err).__name__}: {err})") from None


#: a topic's messages of one run of records: topic, the bytes, payload starts and ends, log
#: and publish times, each message's place among the run's records
_Columns = tuple[str, bytes, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

_SCAN_ERRORS = {
    1: "its content ends inside a record header",
    2: "a Message record in its content is cut or too short",
    3: "a record in its content runs past the content's end",
}


@njit(cache=True)
def _scan_records(c: np.ndarray) -> tuple:
    """The records of a chunk's content ``c`` (uint8): per record its opcode, body start and
    end; for a Message record the body is its payload (after channel id, sequence and the two
    times, which come out as columns). Stops at the first record that cannot be read; the last
    item is why (0: none; see ``_SCAN_ERRORS``)."""
    n = c.size
    cap = n // 9 + 1
    ops = np.zeros(cap, np.uint8)
    starts = np.zeros(cap, np.int64)
    ends = np.zeros(cap, np.int64)
    chan = np.zeros(cap, np.int64)
    log_t = np.zeros(cap, np.int64)
    pub_t = np.zeros(cap, np.int64)
    k = 0
    p = 0
    err = 0
    while p < n:
        op = c[p]
        head = 31 if op == 0x05 else 9
        if p + head > n:
            err = 1
            break
        length = 0
        for b in range(8):
            length |= np.int64(c[p + 1 + b]) << (8 * b)
        if length < 0 or length > n - p - 9:  # (so the end below is <= n, without overflow)
            err = 2 if op == 0x05 else 3
            break
        end = p + 9 + length
        if op == 0x05:
            if length < 22:
                err = 2
                break
            ch = 0
            for b in range(2):
                ch |= np.int64(c[p + 9 + b]) << (8 * b)
            lt = 0
            pt = 0
            for b in range(8):
                lt |= np.int64(c[p + 15 + b]) << (8 * b)
                pt |= np.int64(c[p + 23 + b]) << (8 * b)
            chan[k], log_t[k], pub_t[k] = ch, lt, pt
            starts[k] = p + 31
        else:
            starts[k] = p + 9
        ops[k] = op
        ends[k] = end
        k += 1
        p = end
    return ops[:k], starts[:k], ends[:k], chan[:k], log_t[:k], pub_t[:k], err  # (times: u64 bits)


class _Scan:
    """One pass over a mapped MCAP file, filling a :class:`LogData`."""

    def __init__(self, m: mmap.mmap, data: LogData) -> None:
        self.m, self.data, self.size = m, data, len(m)
        self.channels: dict[int, str] = {}
        self.schemas: dict[int, str] = {}
        self.limit = self.size  # where the data section ends (summary or footer start)
        self.footer_at: int | None = None
        #: offset -> the ChunkIndex record, sorted offsets (empty without a usable summary)
        self.index: dict[int, Any] = {}
        self.offsets: list[int] = []
        self.metadata_index: list[Any] = []
        self.orphans = 0  # messages on channels whose Channel record was lost
        self.pending: list[_Columns] = []  # what a run of records gave before a bad record
        from mcap.stream_reader import lz4, zstandard  # None where not installed

        #: compression name -> (data, uncompressed size) -> content
        self.decompress: dict[str, Any] = {"": lambda data, size: data}
        if zstandard is not None:
            dctx = zstandard.ZstdDecompressor()
            self.decompress["zstd"] = lambda data, size: dctx.decompress(data, size)
        if lz4 is not None:
            self.decompress["lz4"] = lambda data, size: lz4.decompress(data)

    def problem(self, text: str) -> None:
        self.data.problems.append(f"{self.data.path}: {text}")

    # -- the end of the file: footer, summary -------------------------------------------------

    def _is_footer(self, pos: int) -> bool:
        m = self.m
        return (
            8 <= pos
            and pos + _FOOTER_SIZE + 8 <= self.size
            and m[pos] == 0x02
            and _U64.unpack_from(m, pos + 1)[0] == 20
            and m[pos + _FOOTER_SIZE : pos + _FOOTER_SIZE + 8] == _MAGIC
        )

    def read_end(self) -> None:
        """Find the footer (reporting bytes after its magic) and read the summary."""
        from mcap.records import Footer

        pos = self.size - _FOOTER_SIZE - 8
        if not self._is_footer(pos):
            magic = self.m.find(_MAGIC, 8)
            while magic != -1 and not self._is_footer(magic - _FOOTER_SIZE):
                magic = self.m.find(_MAGIC, magic + 1)
            if magic == -1:
                return
            pos = magic - _FOOTER_SIZE
            extra = self.size - magic - 8
            self.problem(
                f"{extra:,} bytes of garbage after the end magic at byte {magic:,} (ignored; "
                "the data is usable)"
            )
        self.footer_at = self.limit = pos
        self.data.complete = True
        footer = _parse(Footer, self.m[pos + 9 : pos + _FOOTER_SIZE])
        if footer.summary_start:
            self._read_summary(footer, pos)

    def _read_summary(self, footer: Any, pos: int) -> None:
        """The summary of the footer at ``pos``: definitions, chunk and metadata indexes."""
        from mcap.records import Channel, ChunkIndex, MetadataIndex, Schema
        from mcap.stream_reader import StreamReader

        start = footer.summary_start
        where = f"summary section at byte {start:,}"
        if not 8 <= start <= pos:
            self.problem(f"the footer gives a summary start ({start:,}) outside the file: ignored")
            return
        if footer.summary_crc:
            crc = zlib.crc32(self.m[start : pos + 9 + 16])
            if crc != footer.summary_crc:
                self.problem(f"{where}: CRC mismatch; not used (the data is read without index)")
                return
        index, meta, channels = [], [], []
        try:
            body = io.BytesIO(self.m[start : pos + _FOOTER_SIZE + 8])
            for record in StreamReader(body, skip_magic=True).records:
                if isinstance(record, ChunkIndex):
                    index.append(record)
                elif isinstance(record, MetadataIndex):
                    meta.append(record)
                elif isinstance(record, Schema):
                    self.schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels.append(record)
        except Exception as err:  # noqa: BLE001 - a damaged summary is not used
            self.problem(f"{where}: unreadable ({type(err).__name__}: {err}); not used")
            return
        for channel in channels:
            self._channel(channel)
        self.limit = start
        self.index = {ci.chunk_start_offset: ci for ci in index}
        self.offsets = sorted(self.index)
        self.metadata_index = meta

    # -- records -------------------------------------------------------------------------------

    def _channel(self, record: Any) -> None:
        data = self.data
        topic, namespace = canonical(record.topic)  # a namespaced stack's log reads the same
        if namespace != "/":
            data.namespace = namespace
        self.channels[record.id] = topic
        data.channel_metadata[topic] = dict(record.metadata)
        data.types[topic] = self.schemas.get(record.schema_id, "")
        data.messages.setdefault(topic, MessageList(topic))

    def _definition(self, opcode: int, body: bytes) -> None:
        """A Schema or Channel record."""
        from mcap.records import Channel, Schema

        if opcode == 0x03:
            schema = _parse(Schema, body)
            self.schemas[schema.id] = schema.name
        else:
            self._channel(_parse(Channel, body))

    def _header_problem(self, pos: int) -> str | None:
        """Why the record header at ``pos`` cannot be trusted, or None."""
        m = self.m
        if pos + 9 > self.limit:
            return f"only {self.limit - pos} bytes left, less than a record header"
        opcode, length = m[pos], _U64.unpack_from(m, pos + 1)[0]
        end = pos + 9 + length
        indexed = self.index.get(pos)
        if opcode == 0 or 0x10 <= opcode < 0x80:  # 0x80.. are private records: skipped
            return f"invalid opcode 0x{opcode:02x}"
        if end > self.limit:
            place = "file" if self.footer_at is None else "data section"
            return f"claims {length:,} bytes, past the end of the {place} at byte {self.limit:,}"
        if indexed is not None and (opcode != 0x06 or indexed.chunk_length != 9 + length):
            return (
                f"opcode 0x{opcode:02x}, length {length:,} where the index lists a chunk of "
                f"{indexed.chunk_length - 9:,} bytes"
            )
        nxt = bisect_right(self.offsets, pos)
        if nxt < len(self.offsets) and end > self.offsets[nxt]:
            return f"its length ({length:,}) runs over the chunk at byte {self.offsets[nxt]:,}"
        if (opcode == 0x0F and length < 4) or (opcode == 0x02 and length != 20):
            return f"opcode 0x{opcode:02x} with a length of {length}"
        return None

    def _chunk_end(self, pos: int) -> int:
        """The end of the chunk record at ``pos`` if its fields are consistent, else 0."""
        m, limit = self.m, self.limit
        if pos + 9 + _CHUNK_FIXED + 8 > limit or m[pos] != 0x06:
            return 0
        length = _U64.unpack_from(m, pos + 1)[0]
        name = _U32.unpack_from(m, pos + 9 + _CHUNK_FIXED - 4)[0]
        if pos + 9 + length > limit or name > _MAX_COMPRESSION_NAME:
            return 0
        if _CHUNK_FIXED + name + 8 > length:
            return 0
        size = _U64.unpack_from(m, pos + 9 + _CHUNK_FIXED + name)[0]
        return pos + 9 + length if _CHUNK_FIXED + name + 8 + size <= length else 0

    def _content(self, pos: int, end: int) -> bytes:
        """The decompressed, CRC-checked content of the chunk record at ``pos``."""
        from mcap.records import Chunk

        if not self._chunk_end(pos):
            raise _Bad("its header fields are inconsistent")
        chunk = _parse(Chunk, self.m[pos + 9 : end])
        decompress = self.decompress.get(chunk.compression)
        if decompress is None:
            raise _Bad(f"compression {chunk.compression!r} is not supported here")
        try:
            out = decompress(chunk.data, chunk.uncompressed_size)
        except Exception as err:  # noqa: BLE001 - zstd.ZstdError, lz4's RuntimeError
            raise _Bad(f"{chunk.compression} frame corrupt ({err})") from None
        if len(out) != chunk.uncompressed_size:
            raise _Bad(
                f"decompresses to {len(out):,} bytes, not the {chunk.uncompressed_size:,} its "
                "header gives"
            )
        if chunk.uncompressed_crc and zlib.crc32(out) != chunk.uncompressed_crc:
            raise _Bad(
                f"CRC mismatch (stored 0x{chunk.uncompressed_crc:08x}, content "
                f"0x{zlib.crc32(out):08x})"
            )
        return out

    def _records(self, content: bytes, wanted: set[str] | None) -> list[_Columns]:
        """The messages of a run of records (a chunk's content) as columns per topic, in
        order, registering definitions on the way (:func:`_scan_records` finds the records).
        A record that cannot be read raises :class:`_Bad` after what comes before it is
        returned in ``self.pending``."""
        ops, starts, ends, chan, log_t, pub_t, err = _scan_records(np.frombuffer(content, np.uint8))
        log_t, pub_t = log_t.view(np.uint64), pub_t.view(np.uint64)  # MCAP times are u64
        out: list[_Columns] = []
        others = np.flatnonzero(ops != 0x05)
        # each run of messages between two definitions goes out on the channels known then
        bounds = [*others.tolist(), ops.size]
        lo = 0
        for b in bounds:
            if b > lo:
                self._message_columns(content, lo, b, starts, ends, chan, log_t, pub_t, wanted, out)
            if b < ops.size and ops[b] in (0x03, 0x04):
                try:
                    self._definition(int(ops[b]), content[starts[b] : ends[b]])
                except _Bad:
                    self.pending = out
                    raise
            lo = b + 1
        if err:
            self.pending = out
            raise _Bad(_SCAN_ERRORS[err])
        return out

    def _message_columns(
        self, content: bytes, lo: int, hi: int, starts: np.ndarray, ends: np.ndarray,
        chan: np.ndarray, log_t: np.ndarray, pub_t: np.ndarray, wanted: set[str] | None,
        out: list[_Columns],
    ) -> None:  # fmt: skip
        """Records [lo, hi) (all messages) as columns per topic, each in file order (several
        channels of one topic, as a namespaced stack's log read as the root's, merge);
        orphans counted."""
        c = chan[lo:hi]
        by_topic: dict[str, list[int]] = {}
        for cid in np.unique(c).tolist():
            topic = self.channels.get(cid)
            if topic is None:
                self.orphans += int(np.count_nonzero(c == cid))
            elif wanted is None or topic in wanted:
                by_topic.setdefault(topic, []).append(cid)
        for topic, cids in by_topic.items():
            mask = c == cids[0] if len(cids) == 1 else np.isin(c, cids)
            pick = np.flatnonzero(mask) + lo
            out.append((topic, content, starts[pick], ends[pick], log_t[pick], pub_t[pick], pick))

    # -- resynchronisation and damage ----------------------------------------------------------

    def _resync(self, pos: int) -> int:
        """Where reading goes on after damage at ``pos``: the next indexed chunk, else the next
        plausible chunk that reads whole, else the end of the data section."""
        if self.index:
            nxt = bisect_right(self.offsets, pos)
            return self.offsets[nxt] if nxt < len(self.offsets) else self.limit
        p = pos
        while (p := self.m.find(b"\x06", p + 1, self.limit)) != -1:
            end = self._chunk_end(p)
            if end:
                try:
                    self._content(p, end)
                    return p
                except _Bad:
                    pass
        return self.limit

    def _lost(self, start: int, end: int) -> int | None:
        """Messages of the indexed chunks that start in [start, end), from their message index
        records (None without index or if one is unreadable)."""
        if not self.index:
            return None
        m, total = self.m, 0
        for off in self.offsets[bisect_left(self.offsets, start) :]:
            if off >= end:
                break
            for at in self.index[off].message_index_offsets.values():
                if at + 15 > self.size or m[at] != 0x07:
                    return None
                total += _U32.unpack_from(m, at + 11)[0] // 16
        return total

    def _damage(self, pos: int, end: int | None, cause: str) -> int:
        """Record the damage of the record at ``pos``; returns where reading goes on (``end``,
        the record's end, if its length can be trusted)."""
        resume = end if end is not None else self._resync(pos)
        m, size = self.m, self.size
        what = "chunk" if pos in self.index or m[pos] == 0x06 else "record"
        cut = pos + 9 > size or pos + 9 + _U64.unpack_from(m, pos + 1)[0] > size
        if end is None and cut and resume >= size and self.footer_at is None:
            cause = f"truncated at byte {size:,} (end of file) inside it: the writer did not finish"
        damage = Damage(pos, resume, what, cause, self._lost(pos, resume))
        self.data.damage.append(damage)
        self.data.problems.append(damage.describe(self.data.path, size))
        return resume

    # -- the pass ------------------------------------------------------------------------------

    def batches(self, wanted: set[str] | None) -> Iterator[list[_Columns]]:
        """Every readable message in file order, a run of records (a chunk) at a time, as
        columns per topic; fills in the rest of ``data`` on the way."""
        from mcap.records import DataEnd, Header, Metadata

        m, data, pos, data_end = self.m, self.data, 8, None
        while pos < self.limit:
            cause = self._header_problem(pos)
            if cause is not None:
                pos = self._damage(pos, None, cause)
                continue
            opcode = m[pos]
            end = pos + 9 + _U64.unpack_from(m, pos + 1)[0]
            try:
                if opcode == 0x06:
                    yield self._records(self._content(pos, end), wanted)
                elif opcode in (0x03, 0x04, 0x05):  # outside chunks
                    yield self._records(m[pos:end], wanted)
                elif opcode == 0x0C:
                    meta = _parse(Metadata, m[pos + 9 : end])
                    data.metadata[meta.name] = dict(meta.metadata)
                elif opcode == 0x01:
                    data.profile = _parse(Header, m[pos + 9 : end]).profile
                elif opcode == 0x0F:
                    data_end = (pos, _parse(DataEnd, m[pos + 9 : end]).data_section_crc)
                    break
                elif opcode == 0x02:
                    break
            except _Bad as bad:
                if self.pending:  # the messages before the bad record stay
                    yield self.pending
                    self.pending = []
                self._damage(pos, end, str(bad))
            pos = end
        self._finish(pos, data_end)

    def _finish(self, pos: int, data_end: tuple[int, int] | None) -> None:
        """Problems found at the end: metadata only the index reaches, the data section CRC,
        messages without channel, a missing footer."""
        from mcap.records import Metadata

        m, data = self.m, self.data
        for entry in self.metadata_index:
            at, end = entry.offset, entry.offset + entry.length
            if entry.name not in data.metadata and end <= self.limit and m[at] == 0x0C:
                try:
                    meta = _parse(Metadata, m[at + 9 : end])
                    data.metadata[meta.name] = dict(meta.metadata)
                except _Bad:
                    pass
        if data_end is not None and data_end[1] and not data.damage:
            crc = zlib.crc32(m[: data_end[0]])
            if crc != data_end[1]:
                self.problem(
                    f"data section CRC mismatch (stored 0x{data_end[1]:08x}, content "
                    f"0x{crc:08x}): damage outside the chunks, which all read whole"
                )
        if self.orphans:
            self.problem(
                f"{self.orphans:,} messages on channels whose Channel record was lost: skipped"
            )
        if self.footer_at is None and not (data.damage and data.damage[-1].end >= self.size):
            if data_end is not None:
                self.problem(
                    f"no footer: the file is cut or damaged after its data section (at byte "
                    f"{data_end[0]:,}); all the data is read"
                )
            else:
                self.problem(
                    f"truncated at byte {pos:,}, between two records: no footer (the writer "
                    "did not finish the file); what comes before is used"
                )


def iter_log(
    path: str | Path, topics: Iterable[str] | None = None, data: LogData | None = None
) -> Iterator[LogMessage]:
    """Yield the messages of ``path`` in file order (only ``topics`` if given).

    Channel, schema and metadata records, and any problem met, are collected into ``data``
    (pass a :class:`LogData` to see them). Damaged parts are skipped (see the module's doc).
    """
    for batch in _batches(Path(path), topics, data if data is not None else LogData(Path(path))):
        if len(batch) == 1:
            topic, buf, starts, ends, log_t, pub_t, _ = batch[0]
            for i in range(starts.size):
                yield LogMessage(topic, int(log_t[i]), int(pub_t[i]), buf[starts[i] : ends[i]])
            continue
        # the topics' columns interleaved back into file order
        which = np.concatenate([np.full(c[2].size, j) for j, c in enumerate(batch)])
        row = np.concatenate([np.arange(c[2].size) for c in batch])
        order = np.argsort(np.concatenate([c[6] for c in batch]), kind="stable")
        for j, i in zip(which[order].tolist(), row[order].tolist(), strict=True):
            topic, buf, starts, ends, log_t, pub_t, _ = batch[j]
            yield LogMessage(topic, int(log_t[i]), int(pub_t[i]), buf[starts[i] : ends[i]])


def _batches(path: Path, topics: Iterable[str] | None, data: LogData) -> Iterator[list[_Columns]]:
    """The pass over ``path`` (see :meth:`_Scan.batches`)."""
    wanted = None if topics is None else set(topics)
    try:
        stream = path.open("rb")
    except OSError as err:
        raise LogError(f"cannot open {path}: {err.strerror}") from err
    with stream:
        head = stream.read(8)
        if len(head) < 8 or not head.startswith(b"\x89MCAP"):
            raise LogError(f"{path} is not an MCAP file (it does not start with the MCAP magic)")
        with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as m:
            scan = _Scan(m, data)
            scan.read_end()
            yield from scan.batches(wanted)


def read_log(path: str | Path, topics: Iterable[str] | None = None) -> LogData:
    """All messages of ``path`` (only ``topics`` if given), grouped by topic.

    Raises :class:`LogError` only if the file is not MCAP at all; damage later in the file is
    reported in :attr:`LogData.problems`.
    """
    data = LogData(Path(path))
    for batch in _batches(Path(path), topics, data):
        for topic, buf, starts, ends, log_t, pub_t, _ in batch:
            messages = data.messages.setdefault(topic, MessageList(topic))
            messages.extend_columns(buf, starts, ends, log_t, pub_t)
    if not any(data.messages.values()):
        if data.problems:
            raise LogError("; ".join(data.problems) + " (no message could be read)")
    return data


def describe_problems(data: LogData) -> list[str]:
    """The problems as lines for a user, plus what was read despite them."""
    if not data.problems:
        return []
    counts = ", ".join(f"{t} {n}" for t, n in data.counts().items() if n)
    return [*data.problems, f"{data.path}: read {counts or 'no messages'}"]


def qos_of(data: LogData, topic: str) -> dict[str, Any]:
    """The first offered QoS profile recorded for ``topic`` (rosbag2's YAML), as a dict."""
    import yaml

    text = data.channel_metadata.get(topic, {}).get("offered_qos_profiles", "")
    try:
        profiles = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        profiles = None
    if isinstance(profiles, list) and profiles and isinstance(profiles[0], dict):
        return profiles[0]
    return {}
