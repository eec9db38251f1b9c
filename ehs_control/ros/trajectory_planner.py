"""JointTrajectory messages checked and tabulated off the loop (issue 25, item 4).

A controller's loop thread only reads the first bytes of a serialized
``trajectory_msgs/JointTrajectory`` (:func:`~ehs_control.ros.wire.peek_joint_trajectory`: a few
microseconds whatever its size) and refuses one with more than ``ros.max_trajectory_points``
points, or more bytes than that many points can take, with the reason. Everything else runs in
a worker *process* (:class:`TrajectoryPlanner`), which cannot hold the loop's GIL: decoding the
points, the checks of :func:`~ehs_control.core.reference.checked_waypoints`, the quintic
segments, and the tabulation (the topic controller's first block of reference rows; the
in-process executive's whole table from the start tick on, written into shared memory). The
loop takes the finished reference at a tick boundary, when it is ready; it never waits for one.

A request names the tick ``first`` where the new reference takes over and the reference state
(y_d, y_d', y_d'') in force there; a plan that comes back after the loop passed ``first`` is
planned again further ahead (:func:`next_lead`: four times the lead, or twice the ticks the
plan took, at most :data:`MAX_TRIES` times). At most one request is in the worker and one
waits; a newer one replaces the waiting one (counted as superseded), so a flood of messages
costs no memory.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
import threading
from collections import deque
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.reference import TickSampler, checked_waypoints
from ehs_control.ros import wire
from ehs_control.ros.trajectory_points import joint_trajectory_points_from_bytes

__all__ = [
    "LEAD_TICKS",
    "MAX_TRIES",
    "PlanRequest",
    "PlanResult",
    "TrajectoryPlanner",
    "next_lead",
    "start_tick",
    "table_buffer",
]

#: A trajectory stamped 0 (or in the past) starts this many ticks after the loop's tick when it
#: arrives (20 ms at 10 kHz): time for the worker to plan it.
LEAD_TICKS = 200
#: How often a plan that came back too late is planned again, each time 4x further ahead.
MAX_TRIES = 6
#: Serialized bytes a point for one joint may take at most (its four arrays, alignment and
#: time_from_start: 64 for one value each), with margin; plus the header's.
BYTES_PER_POINT = 200
HEADER_BYTES = 4096
_STOP = object()


@dataclass
class PlanRequest:
    """What the worker plans: the message's bytes (for ``joint``), where the reference takes
    over (tick ``first``, at ``state`` = (y_d, y_d', y_d'') of the reference in force there) and the
    limits it is checked against. ``table``: (shared-memory name, rows) of an (rows x 4)
    float64 table to fill from row ``first`` on; None = return a :class:`TickSampler`."""

    seq: int
    data: bytes
    joint: str
    first: int
    state: tuple[float, float, float]
    angle_limit: float
    design_speed: float
    period: float
    table: tuple[str, int] | None = None
    tries: int = 1
    #: the loop's tick when the request was made
    planned_at: int = 0
    #: the caller's own (its reference generation, the lead used): returned with the result
    tag: Any = None


@dataclass
class PlanResult:
    """A plan: ``error`` = '' and ``sampler`` (t = 0 at tick ``first``, its first block of
    rows computed) or the table rows written; else the reason it was refused."""

    request: PlanRequest
    error: str = ""
    sampler: TickSampler | None = None
    describe: dict[str, Any] = field(default_factory=dict)


def plan(req: PlanRequest) -> PlanResult:
    """Decode, check and tabulate ``req`` (what the worker process runs)."""
    try:
        points = joint_trajectory_points_from_bytes(req.data, req.joint)
        traj = checked_waypoints(points, req.state, req.angle_limit, req.design_speed)
    except EhsError as err:
        return PlanResult(req, error=str(err))
    out = PlanResult(req, describe=traj.describe())
    if req.table is None:
        out.sampler = TickSampler(traj, req.period, req.first * req.period)
        out.sampler.at_tick(req.first)  # the first block: not computed inside a period
        return out
    name, rows = req.table
    shm = shared_memory.SharedMemory(name=name)
    try:
        table = np.ndarray((rows, 4), np.float64, shm.buf)
        table[req.first :] = traj.sample(np.arange(rows - req.first) * req.period)
        del table
    finally:
        shm.close()
    return out


def _worker_main(conn: Any) -> None:
    """The worker process: plan each request received, send the result back. It ignores
    SIGINT (Ctrl-C, or ``ros2 launch`` signalling the process group): its parent ends it by
    closing the pipe, or terminates it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        if req is None:
            return
        try:
            result = plan(req)
        except Exception as err:  # noqa: BLE001 - a bad message must not end the worker
            result = PlanResult(req, error=f"internal error: {type(err).__name__}: {err}")
        conn.send(result)


def _start_ignoring_sigint(proc: Any) -> None:
    """Start ``proc`` with SIGINT ignored from its first instruction (an ignored signal stays
    ignored across exec, so a Ctrl-C to the process group during its imports is no traceback);
    the caller's own handler is restored at once. Off the main thread it just starts."""
    if threading.current_thread() is not threading.main_thread():
        proc.start()
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc.start()
    finally:
        signal.signal(signal.SIGINT, old)


class TrajectoryPlanner:
    """The worker process and a courier thread that feeds it; see the module docstring.

    :meth:`admit` and :meth:`submit` are called on the loop's thread (neither blocks nor
    decodes); :meth:`poll` there too, at a tick boundary. The courier thread only waits on the
    pipe (the GIL released) and hands over the (small) result."""

    def __init__(self, max_points: int, joint: str) -> None:
        self.max_points = int(max_points)
        self.joint = joint
        self.max_bytes = HEADER_BYTES + BYTES_PER_POINT * self.max_points
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no rclpy state copied
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_worker_main, args=(child,), name="ehs-trajectory", daemon=True
        )
        _start_ignoring_sigint(self._proc)
        child.close()
        self._waiting: deque[PlanRequest] = deque(maxlen=1)
        self._wake: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._results: deque[PlanResult] = deque()
        self.in_worker = False
        self.counters = {"superseded_trajectories": 0, "oversized_trajectories": 0}
        self._thread = threading.Thread(target=self._courier, name="ehs-plan-courier", daemon=True)
        self._thread.start()

    def admit(self, data: bytes) -> str:
        """Why the message cannot be planned ('' = it can): more points or bytes than the
        cap, or a start that does not read as a JointTrajectory. Reads its first bytes only."""
        try:
            _, n_names, n_points = wire.peek_joint_trajectory(data)
        except wire.WireError as err:
            return str(err)
        if n_names != 1:
            return f"joint_names must be [{self.joint!r}], got {n_names} names"
        if n_points > self.max_points or len(data) > self.max_bytes:
            self.counters["oversized_trajectories"] += 1
            return (
                f"{n_points} points in {len(data)} bytes: more than ros.max_trajectory_points "
                f"= {self.max_points} ({self.max_bytes} bytes)"
            )
        return ""

    def submit(self, req: PlanRequest) -> None:
        """Queue ``req`` for the worker (replaces one still waiting); returns at once."""
        if self._waiting:
            self.counters["superseded_trajectories"] += 1
        self._waiting.append(req)
        self._wake.put(None)

    def poll(self) -> PlanResult | None:
        """The next finished plan, or None (at once)."""
        try:
            return self._results.popleft()
        except IndexError:
            return None

    @property
    def busy(self) -> bool:
        """Whether a request waits, is in the worker, or has a result not yet taken."""
        return bool(self._waiting) or self.in_worker or bool(self._results)

    def _courier(self) -> None:
        while self._wake.get() is not _STOP:
            try:
                req = self._waiting.popleft()
            except IndexError:
                continue  # taken by an earlier wake-up
            self.in_worker = True
            try:
                self._conn.send(req)
                result = self._conn.recv()
            except (EOFError, OSError) as err:
                result = PlanResult(req, error=f"the trajectory worker is gone ({err!r})")
                self._results.append(result)
                self.in_worker = False
                return
            self._results.append(result)
            self.in_worker = False

    def close(self) -> None:
        """Stop the courier and the worker."""
        self._wake.put(_STOP)
        self._thread.join(timeout=5.0)
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        self._conn.close()


def next_lead(lead: int, planned_at: int, now: int) -> int:
    """The lead [ticks] for planning again a request made at tick ``planned_at`` with ``lead``
    that came back at tick ``now``, after its start: 4x, or twice the ticks the plan took."""
    return max(4 * lead, 2 * (now - planned_at))


def start_tick(stamp_ns: int, epoch_ns: int, period_ns: int, now_tick: int, lead: int) -> int:
    """The tick a trajectory stamped ``stamp_ns`` (0 = at once) takes over at: its stamp on
    the tick grid from ``epoch_ns``, but at least ``lead`` ticks after ``now_tick``."""
    wanted = -(-(stamp_ns - epoch_ns) // period_ns) if stamp_ns else 0
    return max(wanted, now_tick + lead)


def table_buffer(rows: int) -> tuple[shared_memory.SharedMemory, np.ndarray]:
    """A (rows x 4) float64 reference table in shared memory, for the worker to fill."""
    shm = shared_memory.SharedMemory(create=True, size=max(rows, 1) * 32)
    return shm, np.ndarray((rows, 4), np.float64, shm.buf)
