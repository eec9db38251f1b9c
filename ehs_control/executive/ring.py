"""A preallocated single-producer single-consumer ring of per-tick rows, optionally shared.

The real-time loop writes one row per period (:meth:`TickRing.push`: copies into preallocated
arrays, no allocation, no lock); a consumer takes what has been written since its last call
(:meth:`TickRing.take`). The head is written by the producer only, the tail by the consumer
only, and the row before the head, so neither side can block the other. A full ring is never
waited on in wall-clock mode: the row is dropped and counted (``overflows``); lockstep may ask
:meth:`has_room` first and wait instead.

With ``shared=True`` the arrays live in POSIX shared memory (:mod:`multiprocessing.shared_memory`)
and another process attaches to them by :attr:`name` (:meth:`TickRing.attach`): the recorder
and publisher then run in their own process and cannot take the loop's GIL. The producer's two
stores (row, then head) become visible in that order on x86-64 and other total-store-order
machines; the consumer reads the head, then the rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from multiprocessing import shared_memory

import numpy as np

__all__ = ["TickRing"]

#: control block: head (rows pushed), tail (rows taken), overflows, done flag
_HEAD, _TAIL, _OVERFLOWS, _DONE = range(4)


class TickRing:
    """``capacity`` rows of named float64 ``fields`` plus an int64 stamp [ns] per row."""

    def __init__(
        self,
        fields: Sequence[str],
        capacity: int = 1 << 16,
        shared: bool = False,
        _name: str | None = None,
    ) -> None:
        if capacity < 2:
            raise ValueError(f"ring capacity must be >= 2, got {capacity}")
        self.fields = tuple(fields)
        self.index = {name: i for i, name in enumerate(self.fields)}
        self.capacity = cap = int(capacity)
        nf = len(self.fields)
        nbytes = 8 * (4 + cap + cap * nf)
        self.shm: shared_memory.SharedMemory | None = None
        self._owner = False
        if shared or _name is not None:
            if _name is None:
                self.shm = shared_memory.SharedMemory(create=True, size=nbytes)
                self._owner = True
            else:
                self.shm = shared_memory.SharedMemory(name=_name)
            buf = self.shm.buf
        else:
            buf = bytearray(nbytes)
        self.ctl = np.ndarray((4,), np.int64, buf, 0)
        #: the same control block as Python ints (a memoryview: 4-5x cheaper per access than
        #: numpy's scalars, on the loop's per-tick path)
        self._ctl = memoryview(buf)[:32].cast("q")
        self.stamps = np.ndarray((cap,), np.int64, buf, 32)
        self.data = np.ndarray((cap, nf), np.float64, buf, 32 + 8 * cap)
        if _name is None:
            self.ctl[:] = 0
            self.data[:] = np.nan

    @classmethod
    def attach(cls, name: str, fields: Sequence[str], capacity: int) -> TickRing:
        """The ring another process created (``ring.name``)."""
        return cls(fields, capacity, _name=name)

    @property
    def name(self) -> str:
        return "" if self.shm is None else self.shm.name

    @property
    def overflows(self) -> int:
        return int(self.ctl[_OVERFLOWS])

    @property
    def done(self) -> bool:
        """The producer has pushed its last row."""
        return bool(self.ctl[_DONE])

    def finish(self) -> None:
        self.ctl[_DONE] = 1

    def has_room(self) -> bool:
        ctl = self.ctl
        return ctl[_HEAD] - ctl[_TAIL] < self.capacity

    def push(self, stamp_ns: int, row: np.ndarray) -> bool:
        """Append one row (copied); False (and counted) if the ring is full."""
        ctl = self._ctl
        head = ctl[_HEAD]
        if head - ctl[_TAIL] >= self.capacity:
            ctl[_OVERFLOWS] += 1
            return False
        i = head % self.capacity
        self.data[i] = row
        self.stamps[i] = stamp_ns
        ctl[_HEAD] = head + 1  # publish the row only once it is complete
        return True

    def push_block(self, stamps_ns: np.ndarray, rows: np.ndarray) -> bool:
        """Append several rows at once (copied); False (all counted) if they do not fit."""
        ctl = self.ctl
        head, n, cap = int(ctl[_HEAD]), len(stamps_ns), self.capacity
        if head + n - ctl[_TAIL] > cap:
            ctl[_OVERFLOWS] += n
            return False
        i = head % cap
        first = min(n, cap - i)  # up to the end of the arrays, then from their start
        self.data[i : i + first], self.stamps[i : i + first] = rows[:first], stamps_ns[:first]
        self.data[: n - first], self.stamps[: n - first] = rows[first:], stamps_ns[first:]
        ctl[_HEAD] = head + n  # publish the rows only once they are complete
        return True

    def take(self, limit: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, rows) pushed since the last take, oldest first (copies), at most ``limit``."""
        ctl = self.ctl
        tail, head = int(ctl[_TAIL]), int(ctl[_HEAD])
        n = head - tail if limit is None else min(head - tail, limit)
        if n <= 0:
            return self.stamps[:0].copy(), self.data[:0].copy()
        idx = np.arange(tail, tail + n) % self.capacity
        stamps, rows = self.stamps[idx], self.data[idx]
        ctl[_TAIL] = tail + n
        return stamps, rows

    def __len__(self) -> int:
        return int(self.ctl[_HEAD] - self.ctl[_TAIL])

    def close(self) -> None:
        """Detach (and remove the segment if this ring created it)."""
        if self.shm is None:
            return
        self._ctl.release()
        del self.ctl, self._ctl, self.stamps, self.data
        self.shm.close()
        if self._owner:
            self.shm.unlink()
        self.shm = None
