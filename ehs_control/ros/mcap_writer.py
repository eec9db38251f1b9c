"""An MCAP writer that takes messages one at a time or as whole columns, without a Python call
per message for the latter.

It writes the layout of ``mcap.writer.Writer`` (mcap 1.6) as :class:`ehs_control.ros.bag.BagWriter`
configures it, byte for byte (``test/sim/test_mcap_writer.py`` compares the two files): header;
schemas and channels in the first chunk; zstd chunks of ``chunk_size`` bytes (a chunk is closed
after the message that takes it past ``chunk_size``), each followed by one message index per
channel in the order the channels first appear in it; metadata records between chunks; data end;
a summary of schemas, channels, statistics, chunk indexes and metadata indexes with their
summary offsets; a footer with the summary's CRC. The few records that are not messages are
written with ``mcap.records``; messages and message indexes are packed here:

- :meth:`McapWriter.add_message`: one message (what a recorder hands over);
- :meth:`McapWriter.add_columns`: many, given as columns of equal-length payloads (one per topic:
  a 2-D ``uint8`` array of serialized messages and their log times), merged in time order; the
  records are packed by a compiled loop and each chunk is compressed once.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Sequence
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from ehs_control.core.jit import njit

__all__ = ["McapWriter", "warm_up"]

MAGIC = b"\x89MCAP0\r\n"
#: bytes of a message record before its payload: opcode u8, length u64, channel u16,
#: sequence u32, log time u64, publish time u64
MESSAGE_HEAD = 1 + 8 + 2 + 4 + 8 + 8
_MSG_HEAD = struct.Struct("<BQHIQQ")


@njit(cache=True, nogil=True)
def _put(out: np.ndarray, p: int, value: int, nbytes: int) -> None:
    for b in range(nbytes):
        out[p + b] = (value >> (8 * b)) & 0xFF


@njit(cache=True, nogil=True)  # (nogil: a writer thread packs while others run)
def _pack_messages(
    out: np.ndarray,
    start: int,
    channel: np.ndarray,
    sequence: np.ndarray,
    log_time: np.ndarray,
    publish_time: np.ndarray,
    pool: np.ndarray,
    src: np.ndarray,
    length: np.ndarray,
) -> None:
    """Message records of messages 0..n-1 into ``out`` from byte ``start`` on: payload i is
    ``pool[src[i] : src[i] + length[i]]``."""
    p = start
    for i in range(channel.size):
        n = length[i]
        out[p] = 0x05
        _put(out, p + 1, MESSAGE_HEAD - 9 + n, 8)
        _put(out, p + 9, channel[i], 2)
        _put(out, p + 11, sequence[i], 4)
        _put(out, p + 15, log_time[i], 8)
        _put(out, p + 23, publish_time[i], 8)
        s = src[i]
        q = p + MESSAGE_HEAD
        out[q : q + n] = pool[s : s + n]  # (a slice copies 3x faster than a byte loop)
        p = q + n


def warm_up() -> None:
    """Load (or compile, the first time) the packing kernel now: a process that will write
    columns under a deadline, or at idle priority (the executive's streamer), pays it before."""
    one = np.zeros(1, np.int64)
    _pack_messages(np.zeros(MESSAGE_HEAD + 1, np.uint8), 0, one, one, one, one,
                   np.zeros(1, np.uint8), one, np.ones(1, np.int64))  # fmt: skip


class _Chunk:
    """The chunk in progress: its records (uncompressed) and per-channel index entries."""

    def __init__(self) -> None:
        self.parts: list[bytes | np.ndarray] = []
        self.count = 0
        self.messages = 0
        self.start_time = 0
        self.end_time = 0
        # channel id -> (log times, offsets) entries in order, channels in first-appearance
        # order; an entry is a pair of arrays (columns) or of lists (single messages, the
        # run in ``single`` that add_message appends to)
        self.index: dict[int, list[tuple[Any, Any]]] = {}
        self.single: dict[int, tuple[list[int], list[int]]] = {}

    def add(self, data: bytes | np.ndarray) -> None:
        self.parts.append(data)
        self.count += len(data)


class McapWriter:
    """Writes an MCAP file to ``stream`` (ros2 profile use: see :class:`BagWriter`); at
    ``level`` 3 the bytes are mcap's own writer's."""

    def __init__(self, stream: BinaryIO, chunk_size: int = 1 << 20, level: int = 3) -> None:
        self._stream = stream
        self._chunk_size = int(chunk_size)
        self._chunk = _Chunk()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._metadata_count = 0
        #: zstd level: 3 is mcap's (``zstandard.compress``'s default), 1 is twice as fast and as
        #: small on this stack's messages (measured: 209 MB of a 20 s run to 79.5 MB either way)
        self._compressor = zstandard.ZstdCompressor(level=level)

    # -- records that are not messages --------------------------------------------------------

    def start(self, profile: str = "", library: str = "") -> None:
        """Magic and header, handed to the OS at once: from here on the file is a readable
        (if unfinished) MCAP for anyone watching it."""
        self._stream.write(MAGIC)
        self._write_records(Header(profile, library))
        self._stream.flush()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema (in the chunk in progress, as mcap's writer does); returns its id."""
        sid = len(self._schemas) + 1
        self._schemas[sid] = schema = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._chunk.add(_record_bytes(schema))
        self._maybe_finish_chunk()
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        """A channel (in the chunk in progress); returns its id."""
        cid = len(self._channels) + 1
        self._channels[cid] = channel = Channel(
            id=cid,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata),
        )
        self._chunk.add(_record_bytes(channel))
        self._maybe_finish_chunk()
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record, written at once (before the chunk in progress, as mcap's does)."""
        offset = self._stream.tell()
        record = _record_bytes(Metadata(name=name, metadata=dict(data)))
        self._stream.write(record)
        self._metadata_count += 1
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    # -- messages ---------------------------------------------------------------------------

    def add_message(
        self, channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int
    ) -> None:
        """One message."""
        ch = self._chunk
        offset = ch.count
        ch.add(_MSG_HEAD.pack(0x05, MESSAGE_HEAD - 9 + len(data), channel_id, sequence,
                              log_time, publish_time) + data)  # fmt: skip
        single = self._chunk.single.get(channel_id)
        if single is None:
            single = self._chunk.single[channel_id] = ([], [])
            self._chunk.index.setdefault(channel_id, []).append(single)  # its place in order
        single[0].append(log_time)
        single[1].append(offset)
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        self._times(log_time, log_time, 1)
        self._maybe_finish_chunk()

    def add_columns(
        self,
        columns: Sequence[tuple[int, np.ndarray, np.ndarray]],
        first_sequence: int,
    ) -> int:
        """Messages given as columns ``(channel id, log times [ns] (k,), payloads (k, L) uint8)``,
        written in order of log time, a column's messages before those of later columns at the
        same time; publish time = log time; sequence numbers from ``first_sequence`` on.
        Returns the number written."""
        cols = [(cid, np.asarray(t, np.int64), np.asarray(p, np.uint8)) for cid, t, p in columns]
        cols = [c for c in cols if c[1].size]
        if not cols:
            return 0
        times = np.concatenate([t for _, t, _ in cols])
        which = np.concatenate([np.full(t.size, i, np.int64) for i, (_, t, _) in enumerate(cols)])
        order = np.lexsort((which, times))  # by time, then column
        pool = np.concatenate([p.reshape(-1) for _, _, p in cols])
        bases = np.cumsum([0] + [p.size for _, _, p in cols])[:-1]
        row = np.concatenate([np.arange(t.size, dtype=np.int64) for _, t, _ in cols])
        lengths = np.array([p.shape[1] for _, _, p in cols], np.int64)
        ids = np.array([cid for cid, _, _ in cols], np.int64)
        w = which[order]
        length = lengths[w]
        src = bases[w] + row[order] * length
        channel = ids[w]
        log_time = times[order]
        n = order.size
        sequence = (first_sequence + np.arange(n, dtype=np.int64)) & 0xFFFFFFFF
        size = MESSAGE_HEAD + length
        i = 0
        while i < n:
            ch = self._chunk
            ends = ch.count + np.cumsum(size[i:])
            # mcap closes a chunk after the message that takes it past chunk_size
            j = i + min(int(np.searchsorted(ends, self._chunk_size, side="right")) + 1, n - i)
            buf = np.empty(int(ends[j - i - 1] - ch.count), np.uint8)
            sl = slice(i, j)
            _pack_messages(buf, 0, channel[sl], sequence[sl], log_time[sl], log_time[sl], pool,
                           src[sl], length[sl])  # fmt: skip
            offsets = (ch.count + np.concatenate(([0], np.cumsum(size[i : j - 1])))).astype(
                np.uint64
            )
            c_sl, t_sl = channel[sl], log_time[sl].astype(np.uint64)
            first = {}
            for cid in ids:  # channels in order of their first message in this chunk
                hit = np.flatnonzero(c_sl == cid)
                if hit.size:
                    first[int(cid)] = hit
            for cid in sorted(first, key=lambda c: first[c][0]):
                hit = first[cid]
                self._note(cid, t_sl[hit], offsets[hit])
            ch.add(buf)
            self._times(int(log_time[i:j].min()), int(log_time[i:j].max()), j - i)
            self._maybe_finish_chunk()
            i = j
        return n

    def _note(self, channel_id: int, times: np.ndarray, offsets: np.ndarray) -> None:
        self._chunk.single.pop(channel_id, None)  # later single messages start a new run
        self._chunk.index.setdefault(channel_id, []).append((times, offsets))
        self._counts[channel_id] = self._counts.get(channel_id, 0) + times.size

    def _times(self, t0: int, t1: int, n: int) -> None:
        ch = self._chunk
        ch.start_time = t0 if ch.messages == 0 else min(ch.start_time, t0)
        ch.end_time = max(ch.end_time, t1)
        ch.messages += n
        self._start_time = t0 if self._message_count == 0 else min(self._start_time, t0)
        self._end_time = max(self._end_time, t1)
        self._message_count += n

    # -- chunks and the summary -------------------------------------------------------------

    def _maybe_finish_chunk(self) -> None:
        if self._chunk.count > self._chunk_size:
            self.finish_chunk()

    def finish_chunk(self) -> None:
        """Compress and write the chunk in progress and its message indexes (none if it holds
        no message: its schemas and channels wait for the next)."""
        ch = self._chunk
        if ch.messages == 0:
            return
        data = b"".join(p if isinstance(p, bytes) else p.tobytes() for p in ch.parts)
        compressed = self._compressor.compress(data)
        chunk = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=ch.start_time,
            message_end_time=ch.end_time,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        start = self._stream.tell()
        record = _record_bytes(chunk)
        self._stream.write(record)
        index_start = self._stream.tell()
        offsets: dict[int, int] = {}
        parts = []
        pos = index_start
        for cid, entries in ch.index.items():
            times = np.concatenate([np.asarray(t, np.uint64) for t, _ in entries])
            offs = np.concatenate([np.asarray(o, np.uint64) for _, o in entries])
            pairs = np.column_stack((times, offs)).astype("<u8").tobytes()
            head = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(pairs), cid, len(pairs))
            offsets[cid] = pos
            parts.append(head + pairs)
            pos += len(head) + len(pairs)
        self._stream.write(b"".join(parts))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=ch.start_time,
                message_end_time=ch.end_time,
                chunk_start_offset=start,
                chunk_length=len(record),
                message_index_offsets=offsets,
                message_index_length=pos - index_start,
                compression="zstd",
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._chunk = _Chunk()

    def flush(self) -> None:
        """Close the chunk in progress and flush the stream."""
        self.finish_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """The last chunk, data end, the summary and the footer (the stream stays open)."""
        self.finish_chunk()
        self._write_records(DataEnd(0))
        summary_start = self._stream.tell()
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Sequence) -> None:
            at = builder.count
            for r in records:
                r.write(builder)
            offsets.append(SummaryOffset(opcode, summary_start + at, builder.count - at))

        stats = Statistics(
            message_count=self._message_count,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=self._metadata_count,
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + builder.count
        for o in offsets:
            o.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), crc)
        self._stream.write(summary)
        self._write_records(Footer(summary_start, offset_start, crc))
        self._stream.write(MAGIC)

    def _write_records(self, *records) -> None:
        self._stream.write(b"".join(_record_bytes(r) for r in records))


def _record_bytes(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()
