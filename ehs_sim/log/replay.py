"""``ehs replay``: republish a log's messages, raw, with their recorded timing.

Each message goes out as the serialized bytes recorded (``publish(bytes)``: nothing is decoded),
on a publisher with the QoS the recorded publisher offered (latched topics stay latched, so a
late subscriber still gets the reference). Timing follows the log times, scaled by ``rate``;
a log in simulated time carries ``/clock``, which is replayed with the rest, so nodes with
``use_sim_time`` follow the replayed clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.ros.contract import ROBOT_TOPICS, TOPIC_CLOCK, TOPICS, canonical, namespaced
from ehs_control.ros.named import DERIVED_TOPICS
from ehs_sim.log.reader import LogData, iter_log, qos_of

__all__ = ["ReplayStats", "replay"]

#: the topics of the stack a replay publishes in its namespace
REPLAYED = {**TOPICS, **ROBOT_TOPICS}


@dataclass
class ReplayStats:
    """What a replay sent."""

    published: dict[str, int] = field(default_factory=dict)
    passes: int = 0
    wall_s: float = 0.0
    log_span_s: float = 0.0
    #: how far behind schedule the latest message went out [s] (the loop could not keep up)
    max_lag_s: float = 0.0
    problems: list[str] = field(default_factory=list)
    #: the log is damaged (truncated, unreadable regions): what could be read was replayed
    damaged: bool = False


def _qos(data: LogData, topic: str) -> Any:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    q = qos_of(data, topic)
    profile = QoSProfile(depth=max(int(q.get("depth") or 10), 1))
    rel = str(q.get("reliability", "reliable")).lower()
    dur = str(q.get("durability", "volatile")).lower()
    profile.reliability = (
        ReliabilityPolicy.BEST_EFFORT if rel == "best_effort" else ReliabilityPolicy.RELIABLE
    )
    profile.durability = (
        DurabilityPolicy.TRANSIENT_LOCAL if dur == "transient_local" else DurabilityPolicy.VOLATILE
    )
    return profile


def _summary(path: str | Path, wanted: set[str] | None) -> tuple[list[tuple[str, str, Any]], float]:
    """(topic, type, QoS) of every channel in the file's summary, and the log's span [s]
    (([], 0) without a summary)."""
    from mcap.reader import make_reader

    try:
        with Path(path).open("rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - no usable summary: publishers are made as messages come
        return [], 0.0
    if summary is None:
        return [], 0.0
    data = LogData(Path(path))
    out = []
    for ch in summary.channels.values():
        topic = canonical(ch.topic)[0]  # as the reader keys it
        if wanted is not None and topic not in wanted:
            continue
        schema = summary.schemas.get(ch.schema_id)
        data.channel_metadata[topic] = dict(ch.metadata)
        out.append((topic, schema.name if schema else "", _qos(data, topic)))
    st = summary.statistics
    span = (st.message_end_time - st.message_start_time) / 1e9 if st else 0.0
    return out, span


def _recorded_namespace(path: str | Path) -> str:
    """The namespace of the stack a log was recorded from (``/`` if none or unreadable)."""
    from mcap.reader import make_reader

    try:
        with Path(path).open("rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - no summary: the root namespace
        return "/"
    for ch in summary.channels.values() if summary is not None else ():
        namespace = canonical(ch.topic)[1]
        if namespace != "/":
            return namespace
    return "/"


class _Replay:
    """The replay's node, its publishers (False: a topic that cannot be published) and
    figures; :meth:`one_pass` sends the log once."""

    def __init__(self, node: Any, namespace: str, rate: float, stats: ReplayStats) -> None:
        self.node, self.ns, self.rate, self.stats = node, namespace, rate, stats
        self.pubs: dict[str, Any] = {}

    def name(self, topic: str) -> str:
        """A topic of the stack in the replay's namespace, any other as it is."""
        return namespaced(topic, self.ns) if topic in REPLAYED else topic

    def open(self, topic: str, type_name: str, qos: Any, early: bool = False) -> Any:
        """The publisher of ``topic``: False, and a problem noted, if its type is unknown
        (``early``, from the summary: None, noted when its first message comes)."""
        from ehs_control.ros.messages import message_class

        if topic in DERIVED_TOPICS:  # the log's own, derived from what is replayed
            self.pubs[topic] = False
            return False
        try:
            cls = message_class(type_name)
        except (ValueError, ImportError, AttributeError):
            if early:
                return None
            self.stats.problems.append(f"{topic}: unknown type {type_name!r}; skipped")
            self.pubs[topic] = False
            return False
        self.pubs[topic] = pub = self.node.create_publisher(cls, self.name(topic), qos)
        return pub

    def one_pass(
        self,
        path: str | Path,
        wanted: set[str] | None,
        span: float,
        progress: Callable[[float, float], None] | None,
        should_stop: Callable[[], bool],
    ) -> int | None:
        """Every message of the log once, on time; the first log time (None: no message)."""
        stats = self.stats
        data = LogData(Path(path))
        t_log0: int | None = None
        t_wall0 = 0
        last_note = 0.0
        for msg in iter_log(path, wanted, data):
            pub = self.pubs.get(msg.topic)
            if pub is None:
                pub = self.open(msg.topic, data.types.get(msg.topic, ""), _qos(data, msg.topic))
            if pub is False:
                continue
            if t_log0 is None:
                t_log0, t_wall0 = msg.log_time, time.monotonic_ns()
            due = t_wall0 + (msg.log_time - t_log0) / self.rate
            now = time.monotonic_ns()
            if due > now:
                time.sleep((due - now) / 1e9)
            else:
                stats.max_lag_s = max(stats.max_lag_s, (now - due) / 1e9)
            pub.publish(msg.data)
            stats.published[msg.topic] = stats.published.get(msg.topic, 0) + 1
            stats.log_span_s = max(stats.log_span_s, (msg.log_time - t_log0) / 1e9)
            if should_stop():
                break
            if progress is not None and time.monotonic() - last_note > 0.1:
                last_note = time.monotonic()
                progress((msg.log_time - t_log0) / 1e9, max(span, stats.log_span_s))
        stats.problems.extend(p for p in data.problems if p not in stats.problems)
        stats.damaged = stats.damaged or bool(data.problems)
        return t_log0


def replay(
    path: str | Path,
    *,
    rate: float = 1.0,
    topics: Sequence[str] | None = None,
    loop: bool = False,
    delay: float = 0.5,
    progress: Callable[[float, float], None] | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    namespace: str | None = None,
) -> ReplayStats:
    """Publish the log's messages (only ``topics`` if given; ``/clock`` always when present).

    The stack's topics go out in ``namespace`` (None: the one they were recorded in), so a
    log of ``/ehs1`` replays as ``/ehs1/ehs/angle`` or, with ``namespace="/"``, as
    ``/ehs/angle``. ``topics`` are named as in the root namespace. What the log derived
    (the named-field twins, ``/tf``: :data:`~ehs_control.ros.named.DERIVED_TOPICS`) is not
    published: a recorder of the replay derives it again.

    ``rate`` scales the timing (2 = twice as fast); ``loop`` repeats until ``should_stop()``.
    Publishers are created from the file's summary first and given ``delay`` seconds to be
    discovered, so that subscribers do not miss the first messages.
    ``progress(done_s, total_s)`` is called about 10 times a second with log seconds.
    """
    import rclpy

    from ehs_control.ros.loop import low_timer_slack
    from ehs_control.ros.tool_node import LEAN_NODE

    if not rate > 0:
        raise EhsError(f"--rate must be > 0, got {rate}")
    wanted = None if topics is None else {*(canonical(t)[0] for t in topics), TOPIC_CLOCK}
    low_timer_slack()
    stats = ReplayStats()
    rclpy.init(args=None)
    node = rclpy.create_node("ehs_replay", **LEAN_NODE)
    started = time.monotonic()
    try:
        channels, span = _summary(path, wanted)
        ns = namespace if namespace is not None else _recorded_namespace(path)
        rep = _Replay(node, ns, rate, stats)
        for topic, type_name, qos in channels:
            rep.open(topic, type_name, qos, early=True)
        if any(rep.pubs.values()) and delay > 0:  # subscribers discover the publishers first
            time.sleep(delay)
        while True:
            first = rep.one_pass(path, wanted, span, progress, should_stop)
            stats.passes += 1
            if not loop or should_stop() or first is None:
                break
        time.sleep(0.2)  # let the last messages leave before the publishers go
    finally:
        stats.wall_s = time.monotonic() - started
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return stats
