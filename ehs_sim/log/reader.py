"""Reading MCAP logs, whole or damaged, without a traceback.

The file is read sequentially (chunk by chunk), so a log whose writer was killed, which has no
summary or footer, reads up to its last complete chunk. What cannot be read is described in
:attr:`LogData.problems`, in words that name the file, the byte offset and what was wrong;
the tools print these and go on with what was read.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError

__all__ = [
    "LogData",
    "LogError",
    "LogMessage",
    "describe_problems",
    "iter_log",
    "qos_of",
    "read_log",
]


class LogError(EhsError):
    """A log that cannot be read at all (not MCAP, missing, empty)."""


@dataclass(frozen=True)
class LogMessage:
    """One recorded message: serialized CDR bytes and its two times [ns of the run's clock]."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class LogData:
    """What could be read from a log."""

    path: Path
    #: topic -> message type (``pkg/msg/Type``)
    types: dict[str, str] = field(default_factory=dict)
    #: topic -> the channel's metadata (``offered_qos_profiles``)
    channel_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: topic -> messages in file order
    messages: dict[str, list[LogMessage]] = field(default_factory=dict)
    #: metadata records by name (``rosbag2``, ``ehs_run``)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    profile: str = ""
    #: the file ended properly (footer read): it was closed by its writer
    complete: bool = False
    problems: list[str] = field(default_factory=list)

    def count(self, topic: str) -> int:
        return len(self.messages.get(topic, ()))

    def counts(self) -> dict[str, int]:
        return {t: len(m) for t, m in self.messages.items()}


def _describe(err: BaseException) -> str:
    from mcap.exceptions import EndOfFile, InvalidMagic, RecordLengthLimitExceeded
    from mcap.stream_reader import CRCValidationError

    if isinstance(err, EndOfFile):
        return "the file ends inside a record (truncated: the writer did not finish)"
    if isinstance(err, InvalidMagic):
        return "bad MCAP magic bytes"
    if isinstance(err, CRCValidationError):
        return f"a checksum does not match ({err})"
    if isinstance(err, RecordLengthLimitExceeded):
        return f"a record claims an impossible length ({err})"
    return f"{type(err).__name__}: {err}"


def iter_log(
    path: str | Path, topics: Iterable[str] | None = None, data: LogData | None = None
) -> Iterator[LogMessage]:
    """Yield the messages of ``path`` in file order (only ``topics`` if given).

    Channel, schema and metadata records, and any problem met, are collected into ``data``
    (pass a :class:`LogData` to see them). Reading stops at the first unreadable record.
    """
    from mcap.records import Channel, Footer, Header, Message, Metadata, Schema

    path = Path(path)
    data = data if data is not None else LogData(path)
    wanted = None if topics is None else set(topics)
    try:
        stream = path.open("rb")
    except OSError as err:
        raise LogError(f"cannot open {path}: {err.strerror}") from err
    with stream:
        head = stream.read(8)
        if len(head) < 8 or not head.startswith(b"\x89MCAP"):
            raise LogError(f"{path} is not an MCAP file (it does not start with the MCAP magic)")
        stream.seek(0)
        from mcap.stream_reader import StreamReader

        reader = StreamReader(stream, validate_crcs=True)
        channels: dict[int, str] = {}
        schemas: dict[int, str] = {}
        n = 0
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None:
                        continue
                    if wanted is None or topic in wanted:
                        n += 1
                        yield LogMessage(topic, record.log_time, record.publish_time, record.data)
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    data.channel_metadata[record.topic] = dict(record.metadata)
                    data.types[record.topic] = schemas.get(record.schema_id, "")
                    data.messages.setdefault(record.topic, [])
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Metadata):
                    data.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Header):
                    data.profile = record.profile
                elif isinstance(record, Footer):
                    data.complete = True
        except (EhsError, GeneratorExit, MemoryError):
            raise
        except Exception as err:  # noqa: BLE001 - any damage becomes a problem report
            data.problems.append(
                f"{path}: unreadable from about byte {stream.tell()} on, after {n} messages: "
                f"{_describe(err)}; what comes before is used"
            )
        if not data.complete and not data.problems:
            data.problems.append(f"{path}: no footer (the writer did not finish the file)")


def read_log(path: str | Path, topics: Iterable[str] | None = None) -> LogData:
    """All messages of ``path`` (only ``topics`` if given), grouped by topic.

    Raises :class:`LogError` only if the file is not MCAP at all; damage later in the file is
    reported in :attr:`LogData.problems`.
    """
    data = LogData(Path(path))
    for msg in iter_log(path, topics, data):
        data.messages.setdefault(msg.topic, []).append(msg)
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
