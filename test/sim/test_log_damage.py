"""Damaged run.mcap files: what the reader keeps, what it reports, and what the tools do.

The references are independent of the reader under test: the chunk offsets and lengths come from
the summary as ``mcap``'s indexed reader parses it, the messages of each chunk from ``mcap``'s
stream reader on the intact file.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.log.reader import LogData, LogError, iter_log, read_log  # noqa: E402
from ehs_sim.log.run_log import write_run_log  # noqa: E402

EHS = Path(sys.prefix) / "bin" / "ehs"
CHUNK_HEADER = 9 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8  # record header, fields before the data


@dataclass(frozen=True)
class Chunk:
    """One chunk of the intact file, per mcap: where it is and the messages it holds."""

    offset: int
    length: int  # the whole record
    end: int  # after its message index records
    messages: tuple[tuple[str, int, bytes], ...]  # (topic, log time, data)


@dataclass(frozen=True)
class Reference:
    path: Path
    raw: bytes
    chunks: list[Chunk]
    data_end: int  # the DataEnd record's offset
    total: int


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> Reference:
    from mcap.reader import make_reader
    from mcap.records import Chunk as McapChunk
    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    cfg = load_config([], ["run.duration=0.5", "plant.noise.seed=3"])
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_run_log(simulate(cfg), path, chunk_size=64 * 1024)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        f.seek(0)
        records = list(StreamReader(f, emit_chunks=True).records)
    assert summary is not None and summary.statistics is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    chunks = []
    for ci, chunk in zip(indexes, [r for r in records if isinstance(r, McapChunk)], strict=True):
        msgs = tuple(
            (topics[r.channel_id], r.log_time, r.data)
            for r in breakup_chunk(chunk)
            if isinstance(r, Message)
        )
        start = ci.chunk_start_offset
        chunks.append(
            Chunk(start, ci.chunk_length, start + ci.chunk_length + ci.message_index_length, msgs)
        )
    total = summary.statistics.message_count
    assert len(chunks) > 20 and sum(len(c.messages) for c in chunks) == total
    raw = path.read_bytes()
    return Reference(path, raw, chunks, chunks[-1].end, total)


def _write(tmp_path: Path, raw: bytes | bytearray, name: str = "bad.mcap") -> Path:
    out = tmp_path / name
    out.write_bytes(bytes(raw))
    return out


def _zeroed(raw: bytes, start: int, end: int) -> bytearray:
    out = bytearray(raw)
    out[start:end] = bytes(end - start)
    return out


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time, m.data) for m in iter_log(path)]


def _all_but(ref: Reference, *lost: int) -> list[tuple[str, int, bytes]]:
    return [m for i, c in enumerate(ref.chunks) if i not in lost for m in c.messages]


def test_an_intact_log_reads_whole_and_exactly(ref: Reference) -> None:
    data = LogData(ref.path)
    assert [(m.topic, m.log_time, m.data) for m in iter_log(ref.path, data=data)] == _all_but(ref)
    assert data.complete and not data.problems and not data.damage
    assert data.profile == "ros2" and set(data.metadata) == {"ehs_run", "rosbag2"}


@pytest.mark.parametrize(
    ("k", "part"),
    [(3, "data"), (40, "data"), (12, "message index"), (None, "middle of the file")],
)
def test_truncation_inside_the_data_keeps_every_complete_chunk(
    ref: Reference, tmp_path: Path, k: int | None, part: str
) -> None:
    if k is None:
        cut = len(ref.raw) // 2
    else:
        c = ref.chunks[k]
        cut = c.offset + c.length // 2 if part == "data" else c.offset + c.length + 7
    path = _write(tmp_path, ref.raw[:cut])
    data = read_log(path)
    n = sum(1 for c in ref.chunks if c.offset + c.length <= cut)  # chunks kept whole
    assert _messages(path) == [m for c in ref.chunks[:n] for m in c.messages]
    assert not data.complete and len(data.problems) == len(data.damage) == 1
    (damage,) = data.damage
    assert damage.end == cut and damage.lost is None
    nxt = ref.chunks[n]
    if cut > nxt.offset:  # the file ends inside a chunk
        assert damage.start == nxt.offset
    else:  # in the message index records after the last chunk kept
        assert ref.chunks[n - 1].offset + ref.chunks[n - 1].length <= damage.start < cut
    text = data.problems[0]
    assert text.startswith(f"{path}: ") and f"truncated at byte {cut:,} (end of file)" in text
    assert f"at byte {damage.start:,}" in text


def test_truncation_between_records_and_after_the_data(ref: Reference, tmp_path: Path) -> None:
    cut = ref.chunks[10].offset  # right after chunk 9's message index records
    data = read_log(_write(tmp_path, ref.raw[:cut]))
    assert sum(data.counts().values()) == sum(len(c.messages) for c in ref.chunks[:10])
    assert not data.damage and len(data.problems) == 1
    assert f"truncated at byte {cut:,}, between two records: no footer" in data.problems[0]
    for cut in (ref.data_end + 13 + 100, len(ref.raw) - 10):  # in the summary, in the footer
        data = read_log(_write(tmp_path, ref.raw[:cut]))
        assert sum(data.counts().values()) == ref.total and not data.damage
        assert not data.complete and len(data.problems) == 1
        assert f"no footer: the file is cut or damaged after its data section (at byte " \
            f"{ref.data_end:,})" in data.problems[0]  # fmt: skip
    with pytest.raises(LogError, match="no message could be read"):
        read_log(_write(tmp_path, ref.raw[: ref.chunks[0].offset + 100]))


@pytest.mark.parametrize("index", [True, False], ids=["with index", "without index"])
def test_a_zeroed_chunk_loses_only_its_messages(
    ref: Reference, tmp_path: Path, index: bool
) -> None:
    k = len(ref.chunks) // 2
    c = ref.chunks[k]
    raw = _zeroed(ref.raw, c.offset, c.offset + c.length)
    if not index:  # no summary, no footer: resynchronised by scanning for the next chunk
        raw = raw[: ref.data_end]
    path = _write(tmp_path, raw)
    data = read_log(path)
    assert _messages(path) == _all_but(ref, k)
    assert data.complete == index
    damage = data.damage[0]
    assert len(data.damage) == 1 and damage.cause == "invalid opcode 0x00"
    assert damage.start == c.offset and damage.end == ref.chunks[k + 1].offset
    assert damage.lost == (len(c.messages) if index else None)
    lost = f"{len(c.messages):,} messages lost" if index else "messages lost: unknown"
    assert data.problems[0] == (
        f"{path}: {'chunk' if index else 'record'} at byte {c.offset:,}: invalid opcode 0x00; "
        f"unreadable from about byte {c.offset:,} to byte {damage.end:,} ({lost})"
    )
    if not index:
        assert data.problems[1:] == [
            f"{path}: truncated at byte {ref.data_end:,}, between two records: no footer "
            "(the writer did not finish the file); what comes before is used"
        ]


@pytest.mark.parametrize("how", ["flipped byte", "64 zero bytes"])
def test_damaged_compressed_data_loses_only_that_chunk(
    ref: Reference, tmp_path: Path, how: str
) -> None:
    k = 7
    c = ref.chunks[k]
    at = c.offset + CHUNK_HEADER + (c.length - CHUNK_HEADER) // 2
    raw = bytearray(ref.raw)
    if how == "flipped byte":
        raw[at] ^= 0x5A
    else:
        raw[at : at + 64] = bytes(64)
    path = _write(tmp_path, raw)
    data = read_log(path)
    assert _messages(path) == _all_but(ref, k)
    assert data.complete and len(data.problems) == len(data.damage) == 1
    (damage,) = data.damage
    assert damage.start == c.offset and damage.end == c.offset + c.length
    assert damage.lost == len(c.messages)
    assert re.fullmatch(r"CRC mismatch \(stored 0x[0-9a-f]{8}, content 0x[0-9a-f]{8}\)|"
                        r"zstd frame corrupt \(.+\)", damage.cause)  # fmt: skip
    assert data.problems[0].startswith(f"{path}: chunk at byte {c.offset:,}: {damage.cause}; ")


def test_every_damaged_region_is_reported(ref: Reference, tmp_path: Path) -> None:
    a, b = ref.chunks[5], ref.chunks[30]
    raw = _zeroed(ref.raw, a.offset, a.offset + 9)  # a record header
    raw[b.offset + CHUNK_HEADER + 100] ^= 0xFF  # compressed data
    # a span from the middle of one chunk over the next one into the header of a third
    c, e = ref.chunks[50], ref.chunks[52]
    raw[c.offset + 1000 : e.offset + 20] = bytes(e.offset + 20 - c.offset - 1000)
    path = _write(tmp_path, raw)
    data = read_log(path)
    assert _messages(path) == _all_but(ref, 5, 30, 50, 51, 52)
    starts = [d.start for d in data.damage]
    assert starts == [a.offset, b.offset, c.offset, c.offset + c.length, ref.chunks[51].offset,
                      e.offset]  # fmt: skip
    # chunk 50's and 51's message index records are zeroed too: their counts are unknown
    lost = [len(a.messages), len(b.messages), None, 0, None, len(e.messages)]
    assert [d.lost for d in data.damage] == lost
    assert len(data.problems) == len(data.damage)


def test_garbage_after_the_footer_is_reported_and_the_data_used(
    ref: Reference, tmp_path: Path
) -> None:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = _write(tmp_path, ref.raw + b"not mcap " * 11)
    with path.open("rb") as f, pytest.raises(McapError):  # mcap's indexed reader refuses it
        make_reader(f).get_summary()
    data = read_log(path)
    assert _messages(path) == _all_but(ref) and data.complete and not data.damage
    assert data.problems == [
        f"{path}: 99 bytes of garbage after the end magic at byte {len(ref.raw) - 8:,} "
        "(ignored; the data is usable)"
    ]


def test_a_damaged_summary_is_not_used(ref: Reference, tmp_path: Path) -> None:
    raw = bytearray(ref.raw)
    raw[-60] ^= 0xFF  # in the summary offset records
    data = read_log(_write(tmp_path, raw))
    assert sum(data.counts().values()) == ref.total and not data.damage
    assert data.problems == [
        f"{tmp_path / 'bad.mcap'}: summary section at byte {ref.data_end + 13:,}: CRC mismatch; "
        "not used (the data is read without index)"
    ]


def _damaged_files(ref: Reference) -> dict[str, tuple[bytes, str]]:
    """name -> (file content, what its one problem line says)."""
    c = ref.chunks[20]
    flipped = bytearray(ref.raw)
    flipped[c.offset + CHUNK_HEADER + 50] ^= 0xFF
    cut = ref.chunks[30].offset + 1000
    return {
        "truncated": (ref.raw[:cut], f"truncated at byte {cut:,}"),
        "zeroed": (bytes(_zeroed(ref.raw, c.offset, c.offset + c.length)), "invalid opcode 0x00"),
        "flipped": (bytes(flipped), f"chunk at byte {c.offset:,}: "),
        "garbage": (ref.raw + b"\0" * 5, "5 bytes of garbage after the end magic"),
    }


@pytest.mark.parametrize("kind", ["truncated", "zeroed", "flipped", "garbage"])
def test_the_tools_exit_3_with_one_line_naming_the_problem(
    ref: Reference, tmp_path: Path, kind: str
) -> None:
    raw, says = _damaged_files(ref)[kind]
    path = _write(tmp_path, raw, f"{kind}.mcap")
    for cmd in ("info", "report", "rerun"):
        out = ["--out", str(tmp_path / cmd), "--no-plots"] if cmd != "info" else []
        done = subprocess.run(
            [str(EHS), cmd, str(path), *out], capture_output=True, text=True, timeout=120
        )
        assert done.returncode == 3, (cmd, done.stderr)
        assert "Traceback" not in done.stderr, (cmd, done.stderr)
        lines = [ln for ln in done.stderr.splitlines() if says in ln]
        assert len(lines) == 1 and lines[0].startswith(f"warning: {path}: "), (cmd, done.stderr)
        if cmd == "rerun":
            summary = json.loads((tmp_path / cmd / "summary.json").read_text())
            assert any(says in line for line in summary["log"]["problems"])
        if cmd == "info":
            state = {"truncated": "INCOMPLETE", "garbage": "complete"}.get(kind, "DAMAGED")
            assert state in done.stdout.splitlines()[0]


def test_a_topics_messages_behave_as_a_list_in_file_order(ref: Reference) -> None:
    """``read_log`` keeps each topic's messages as columns (:class:`MessageList`); indexing,
    negative indices, slices and iteration give what ``iter_log`` gives, in file order (which
    another test checks against mcap's reader)."""
    from ehs_sim.log.reader import MessageList

    path = ref.path
    data = read_log(path)
    streamed: dict[str, list] = {}
    for msg in iter_log(path):
        streamed.setdefault(msg.topic, []).append(msg)
    assert set(streamed) <= set(data.messages)
    for topic, msgs in streamed.items():
        got = data.messages[topic]
        assert isinstance(got, MessageList) and len(got) == len(msgs)
        assert list(got) == msgs and got[-1] == msgs[-1] and got[1:3] == msgs[1:3]
        np.testing.assert_array_equal(got.log_times(), [m.log_time for m in msgs])
    with pytest.raises(IndexError):
        data.messages[next(iter(streamed))][10**9]


def test_two_channels_of_one_topic_keep_their_messages_in_file_order(tmp_path: Path) -> None:
    """Several channels may carry one topic (MCAP allows it; a namespaced stack's log is read
    with its topics as the root's): ``read_log`` keeps the topic's messages in file order, as
    ``iter_log`` and mcap's own reader give them."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    path = tmp_path / "two.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        schema = w.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data")
        a = w.register_channel("/x", "cdr", schema)
        b = w.register_channel("/x", "cdr", schema)
        for i in range(40):
            w.add_message(a if i % 3 else b, log_time=100 + i, data=bytes([i]), publish_time=i)
        w.finish()
    with path.open("rb") as f:
        expected = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert expected == list(range(100, 140))
    data = read_log(path)
    assert [m.log_time for m in data.messages["/x"]] == expected
    assert [m.data[0] for m in data.messages["/x"]] == list(range(40))
    assert [m.log_time for m in iter_log(path)] == expected
