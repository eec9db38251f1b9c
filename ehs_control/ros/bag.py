"""MCAP files laid out as rosbag2's MCAP storage writes them.

- profile ``ros2``, message encoding ``cdr``, schemas in ``ros2msg`` encoding holding the full
  definition with every dependency (the ``====`` / ``MSG: pkg/Type`` layout), read from the
  installed ``share/<pkg>/msg/<Type>.msg`` files;
- channel metadata ``offered_qos_profiles`` (rosbag2's YAML list of QoS profiles);
- a ``rosbag2`` metadata record at the end; zstd-compressed chunks and a summary.

Messages are written as serialized CDR bytes (what a raw subscription hands over, or what
:mod:`ehs_control.ros.wire` encodes), so nothing is deserialized and serialized again.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.ros.contract import namespaced
from ehs_control.ros.mcap_writer import McapWriter
from ehs_control.ros.named import DEFINITIONS, LOG_TOPICS

__all__ = ["BagWriter", "QosYaml", "incomplete_path", "message_definition", "partial_path"]

#: zstd level of the logs' chunks (see BagWriter)
LOG_ZSTD_LEVEL = -3

_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip
_SEPARATOR = "=" * 80


def partial_path(path: str | Path) -> Path:
    """The name a file has while it is written (``run.mcap`` -> ``run.mcap.partial``), in the same
    directory so that the final rename is atomic."""
    path = Path(path)
    return path.with_name(path.name + ".partial")


def incomplete_path(path: str | Path) -> Path:
    """The name a recording has until it is closed whole (``run.mcap`` ->
    ``run.incomplete.mcap``): a recorder killed, or stopped by a full disk, leaves what it wrote
    readable under a name that says it is not the whole file."""
    path = Path(path)
    return path.with_name(f"{path.stem}.incomplete{path.suffix}")


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _msg_text(full_name: str) -> str:
    own = DEFINITIONS.get(full_name if "/msg/" in full_name else full_name.replace("/", "/msg/"))
    if own is not None:  # a type no installed package provides
        return own
    pkg, _, name = (
        full_name.partition("/msg/") if "/msg/" in full_name else full_name.partition("/")
    )
    for share in _share_dirs():
        path = share / pkg / "msg" / f"{name}.msg"
        if path.exists():
            return path.read_text()
    raise EhsError(f"no definition of {full_name} under {[str(s) for s in _share_dirs()]}")


def _dependencies(pkg: str, text: str) -> list[str]:
    """``pkg/Type`` names of the non-primitive field types in a .msg text, in order."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line.split()[0]:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1:2][0]:
            continue
        if re.match(r"^[A-Za-z_]\w*\s*=", " ".join(parts[1:])):  # a constant
            continue
        base = re.sub(r"\[.*\]$", "", parts[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        out.append(base if "/" in base else f"{pkg}/{base}")
    return out


def message_definition(type_name: str) -> str:
    """The ros2msg schema text of ``pkg/msg/Type``: its .msg, then each dependency once."""
    pkg = type_name.split("/")[0]
    main = _msg_text(type_name)
    seen: list[str] = []
    stack = list(reversed(_dependencies(pkg, main)))
    parts = [main.rstrip("\n")]
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.append(dep)
        text = _msg_text(dep)
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        stack.extend(reversed(_dependencies(dep.split("/")[0], text)))
    return "\n".join(parts) + "\n"


@dataclass(frozen=True)
class QosYaml:
    """One offered QoS profile in rosbag2's ``offered_qos_profiles`` YAML form."""

    reliability: str = "best_effort"  # or "reliable"
    durability: str = "volatile"  # or "transient_local"
    depth: int = 10

    @classmethod
    def for_kind(cls, kind: str, lockstep: bool = False) -> QosYaml:
        """What the stack's publishers offer for a QoS kind of
        :data:`ehs_control.ros.contract.TOPICS` (``stream``, ``latched``, ``reliable``);
        ``lockstep``: the per-tick writers of a lockstep run (reliable, see ``stream_qos``)."""
        from ehs_control.ros.contract import LOCKSTEP_DEPTH, STREAM_DEPTH

        if kind == "stream" and lockstep:
            return cls("reliable", "volatile", LOCKSTEP_DEPTH)
        if kind == "stream":
            return cls("best_effort", "volatile", STREAM_DEPTH)
        if kind == "latched":
            return cls("reliable", "transient_local", 1)
        return cls("reliable", "volatile", 10)

    def text(self) -> str:
        infinite = "    sec: 9223372036\n    nsec: 854775807\n"
        return (
            f"- history: keep_last\n  depth: {self.depth}\n  reliability: {self.reliability}\n"
            f"  durability: {self.durability}\n  deadline:\n{infinite}  lifespan:\n{infinite}"
            f"  liveliness: automatic\n  liveliness_lease_duration:\n{infinite}"
            "  avoid_ros_namespace_conventions: false\n"
        )


class BagWriter:
    """Append serialized messages to an MCAP file; :meth:`close` writes the summary.

    ``chunk_size`` [bytes] bounds what an abrupt end can lose: completed chunks stay readable.

    ``atomic`` (opt-in): write to :func:`partial_path` and rename it to ``path`` in :meth:`close`;
    an exception inside a ``with`` block, or :meth:`abort`, removes it instead, so a file under
    the final name is always complete. Off by default: a recorder wants every finished chunk on
    disk, readable after a crash.

    ``recoverable`` (opt-in, the recorder's): write to :func:`incomplete_path` and rename it to
    ``path`` in :meth:`close`; a failure or :meth:`abort` keeps it under the incomplete name
    (every finished chunk readable), so a file under the final name is never cut short either.
    """

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = 1 << 20,
        *,
        atomic: bool = False,
        namespace: str = "/",
        recoverable: bool = False,
    ) -> None:
        self.path = Path(path)
        #: the stack's namespace: a contract topic's channel is its name there (``/ehs1/ehs/angle``)
        self.namespace = namespace
        self.atomic = atomic
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._target = (
            partial_path(self.path)
            if atomic
            else incomplete_path(self.path)
            if recoverable
            else self.path
        )
        self._file: BinaryIO = self._target.open("wb")
        # mcap.writer.Writer's layout (zstd chunks; chunk, message and metadata indexes, no
        # attachment index: these files have none, and mcap 1.6's writer would still write a
        # Summary Offset for the empty group, which pymcap-cli's doctor reports as an error),
        # written by McapWriter, which also takes whole columns of messages at once; zstd level
        # -3 (mcap's is 3; still zstd, any reader): measured on a 20 s run's log, 83.3 MB in
        # 0.41 s against 79.5 MB in 1.21 s at 3 and in 0.74 s at 1.
        self._writer = McapWriter(self._file, chunk_size=chunk_size, level=LOG_ZSTD_LEVEL)
        self._writer.start(profile="ros2", library="ehs_stack")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, tuple[str, str]] = {}
        self._counts: dict[str, int] = {}
        self._sequence = 0
        self._t0: int | None = None
        self._t1 = 0

    def channel_name(self, topic: str) -> str:
        """The channel (topic) name ``topic`` is written under: a topic of the stack's logs in
        the stack's namespace, any other name as it is."""
        return namespaced(topic, self.namespace) if topic in LOG_TOPICS else topic

    def add_topic(self, topic: str, type_name: str, qos: QosYaml) -> None:
        """Register ``topic`` of ``pkg/msg/Type`` before writing to it."""
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=message_definition(type_name).encode()
            )
        self._channels[topic] = self._writer.register_channel(
            topic=self.channel_name(topic),
            message_encoding="cdr",
            schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": qos.text()},
        )
        self._topics[topic] = (type_name, qos.text())
        self._counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None):
        """One serialized message; times in ns of the run's clock."""
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=log_time_ns,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            data=data,
            sequence=self._sequence,
        )
        self._sequence += 1
        self._counts[topic] += 1
        self._t0 = log_time_ns if self._t0 is None else min(self._t0, log_time_ns)
        self._t1 = max(self._t1, log_time_ns)

    def write_columns(self, columns: Sequence[tuple[str, np.ndarray, np.ndarray]]) -> None:
        """Many serialized messages at once, as columns ``(topic, log times [ns] (k,),
        payloads (k, L) uint8)``: written in order of time, a column's messages before later
        columns' at the same time (publish time = log time); one compiled pass, no Python call
        per message (:meth:`McapWriter.add_columns`)."""
        cols = [(self._channels[topic], t, p) for topic, t, p in columns]
        n = self._writer.add_columns(cols, self._sequence)
        if n == 0:
            return
        self._sequence += n
        for topic, t, _ in columns:
            if len(t):
                self._counts[topic] += len(t)
                lo, hi = int(np.min(t)), int(np.max(t))
                self._t0 = lo if self._t0 is None else min(self._t0, lo)
                self._t1 = max(self._t1, hi)

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """A named MCAP metadata record (string to string)."""
        self._writer.add_metadata(name=name, data=dict(values))

    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._counts)

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS: a process killed after
        this loses nothing written before it (a power cut can, without fsync)."""
        self._writer.flush()

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, the summary and the footer (``atomic``: then
        rename the file into place; if any of this fails, remove it)."""
        if self._file.closed:
            return
        try:
            self._writer.add_metadata(
                name="rosbag2",
                data={"serialized_metadata": self._bag_info(), "ROS_DISTRO": "jazzy"},
            )
            self._writer.finish()
            self._file.close()
            if self._target != self.path:
                os.replace(self._target, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Stop without a summary: close the file (``atomic``: and remove it; otherwise what was
        flushed stays, readable without a footer)."""
        with contextlib.suppress(OSError):  # flushing the rest may fail again (disk full)
            self._file.close()
        if self.atomic:
            self._target.unlink(missing_ok=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: Any) -> None:
        if exc_type is not None and self.atomic:
            self.abort()
        else:
            self.close()

    def _bag_info(self) -> str:
        """rosbag2's ``metadata.yaml`` content (format version 9), as its MCAP storage embeds it."""
        import yaml

        t0 = self._t0 or 0
        span = {"duration": {"nanoseconds": self._t1 - t0}}
        start = {"starting_time": {"nanoseconds_since_epoch": t0}}
        info = {
            "version": 9,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.path.name],
            **start,
            **span,
            "message_count": self._sequence,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": self.channel_name(topic),
                        "type": type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": qos,
                        "type_description_hash": "",
                    },
                    "message_count": self._counts[topic],
                }
                for topic, (type_name, qos) in self._topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": self.path.name, **start, **span, "message_count": self._sequence}],
            "custom_data": None,
            "ros_distro": "jazzy",
        }
        return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
