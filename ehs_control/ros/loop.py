"""A lean single-threaded event loop over an rcl wait set, and the node process runner.

Why not an rclpy executor: at 10 kHz the executors' per-callback machinery (tasks, generators,
guard conditions) is most of the budget. ``SingleThreadedExecutor.spin`` reached about 4,100
round trips/s between two processes and ``EventsExecutor`` hangs when spun without a timeout
(``../shared/design/ros-on-pypi.md``). This loop waits on the hot subscriptions only, takes
serialized messages and calls plain functions; services (parameters, ours) are polled from a
second wait set at most every ``service_period`` seconds, so they cost nothing per tick.

Signals: SIGINT and SIGTERM set :attr:`WaitLoop.stop_requested`; waits are bounded by
``max_wait`` so the flag is seen within that time. Nodes then finish their record and exit 0.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from ehs_control.core.errors import ConfigError, EhsError

__all__ = [
    "SubscriberGate",
    "WaitLoop",
    "background_priority",
    "flush_publishers",
    "low_timer_slack",
    "run_node",
    "settle_garbage",
    "wait_for_subscribers",
]

#: How long a node that is going away waits, in all, for its reliable readers to acknowledge
#: what it published [s] (below ``ehs up``'s grace period before SIGKILL).
FLUSH_TIMEOUT_S = 5.0


def _take_all(sub: Any, handler: Callable[..., None], with_info: bool = False) -> int:
    """Take and handle every queued message of ``sub``; returns how many.

    ``with_info``: the handler also gets rmw's message info (``source_timestamp``,
    ``received_timestamp`` [ns, system clock], ``publication_sequence_number``).
    """
    n = 0
    take = sub.handle.take_message
    while (taken := take(sub.msg_type, sub.raw)) is not None:
        if with_info:
            handler(taken[0], taken[1])
        else:
            handler(taken[0])
        n += 1
    return n


def wait_for_subscribers(
    loop: WaitLoop, needs: Sequence[tuple[Any, int]], what: str, note_every: float = 5.0
) -> bool:
    """Serve the loop until every ``(publisher, count)`` has at least ``count`` subscribers.

    Returns False if a stop was requested first. Logs what is missing every ``note_every`` s.
    """
    next_note = time.monotonic() + note_every
    while not all(pub.get_subscription_count() >= n for pub, n in needs):
        if loop.stop_requested:
            return False
        loop.spin_once(0.01)
        if time.monotonic() >= next_note:
            next_note += note_every
            missing = [
                f"{pub.topic_name} {pub.get_subscription_count()}/{n}"
                for pub, n in needs
                if pub.get_subscription_count() < n
            ]
            loop.node.get_logger().info(f"waiting for {what}: {', '.join(missing)}")
    return True


def low_timer_slack() -> None:
    """Set this thread's timer slack to 1 ns (Linux; inherited by threads created later).

    The default 50 us slack lets the kernel defer every timed wait, which is half a 10 kHz
    period: measured here, an rcl ``wait(0)`` took 80 us with the default and 27 us with 1 ns.
    """
    try:
        import ctypes

        ctypes.CDLL(None).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


def background_priority(nice: int = 19, idle: bool = True, avoid_cpu: int = -1) -> str:
    """Make every thread of this process (and the threads they start) yield the CPU to the
    control loops: ``SCHED_IDLE`` if ``idle`` (it runs only on a core that would otherwise be
    idle, and a waking normal task preempts it at once), else (or where refused) niceness
    ``nice``; off CPU ``avoid_cpu`` (the pinned loop's) when >= 0. Returns what was applied.

    Per thread, because Linux keeps the policy and the niceness per thread: DDS's receive and
    event threads may exist before the caller's code runs.

    ``idle=False`` also ends an earlier ``SCHED_IDLE`` (back to normal scheduling at ``nice``):
    a process that finishes its file once the loops have stopped must not wait for an idle
    core on a busy machine (a ``SCHED_IDLE`` task gets about 0.3 % of a contended CPU).
    """
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    applied = ""
    for tid in tids:
        try:
            if avoid_cpu >= 0 and (others := os.sched_getaffinity(tid) - {avoid_cpu}):
                os.sched_setaffinity(tid, others)
            if idle:
                os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
                applied = "SCHED_IDLE"
                continue
            if os.sched_getscheduler(tid) == os.SCHED_IDLE:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            pass
        try:
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), nice))
            applied = applied or f"nice {nice}"
        except (OSError, AttributeError):
            pass
    return applied


class SubscriberGate:
    """Whether a publisher has subscribers, re-checked at most every ``period`` seconds.

    Optional per-tick topics (truth, controller state, /clock) are only serialized and sent
    while someone listens; in lockstep a late subscriber costs at most one re-sent sample.
    """

    def __init__(self, publisher: Any, period: float = 0.25) -> None:
        self.publisher, self.period = publisher, period
        self._next = 0.0
        self._open = False

    def refresh(self) -> None:
        """Re-check at the next use (after waiting for subscribers to match)."""
        self._next = 0.0

    def __bool__(self) -> bool:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.period
            self._open = self.publisher.get_subscription_count() > 0
        return self._open


class WaitLoop:
    """Wait on subscriptions, dispatch each taken message to its handler in arrival order."""

    def __init__(self, node: Any, max_wait: float = 0.05, service_period: float = 0.05) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self._rclpy = _rclpy
        self.node = node
        self.max_wait = max_wait
        self.service_period = service_period
        self._subs: list[tuple[Any, Callable[..., None], bool]] = []
        self._ws = None
        self._service_ws = None
        self._services: list[Any] = []
        self._slow: list[tuple[Any, Callable[..., None]]] = []
        self._next_service_poll = 0.0
        self.stop_requested = False

    def add(self, subscription: Any, handler: Callable[..., None], with_info: bool = False) -> None:
        """Call ``handler(message)`` (bytes for raw subscriptions) for each message taken;
        ``handler(message, info)`` with rmw's message info if ``with_info``."""
        self._subs.append((subscription, handler, with_info))
        self._ws = self._rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.node.context.handle)

    def add_slow(self, subscription: Any, handler: Callable[..., None]) -> None:
        """Call ``handler(message)`` for each message of a low-rate subscription (operator
        requests), taken with the services (:meth:`poll_services`), not waited on per tick."""
        self._slow.append((subscription, handler))

    def spin_once(self, timeout: float) -> int:
        """Wait up to ``timeout`` s (capped at ``max_wait``) and handle what arrived.

        Returns the number of messages handled.
        """
        self.poll_services_if_due()
        ws = self._ws
        if ws is None:
            time.sleep(max(0.0, min(timeout, self.max_wait)))
            return 0
        ws.clear_entities()
        for sub, _, _ in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(max(0.0, min(timeout, self.max_wait)) * 1e9))
        ready = ws.get_ready_entities("subscription")
        if not ready:
            return 0
        return sum(
            _take_all(sub, h, info) for sub, h, info in self._subs if sub.handle.pointer in ready
        )

    def drain(self) -> int:
        """Handle every message already received, without waiting (a few us when empty).

        Deadline loops call this at each tick, so a loop that runs late still sees the newest
        sample instead of leaving it in the queue. Services are served here too when due: a
        loop that is always behind never waits in :meth:`spin_once`, and its ``~/arm`` went
        unanswered on a loaded machine.
        """
        self.poll_services_if_due()
        return sum(_take_all(sub, h, info) for sub, h, info in self._subs)

    def poll_services_if_due(self) -> None:
        """:meth:`poll_services` at most every ``service_period`` seconds."""
        now = time.monotonic()
        if now >= self._next_service_poll:
            self._next_service_poll = now + self.service_period
            self.poll_services()

    def sleep_until(self, deadline_ns: int) -> int:
        """Handle messages until the system clock reaches ``deadline_ns``; returns the time then.

        Returns at once (with the current time) when the deadline has passed, or when a stop
        was requested.
        """
        now = time.time_ns()
        while now < deadline_ns and not self.stop_requested:
            self.spin_once((deadline_ns - now) / 1e9)
            now = time.time_ns()
        return now

    def poll_services(self) -> None:
        """Serve pending requests of every service of the node (parameter services included)
        and the messages of the :meth:`add_slow` subscriptions."""
        for sub, handler in self._slow:
            _take_all(sub, handler)
        services = list(self.node.services)
        if not services:
            return
        if services != self._services:
            self._services = services
            self._service_ws = self._rclpy.WaitSet(
                0, 0, 0, 0, len(services), 0, self.node.context.handle
            )
        ws = self._service_ws
        ws.clear_entities()
        for srv in services:
            ws.add_service(srv.handle)
        ws.wait(0)
        ready = ws.get_ready_entities("service")
        for srv in services:
            if srv.handle.pointer not in ready:
                continue
            with srv.handle:
                taken = srv.handle.service_take_request(srv.srv_type.Request)
            if taken is None or taken[0] is None:
                continue
            request, header = taken
            response = srv.callback(request, srv.srv_type.Response())
            srv.send_response(response, header)

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM request a clean stop instead of raising inside a callback."""

        def _stop(signum: int, frame: Any) -> None:
            del frame
            self.stop_requested = True
            self.node.get_logger().info(f"{signal.Signals(signum).name}: stopping")

        signal.signal(signal.SIGINT, _stop)
        signal.signal(signal.SIGTERM, _stop)


def run_node(
    name: str, build: Callable[[Any], Any], usage: str, argv: Sequence[str] | None = None
) -> int:
    """Process entry point shared by the nodes: init rclpy, build, run, always clean up.

    ``build(node)`` returns an object with ``run()`` (blocking until done or stopped) and
    ``close()`` (persist records; called even after an error). Invalid parameters, and a
    record that cannot be saved (a full disk), give exit code 2 and one error line.
    ``-h``/``--help`` prints ``usage``.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    args = list(sys.argv if argv is None else argv)
    own = args[1 : args.index("--ros-args")] if "--ros-args" in args else args[1:]
    if "-h" in own or "--help" in own:
        print(usage)
        return 0
    low_timer_slack()  # before rclpy.init, so that the DDS threads inherit it
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    app = None
    code = 0
    try:
        node = rclpy.create_node(name, start_parameter_services=True)
        app = build(node)
        settle_garbage()
        app.run()
    except (ConfigError, EhsError) as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        code = 0
    finally:
        # Closing: a second Ctrl-C (a terminal signals the whole group, then ``ros2 launch``
        # signals each process) must not cut the flush short, nor arrive once the interpreter
        # has restored SIGINT's default handler at exit (the node would die by the signal).
        # SIGTERM still ends a close that hangs.
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        if app is not None:
            try:
                app.close()
            except (OSError, EhsError) as err:  # its record or log cannot be saved (disk full)
                if isinstance(err, OSError):
                    where = f" {err.filename}" if err.filename else ""
                    err = f"cannot save its record{where}: {err.strerror or err}"
                print(f"{name}: error: {err}", file=sys.stderr)
                code = 2
        if node is not None:
            flush_publishers(node)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def settle_garbage() -> None:
    """Before a node's loop: collect once, then freeze what is left (``gc.freeze``), so the
    collector never again traverses the objects of the set-up (numba's, rclpy's, the law's).
    Measured in a controller node: full collections inside the run took 50-65 ms, 15-17 ms
    after this; the loop's own garbage is still collected."""
    import gc

    gc.collect()
    gc.freeze()


def flush_publishers(node: Any, timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
    """Before ``node`` goes away: wait until every matched reliable reader has acknowledged
    everything its publishers sent (``rmw_publisher_wait_for_all_acked``), at most
    ``timeout_s`` in all. A destroyed writer can no longer repair a sample its reader missed,
    so without this the last ticks of a lockstep run (up to ``plant.ros.recorder_window``)
    could be missing from the recorder's log. Best-effort writers return at once. Logs the
    topics still unacknowledged at the deadline; True if none."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    pending = []
    for pub in list(node.publishers):
        left = max(deadline - time.monotonic(), 0.0)
        try:
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                pending.append(pub.topic_name)
        except Exception:  # noqa: BLE001 - a publisher already torn down has nothing to flush
            continue
    if pending:
        node.get_logger().warning(
            f"not acknowledged within {timeout_s:g} s by every reader: {', '.join(pending)}"
        )
    return not pending
