"""The nodes' full-rate record: every row starts NaN (a caller that fills only some columns
leaves the rest NaN), across blocks, saved and spooled the same."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ehs_control.ros.record import FlightRecord, load_record


def test_rows_start_nan_across_blocks_and_round_trip(tmp_path: Path) -> None:
    dirty = FlightRecord(("a", "b", "c"), block_rows=4)
    for _ in range(10):  # memory a later record's empty blocks may be given back
        dirty.next_row()[:] = 7.0
    del dirty
    rec = FlightRecord(("a", "b", "c"), block_rows=4)
    rec.spool_to(tmp_path / "r.npz", {"node": "test"})
    for k in range(10):
        row = rec.next_row()
        assert np.isnan(row).all()
        row[0] = k
        if k % 2:
            row[1] = 10 * k  # c never, b on odd ticks
        if k == 5:
            rec.flush()
    rec.flush()
    spooled, meta = load_record(tmp_path / "r.npz")  # from the spool: no .npz yet
    assert meta["spooled"] and spooled["a"].tolist() == list(range(10))
    rec.save(tmp_path / "r.npz", {"node": "test"})
    cols, _ = load_record(tmp_path / "r.npz")
    for got in (spooled, cols):
        assert got["a"].tolist() == list(range(10))
        assert np.array_equal(got["b"][1::2], 10.0 * np.arange(1, 10, 2))
        assert np.isnan(got["b"][::2]).all() and np.isnan(got["c"]).all()
    assert rec.table().shape == (10, 3)
