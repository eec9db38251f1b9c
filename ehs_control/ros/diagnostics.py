"""Loop timing statistics and their ``diagnostic_msgs/DiagnosticArray`` form.

:class:`TimingStats` keeps the last ``window`` samples of a duration (tick period, per-tick work,
measurement age) and reports p50/p99/max in microseconds, the way a real-time loop is judged.
:class:`Throttle` lets a repeated event (refused commands, ignored samples) be logged at most
once a period.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["Throttle", "TimingStats", "diagnostic_array"]


class Throttle:
    """True at most once every ``period`` seconds of the monotonic clock (the first call: True)."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._next = 0.0

    def __call__(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + self.period
        return True


class TimingStats:
    """Ring buffer of durations [ns]; percentiles over the buffer, counts over the whole run."""

    def __init__(self, window: int = 20000) -> None:
        self._buf = np.zeros(window, dtype=np.int64)
        self._n = 0

    def add(self, ns: int) -> None:
        self._buf[self._n % self._buf.size] = ns
        self._n += 1

    @property
    def count(self) -> int:
        return self._n

    def summary_us(self) -> dict[str, float | None]:
        """``{p50, p99, max}`` in microseconds over the window (None before the first sample)."""
        data = self._buf[: min(self._n, self._buf.size)]
        if data.size == 0:
            return {"p50": None, "p99": None, "max": None}
        p50, p99 = np.percentile(data, [50, 99])
        return {"p50": float(p50) / 1e3, "p99": float(p99) / 1e3, "max": float(data.max()) / 1e3}


def diagnostic_array(
    stamp_ns: int, name: str, hardware_id: str, level: int, message: str, values: Mapping[str, Any]
) -> Any:
    """A one-status ``DiagnosticArray`` (level: 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    msg = DiagnosticArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    status = DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id=hardware_id
    )
    status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
    msg.status = [status]
    return msg


def _text(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)
