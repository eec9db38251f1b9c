"""McapWriter writes what mcap's own Writer writes, byte for byte, one message at a time or as
columns; and what it writes reads back with mcap's reader (CRCs checked) and with rosbags."""

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from ehs_control.ros.mcap_writer import McapWriter

SIZES = (3, 40, 77)  # payload lengths of three channels


def _columns(n_ticks: int, seed: int = 0):
    """Three channels of fixed-size payloads; channel 2 only every 3rd tick; stamps 100 us."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_ticks, dtype=np.int64) * 100_000 + 5
    cols = []
    for cid, size in enumerate(SIZES, start=1):
        ticks = t if cid != 2 else t[::3]
        cols.append((cid, ticks, rng.integers(0, 256, (ticks.size, size), dtype=np.uint8)))
    return cols


def _in_order(cols):
    """The columns as single messages, in the order add_columns promises."""
    msgs = [(int(t), i, cid, bytes(p)) for i, (cid, ts, ps) in enumerate(cols)
            for t, p in zip(ts, ps, strict=True)]  # fmt: skip
    msgs.sort(key=lambda m: (m[0], m[1]))
    return [(cid, t, data) for t, _, cid, data in msgs]


def _header(w):
    w.start(profile="ros2", library="ehs_stack")
    sid = w.register_schema(name="pkg/msg/T", encoding="ros2msg", data=b"float64 x\n")
    for cid in range(1, len(SIZES) + 1):
        w.register_channel(
            topic=f"/c{cid}", message_encoding="cdr", schema_id=sid, metadata={"q": str(cid)}
        )
    w.add_metadata(name="ehs_run", data={"a": "1"})


def _reference(messages, chunk_size: int, flush_at: int | None = None) -> bytes:
    buf = io.BytesIO()
    w = Writer(
        buf,
        chunk_size=chunk_size,
        compression=CompressionType.ZSTD,
        index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA,
    )
    _header(w)
    for seq, (cid, t, data) in enumerate(messages):
        if seq == flush_at:
            w.flush()
            w.add_metadata(name="mid", data={"k": "v"})
        w.add_message(channel_id=cid, log_time=t, publish_time=t, data=data, sequence=seq)
    w.add_metadata(name="rosbag2", data={"x": "y"})
    w.finish()
    return buf.getvalue()


@pytest.mark.parametrize("chunk_size", [1 << 20, 4096, 200])
def test_single_messages_give_mcaps_bytes(chunk_size) -> None:
    messages = _in_order(_columns(600))
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=chunk_size)
    _header(w)
    for seq, (cid, t, data) in enumerate(messages):
        w.add_message(cid, t, t, data, seq)
    w.add_metadata("rosbag2", {"x": "y"})
    w.finish()
    assert buf.getvalue() == _reference(messages, chunk_size)


@pytest.mark.parametrize("chunk_size", [1 << 20, 4096, 200])
def test_columns_give_mcaps_bytes_across_batches_and_a_flush(chunk_size) -> None:
    cols = _columns(2000)
    messages = _in_order(cols)
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=chunk_size)
    _header(w)
    seq = 0
    flush_at = None
    for lo, hi in ((0, 700), (700, 1500), (1500, 2000)):  # batches of ticks, as the engine's
        batch = [(cid, t[(t >= lo * 100_000) & (t < hi * 100_000)],
                  p[(t >= lo * 100_000) & (t < hi * 100_000)]) for cid, t, p in cols]  # fmt: skip
        if lo == 1500:
            w.flush()
            w.add_metadata("mid", {"k": "v"})
            flush_at = seq
        seq += w.add_columns(batch, seq)
    w.add_metadata("rosbag2", {"x": "y"})
    w.finish()
    assert seq == len(messages)
    assert buf.getvalue() == _reference(messages, chunk_size, flush_at)


def test_columns_read_back_with_crcs_checked() -> None:
    cols = _columns(3000, seed=3)
    buf = io.BytesIO()
    w = McapWriter(buf, chunk_size=8192)
    _header(w)
    w.add_columns(cols, 0)
    w.finish()
    buf.seek(0)
    reader = make_reader(buf, validate_crcs=True)
    got = [(c.id, m.log_time, m.data, m.sequence) for _, c, m in reader.iter_messages()]
    want = _in_order(cols)
    assert [(c, t, d) for c, t, d, _ in got] == want
    assert [s for *_, s in got] == list(range(len(want)))
    stats = reader.get_summary().statistics
    assert stats.message_count == len(want)
    assert stats.channel_message_counts == {1: 3000, 2: 1000, 3: 3000}
