"""The signed operator requests over ROS: arm, reset and e-stop release (docs/security.md).

A std_srvs/Trigger request has no field for a message authentication code, so the operations
that let the pump move again travel on a topic pair of each node, in standard messages:

- ``~/request`` (std_msgs/String): ``ehs1 <op> <nonce> <seq> <stamp_ns> <tag>``, signed with
  the stack's key (:class:`ehs_control.ros.auth.RequestSigner`);
- ``~/request_answer`` (std_msgs/String): the node's signed answer, carrying the request's
  nonce and sequence number (:class:`ehs_control.ros.auth.RequestReceiver`).

:class:`RequestServer` is the node's side (every driver node, the topic controller, the
in-process executive): verified requests call the node's handlers, refused ones are counted,
logged at most once a second, and a stream of them raises the node's diagnostic to ERROR. With
a key, the plain ``~/arm`` and ``~/reset`` Triggers and an unsigned e-stop release
(``/ehs/estop`` false) are refused the same way; with ``auth.insecure`` they act as before.
Stopping (``~/disarm``, ``/ehs/estop`` true) stays open to anyone.

:class:`RequestClient` is the operator's side (``ehs arm|reset|estop --release``, ``ehs up``,
the driver conformance suite): it waits until the node's channel has matched it, publishes,
waits for the answer to its sequence number and publishes a new request (the next number) when
none came within ``retry_s``: the operations are idempotent, and a request sent before the
node's answer writer matched the client is otherwise lost.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.ros.auth import FailureAlarm, RequestReceiver, RequestSigner
from ehs_control.ros.diagnostics import Throttle

__all__ = ["RequestClient", "RequestServer", "request_qos"]

#: The request unanswered this long is published again (with the next sequence number) [s].
RETRY_S = 2.0


def request_qos() -> Any:
    """Reliable, volatile, depth 10: a request is for the node that is up now."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


#: What a handler returns: (success, message), as a Trigger's response.
Handler = Callable[[], tuple[bool, str]]


class RequestServer:
    """A node's request channel; see the module docstring. ``handlers`` maps the operations
    this node serves (of :data:`ehs_control.ros.auth.REQUEST_OPS`) to functions run on the
    node's loop thread; ``loop`` is its :class:`~ehs_control.ros.loop.WaitLoop` (requests are
    taken with its services, not per tick)."""

    def __init__(
        self, node: Any, loop: Any, key: bytes | None, handlers: Mapping[str, Handler]
    ) -> None:
        from std_msgs.msg import String

        self.log = node.get_logger()
        self.key, self.handlers = key, dict(handlers)
        sub = node.create_subscription(String, "~/request", _noop, request_qos())
        loop.add_slow(sub, self.on_request)
        self.pub = node.create_publisher(String, "~/request_answer", request_qos())
        self._String = String
        self.receiver = RequestReceiver(sub.topic_name, key)
        #: plain (unsigned) attempts at what needs a request, refused because a key is in use
        self.counters = {"requests_taken": 0, "unsigned_triggers": 0, "unsigned_estop_releases": 0}
        self.alarm = FailureAlarm()
        self.note = Throttle()

    def on_request(self, msg: Any) -> None:
        """Verify, act, answer (signed); a refused request gets no answer."""
        request = self.receiver.take(str(msg.data))
        if request is None:
            self._noted("request(s) on ~/request without a valid code, stale or replayed")
            return
        self.counters["requests_taken"] += 1
        handler = self.handlers.get(request.op)
        if handler is None:
            ok, message = False, f"{request.op!r} is not an operation of this node"
        else:
            ok, message = handler()
        self.log.info(f"{request.op} (signed request): {'ok' if ok else 'refused'}: {message}")
        self.pub.publish(self._String(data=self.receiver.answer(request, ok, message)))

    def plain_trigger(self, op: str) -> tuple[bool, str] | None:
        """The answer of the plain Trigger ``~/<op>`` when a key is in use (refused, counted),
        or None: ``auth.insecure``, act on it."""
        if self.key is None:
            return None
        self.counters["unsigned_triggers"] += 1
        self._noted(f"plain ~/{op} Trigger call(s)")
        return False, (
            f"refused: ~/{op} needs an authenticated request (ehs {op}: the signed ~/request "
            "channel, docs/security.md); stopping (~/disarm, the e-stop) needs none"
        )

    def plain_release_allowed(self) -> bool:
        """An unsigned e-stop release (``/ehs/estop`` false): True = act on it
        (``auth.insecure``); with a key it is ignored, counted and logged."""
        if self.key is None:
            return True
        self.counters["unsigned_estop_releases"] += 1
        self._noted("unsigned e-stop release(s) (/ehs/estop false; ehs estop --release signs)")
        return False

    @property
    def refused(self) -> int:
        """Every refusal so far: bad requests, plain Triggers and unsigned releases."""
        c = self.counters
        return self.receiver.refused + c["unsigned_triggers"] + c["unsigned_estop_releases"]

    def values(self) -> dict[str, int]:
        """Counters for the node's diagnostics and record meta."""
        out = {f"{k}_requests": v for k, v in self.receiver.counters.items()}
        out.update(self.counters)
        return out

    def alarm_text(self) -> str:
        """The ERROR text for a stream of refusals (1 Hz, by the node's diagnostics), or ''."""
        if not self.alarm(self.refused):
            return ""
        return (
            "; a stream of unauthenticated arm/reset/release requests (refused; someone on the "
            "domain forges, replays or sends them unsigned)"
        )

    def _noted(self, what: str) -> None:
        if self.note():
            v = self.values()
            self.log.error(
                f"refused {what}; so far: {v['unauthenticated_requests']} unauthenticated, "
                f"{v['replayed_requests']} replayed, {v['stale_requests']} stale, "
                f"{v['malformed_requests']} malformed request(s), {v['unsigned_triggers']} "
                f"plain Trigger(s), {v['unsigned_estop_releases']} unsigned release(s)"
            )


class _Channel:
    """One target node's request publisher and answer subscription on the client."""

    def __init__(self, node: Any, path: str, key: bytes | None) -> None:
        from std_msgs.msg import String

        self.node, self._String = node, String
        self.pub = node.create_publisher(String, f"{path}/request", request_qos())
        self.answers: list[str] = []
        self.lock = threading.Lock()
        self.sub = node.create_subscription(
            String, f"{path}/request_answer", self._on_answer, request_qos()
        )
        self.signer = RequestSigner(key, self.pub.topic_name)

    def _on_answer(self, msg: Any) -> None:
        with self.lock:
            self.answers.append(str(msg.data))

    def matched(self) -> bool:
        return self.pub.get_subscription_count() > 0 and self.sub.get_publisher_count() > 0

    def send(self, op: str) -> int:
        seq, text = self.signer.request(op)
        self.pub.publish(self._String(data=text))
        return seq

    def answer_to(self, op: str, seqs: set[int]) -> tuple[bool, str] | None:
        with self.lock:
            answers, self.answers = self.answers, []
        for text in answers:
            got = self.signer.answer(text)
            if got is not None and got[0] == op and got[1] in seqs:
                return got[2], got[3]
        return None

    def close(self) -> None:
        self.node.destroy_publisher(self.pub)
        self.node.destroy_subscription(self.sub)


class RequestClient:
    """Signed requests from one rclpy node (see the module docstring). ``spin(t)`` lets the
    node's callbacks run for up to ``t`` seconds (an executor's ``spin_once``, or a sleep
    when another thread spins it). A channel per target node is kept: creating endpoints
    mid-run costs the running nodes a discovery round each."""

    def __init__(
        self, node: Any, key: bytes | None, spin: Callable[[float], None], retry_s: float = RETRY_S
    ) -> None:
        self.node, self.key, self.spin, self.retry_s = node, key, spin, retry_s
        self.channels: dict[str, _Channel] = {}

    def has_channel(self, path: str) -> bool:
        """Whether node ``path`` (as for :meth:`call`) has a request channel matched now."""
        return self._channel(path).matched()

    def _channel(self, path: str) -> _Channel:
        if path not in self.channels:
            self.channels[path] = _Channel(self.node, path, self.key)
        return self.channels[path]

    def call(
        self,
        path: str,
        op: str,
        timeout: float = 30.0,
        alive: Callable[[], str] | None = None,
    ) -> tuple[bool, str]:
        """Ask node ``path`` (``plant``, ``/ehs1/plant``: relative names resolve in the client
        node's namespace) for ``op``; (success, message) of its signed answer. EhsError if its
        channel never matches, it never answers, or ``alive()`` names a reason to give up."""
        ch = self._channel(path)
        deadline = time.monotonic() + timeout
        while not ch.matched():
            why = alive() if alive is not None else ""
            if why:
                raise EhsError(f"{ch.pub.topic_name}: {why}")
            if time.monotonic() >= deadline:
                raise EhsError(
                    f"{ch.pub.topic_name}: no node's request channel within {timeout:.1f} s (is "
                    "the node up? a node with auth.insecure takes the plain Trigger: --insecure)"
                )
            self.spin(0.05)
        seqs: set[int] = set()
        while time.monotonic() < deadline:
            seqs.add(ch.send(op))
            retry_at = min(time.monotonic() + self.retry_s, deadline)
            while time.monotonic() < retry_at:
                self.spin(0.02)
                got = ch.answer_to(op, seqs)
                if got is not None:
                    return got
        raise EhsError(
            f"{ch.pub.topic_name}: no authenticated answer within {timeout:.1f} s (the node "
            "refuses requests signed with another key: is auth.key_file the stack's?)"
        )

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
        self.channels.clear()


def _noop(_: Any) -> None:
    """Placeholder callback: the wait loop dispatches messages itself."""
