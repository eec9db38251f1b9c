"""A node's full-rate flight record: rows appended per tick, saved as ``.npz`` on exit.

Rows go into preallocated blocks (no per-tick allocation); :meth:`FlightRecord.save` writes
whatever was recorded, so an interrupted run keeps every completed tick. ``ehs up`` joins the
plant's and the controller's records by tick into the run's ``metrics.json``.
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

    def next_row(self) -> np.ndarray:
        """A writable row view for the next tick (filled by the caller)."""
        if self._fill == self._block_rows:
            self._blocks.append(np.full((self._block_rows, len(self.fields)), np.nan))
            self._fill = 0
        row = self._blocks[-1][self._fill]
        self._fill += 1
        self.rows += 1
        return row

    def table(self) -> np.ndarray:
        """All rows recorded so far, (rows, fields)."""
        if not self._blocks:
            return np.zeros((0, len(self.fields)))
        return np.concatenate(self._blocks)[: self.rows]

    def save(self, path: str | Path, meta: dict[str, Any]) -> Path:
        """Write ``path`` (.npz): ``data`` (rows, fields), ``fields`` and ``meta`` (JSON text)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part.npz")
        np.savez(
            tmp,
            data=self.table(),
            fields=np.array(self.fields),
            meta=np.array(json.dumps(meta, default=str)),
        )
        tmp.replace(path)
        return path


def load_record(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(columns by name, meta) of a record written by :meth:`FlightRecord.save`."""
    with np.load(path, allow_pickle=False) as z:
        data, fields, meta = z["data"], [str(f) for f in z["fields"]], json.loads(str(z["meta"]))
    return {f: data[:, i] for i, f in enumerate(fields)}, meta
