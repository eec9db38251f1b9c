"""Writing a run to disk: ``metrics.json``, ``timeseries.csv``, ``params.yaml`` and PNG plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ehs_sim.core.engine import RunResult

__all__ = ["write_csv", "write_json", "write_run"]


def write_json(path: Path, obj: Any) -> None:
    """Strict JSON (no NaN), indented, newline-terminated."""
    path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_csv(path: Path, columns: dict[str, np.ndarray], every: int = 1) -> int:
    """A header row of column names and one row per ``every``-th sample; returns the row count.

    Plain comma-separated text with 9 significant digits, NaN written as ``nan``: pandas
    (``read_csv``), numpy and spreadsheets open it directly.
    """
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float)[::every] for n in names])
    np.savetxt(path, data, delimiter=",", fmt="%.9g", header=",".join(names), comments="")
    return int(data.shape[0])


def write_run(
    result: RunResult,
    out_dir: Path,
    *,
    every: int = 10,
    plots: bool = True,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write everything about ``result`` into ``out_dir``; returns the metrics.

    ``extra`` entries are added to ``metrics.json`` (``ehs up`` adds the nodes' counters).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = result.metrics()
    metrics["timeseries_every"] = every
    metrics.update(extra or {})
    write_json(out_dir / "metrics.json", metrics)
    (out_dir / "params.yaml").write_text(result.config.to_ros_yaml())
    write_csv(out_dir / "timeseries.csv", result.columns(), every)
    if plots:
        from ehs_sim.tools.plots import plot_run  # matplotlib only when plotting

        plot_run(result, out_dir)
    return metrics
