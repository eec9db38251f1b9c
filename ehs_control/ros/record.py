"""A node's full-rate flight record: rows appended per tick, saved as ``.npz`` on exit.

Rows go into preallocated blocks (no per-tick allocation); :meth:`FlightRecord.save` writes
whatever was recorded, so an interrupted run keeps every completed tick. With
:meth:`FlightRecord.spool_to`, the rows are also appended to ``<record>.rows`` (raw float64,
fields in ``<record>.rows.json``) at every :meth:`FlightRecord.flush` (the nodes flush at 1 Hz):
a SIGKILLed node leaves everything up to its last flush, and :func:`load_record` reads that
when the ``.npz`` is missing. ``ehs up`` joins the plant's and the controller's records by tick
into the run's ``metrics.json``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FlightRecord", "load_record"]

BLOCK_ROWS = 65536


class FlightRecord:
    """Append-only table of float64 rows with named columns."""

    def __init__(self, fields: Sequence[str], block_rows: int = BLOCK_ROWS) -> None:
        self.fields = tuple(fields)
        self._blocks: list[np.ndarray] = []
        self._block_rows = block_rows
        self._fill = block_rows
        self.rows = 0
        self._spool: Any = None
        self._spool_path: Path | None = None
        self._spooled = 0

    def spool_to(self, path: str | Path, meta: dict[str, Any]) -> None:
        """Append the rows to ``<path>.rows`` at each :meth:`flush` (crash safety)."""
        self._spool_path = _spool_path(path)
        self._spool_path.parent.mkdir(parents=True, exist_ok=True)
        header = {"fields": list(self.fields), "meta": meta}
        _spool_header(path).write_text(json.dumps(header, default=str))
        self._spool = self._spool_path.open("wb")

    def flush(self) -> None:
        """Write the rows recorded since the last flush to the spool (if any)."""
        if self._spool is None or self._spooled == self.rows:
            return
        start, n = self._spooled, self.rows
        b = self._block_rows
        for i in range(start // b, (n - 1) // b + 1):
            lo, hi = max(start - i * b, 0), min(n - i * b, b)
            self._spool.write(self._blocks[i][lo:hi].tobytes())
        self._spool.flush()
        self._spooled = n

    def next_row(self) -> np.ndarray:
        """A writable row view for the next tick, all NaN (filled by the caller).

        A block is allocated empty and each row set to NaN when it is handed out: filling a
        whole block at once (65,536 rows, 24 MB for the controller) touched every page in one
        period, 7-80 ms measured at a controller's tick 0 and again every 6.5 s at 10 kHz."""
        if self._fill == self._block_rows:
            self._blocks.append(np.empty((self._block_rows, len(self.fields))))
            self._fill = 0
        row = self._blocks[-1][self._fill]
        row.fill(np.nan)
        self._fill += 1
        self.rows += 1
        return row

    def table(self) -> np.ndarray:
        """All rows recorded so far, (rows, fields)."""
        if not self._blocks:
            return np.zeros((0, len(self.fields)))
        return np.concatenate(self._blocks)[: self.rows]

    def save(self, path: str | Path, meta: dict[str, Any]) -> Path:
        """Write ``path`` (.npz): ``data`` (rows, fields), ``fields`` and ``meta`` (JSON text);
        written whole under ``<path>.part.npz`` and renamed (removed if the write fails)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part.npz")
        try:
            np.savez(
                tmp,
                data=self.table(),
                fields=np.array(self.fields),
                meta=np.array(json.dumps(meta, default=str)),
            )
            tmp.replace(path)
        except BaseException:  # (a full disk): no torn .part.npz; the spool stays for load_record
            tmp.unlink(missing_ok=True)
            raise
        if self._spool is not None:  # the complete record replaces the spool
            self._spool.close()
            self._spool = None
            self._spool_path.unlink(missing_ok=True)
            _spool_header(path).unlink(missing_ok=True)
        return path


def _spool_path(path: str | Path) -> Path:
    return Path(str(path) + ".rows")


def _spool_header(path: str | Path) -> Path:
    return Path(str(path) + ".rows.json")


def load_record(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(columns by name, meta) of a record written by :meth:`FlightRecord.save`; without the
    ``.npz`` (the node was killed), of its spool, with ``meta["complete"] = False`` and
    ``meta["spooled"] = True``."""
    if not Path(path).exists() and _spool_path(path).exists():
        header = json.loads(_spool_header(path).read_text())
        fields = header["fields"]
        raw = np.fromfile(_spool_path(path), dtype=np.float64)
        data = raw[: raw.size - raw.size % len(fields)].reshape(-1, len(fields))
        meta = header["meta"] | {"complete": False, "spooled": True}
        return {f: data[:, i] for i, f in enumerate(fields)}, meta
    with np.load(path, allow_pickle=False) as z:
        data, fields, meta = z["data"], [str(f) for f in z["fields"]], json.loads(str(z["meta"]))
    return {f: data[:, i] for i, f in enumerate(fields)}, meta
