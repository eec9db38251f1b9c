"""Many offline runs, on this machine's cores or on a Dask cluster, streamed and resumable.

The one runner behind ``ehs montecarlo`` and ``ehs sweep``: each task is a run id with its
parameter overrides; each law runs it (``ehs simulate``'s engine, :func:`run_task`), and the
rows (the overrides and every metric, stable or not) come back as runs finish. Where they go:

- ``runs.jsonl`` gets each finished task's rows at once (a study killed midway keeps what
  finished; started again with the same settings it skips the tasks already there: a task is
  known by a hash of the base configuration, its overrides and its laws, so a changed setting
  runs again instead of reusing a stale row);
- ``runs.parquet`` (one row per run and law) is written from it at the end;
- ``traces/run-ID.parquet`` (asked for with ``traces``): every N-th tick of each law's run,
  the columns of ``ehs simulate``'s ``timeseries.csv``; a study keeps no full-rate array;
- ``params.yaml``: the base configuration every task starts from (ROS 2 parameter-file format,
  as ``ehs simulate`` writes it), so that a run of the study can be redone alone with
  ``ehs simulate --params params.yaml --set`` its row's ``param:`` values.

Execution is a :class:`concurrent.futures.Executor`: a process pool here (``jobs``), or a Dask
``distributed`` cluster's (``scheduler = tcp://HOST:8786``, via ``Client.get_executor``: the
project installed on the workers), the same code path either way.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_sim.core.engine import simulate
from ehs_sim.output.writers import every_nth, write_text

__all__ = [
    "DEFAULT_MAX_RUNS",
    "PLAN_BYTES_PER_RUN",
    "Task",
    "executor",
    "read_rows",
    "run_batch",
    "run_task",
    "run_task_traced",
    "task_key",
    "has_traces",
    "trace_path",
    "write_parquet",
    "write_traces",
]


#: A study plans at most this many runs (tasks x laws) unless told otherwise (``--max-runs``):
#: at about 1.5 s a 20 s run on a core, 20,000 runs are some 4 hours on 2 cores.
DEFAULT_MAX_RUNS = 20_000
#: What a planned run holds in memory until the study ends [bytes, generous]: its task and
#: future, its row and its share of the final table (PLAN_BYTES_PER_RUN in the docs).
PLAN_BYTES_PER_RUN = 16_384


@dataclass(frozen=True)
class Task:
    """One run: its id, the overrides that make it (``section.key``: value), its laws."""

    run_id: int
    overrides: dict[str, Any]
    laws: tuple[str, ...]
    extra: dict[str, Any] = field(default_factory=dict)  # columns of the row (seeds, cells)


def task_key(base: Config, task: Task) -> str:
    """What identifies a task's result: the base settings, its overrides and laws."""
    text = json.dumps([base.as_dict(), task.overrides, task.laws], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_task(base: Config, task: Task) -> list[dict[str, Any]]:
    """Run ``task`` with each of its laws; one row per law (module-level: workers import it)."""
    return run_task_traced(base, task, 0)[0]


class _Decimated:
    """A sink keeping every ``every``-th tick of a run's columns (``timeseries.csv``'s)."""

    def __init__(self, every: int) -> None:
        self.every = every
        self.parts: list[dict[str, np.ndarray]] = []

    def __call__(self, part: Any) -> None:
        self.parts.append(every_nth(part, self.every))

    def table(self) -> dict[str, np.ndarray]:
        names = self.parts[0] if self.parts else {}
        return {k: np.concatenate([p[k] for p in self.parts]) for k in names}


def run_task_traced(
    base: Config, task: Task, every: int
) -> tuple[list[dict[str, Any]], dict[str, dict[str, np.ndarray]]]:
    """:func:`run_task`, and with ``every`` > 0 each law's trace: every ``every``-th tick of
    the columns of ``ehs simulate``'s ``timeseries.csv`` (law -> column -> array)."""
    key = task_key(base, task)
    rows = []
    traces: dict[str, dict[str, np.ndarray]] = {}
    for law in task.laws:
        cfg = base.replace({**task.overrides, "controller.law": law})
        sink = _Decimated(every) if every > 0 else None
        result = simulate(cfg, keep=False, sink=sink)  # metrics only: no full-rate record
        if sink is not None:
            traces[law] = sink.table()
        m = result.metrics()
        row: dict[str, Any] = {"run_id": task.run_id, "law": law, "task_key": key, **task.extra}
        row.update({f"param:{k}": v for k, v in task.overrides.items()})
        row["stable"] = bool(m["stable"])
        row["valid"] = bool(m["valid"])
        row["verdict_reasons"] = "; ".join(m["verdict_reasons"])
        row["t_end_s"] = float(m["duration_s"])
        for key in ("rmse_deg", "l2_e1_deg", "l2_e2_deg_s", "max_abs_e1_deg", "max_abs_u_v"):
            row[key] = _num(m.get(key))
        for name in ("S1", "S2", "S3"):
            row[f"{name}_rmse_deg"] = _num(m["scenarios"].get(name, {}).get("rmse_deg"))
        row["wall_time_s"] = float(result.wall_time_s)
        row["stopped_early"] = result.stopped_early or ""
        rows.append(row)
    return rows, traces


def trace_path(out_dir: Path, run_id: int) -> Path:
    """Where a study keeps run ``run_id``'s traces (every law's, one table)."""
    return out_dir / "traces" / f"run-{run_id:06d}.parquet"


#: The parquet key-value metadata of a trace file: what made it (task key, tick interval).
TRACE_TAG = b"ehs_trace"


def write_traces(
    path: Path, run_id: int, traces: dict[str, dict[str, np.ndarray]], key: str, every: int
) -> None:
    """One run's traces as a parquet table: ``run_id``, ``law`` and the columns (a column a
    law does not have, such as C4's weights for the others, is NaN there), tagged with the
    task's ``key`` and ``every`` (:data:`TRACE_TAG`); written whole, then renamed."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    frames = [pd.DataFrame({"run_id": run_id, "law": law, **cols}) for law, cols in traces.items()]
    table = pa.Table.from_pandas(pd.concat(frames, ignore_index=True), preserve_index=False)
    tag = json.dumps({"task_key": key, "every": every}).encode()
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), TRACE_TAG: tag})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    pq.write_table(table, tmp)
    tmp.replace(path)


def has_traces(path: Path, key: str, every: int) -> bool:
    """Whether ``path`` holds the traces of the task ``key`` at every ``every``-th tick (a
    file from other settings or another interval, or none, does not count)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(path).metadata or {}
        tag = json.loads(meta.get(TRACE_TAG, b"{}"))
    except (OSError, pa.ArrowException, ValueError):
        return False
    return tag.get("task_key") == key and tag.get("every") == every


def _num(value: Any) -> float:
    return float(value) if isinstance(value, (int, float)) else math.nan


@contextmanager
def executor(jobs: int | None, scheduler: str | None) -> Iterable[Executor]:
    """A process pool of ``jobs`` workers, or the executor of the Dask cluster at
    ``scheduler``."""
    if scheduler:
        try:
            from distributed import Client
        except ImportError as err:  # pragma: no cover - the test extra installs it
            raise EhsError("--scheduler needs dask.distributed: pip install distributed") from err
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as err:
            raise EhsError(f"--scheduler {scheduler}: cannot reach the cluster: {err}") from err
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
        return
    with ProcessPoolExecutor(
        max_workers=jobs or os.cpu_count() or 1, mp_context=pool_context()
    ) as pool:
        yield pool


def pool_context() -> Any:
    """The multiprocessing context of the studies' workers: ``fork`` (the compiled kernels and
    the parent's settings inherited, no start-up) where forking is safe, i.e. this process runs
    one thread and has no DDS participant (rclpy) loaded; ``spawn`` otherwise (a fork copies
    only the forking thread, and a lock another thread held stays locked in the child: seen as
    a study that hung after in-process ROS tests had run in the same pytest process)."""
    import sys
    import threading

    safe = threading.active_count() == 1 and "rclpy" not in sys.modules
    if safe and "fork" in mp.get_all_start_methods():
        return mp.get_context("fork")
    return mp.get_context("spawn")


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of ``runs.jsonl`` (a torn last line, from a kill mid-write, is dropped)."""
    rows: list[dict[str, Any]] = []
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            rows.extend(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def run_batch(
    base: Config,
    tasks: Sequence[Task],
    out_dir: Path,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    traces: int = 0,
) -> list[dict[str, Any]]:
    """Run the ``tasks`` not yet in ``out_dir/runs.jsonl``; returns every row, old and new,
    sorted by run id and law. ``traces`` > 0: also every ``traces``-th tick of each run into
    ``out_dir/traces/run-ID.parquet`` (:func:`write_traces`), written before its rows (a
    finished task without its traces, from a study run without them, at another interval or
    with other settings, runs again)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text(out_dir / "params.yaml", base.to_ros_yaml())
    log = out_dir / "runs.jsonl"
    keys = {t.run_id: task_key(base, t) for t in tasks}
    wanted = {  # (a finished task whose traces are wanted and missing, or stale, runs again)
        (t.run_id, keys[t.run_id]) for t in tasks
        if traces <= 0 or has_traces(trace_path(out_dir, t.run_id), keys[t.run_id], traces)
    }  # fmt: skip
    # a task re-run for its traces has its rows twice in the log: the newest count
    latest = {(r.get("run_id"), r.get("task_key"), r.get("law")): r for r in read_rows(log)}
    rows = [r for r in latest.values() if (r.get("run_id"), r.get("task_key")) in wanted]
    done = {(r["run_id"], r["task_key"]) for r in rows}  # (stale rows, of other settings: not)
    todo = [t for t in tasks if (t.run_id, keys[t.run_id]) not in done]
    if progress is not None:
        progress(len(tasks) - len(todo), len(tasks))
    if todo:
        simulate(base.replace({"run.duration": 0.01}))  # compile before the workers fork
        with executor(jobs, scheduler) as pool, log.open("a") as sink:
            futures = {pool.submit(run_task_traced, base, t, traces): t for t in todo}
            for n, future in enumerate(as_completed(futures), len(tasks) - len(todo) + 1):
                new, traced = future.result()
                if traces > 0:
                    run_id = futures[future].run_id
                    path = trace_path(out_dir, run_id)
                    write_traces(path, run_id, traced, keys[run_id], traces)
                sink.write(json.dumps(new) + "\n")
                sink.flush()
                rows.extend(new)
                if progress is not None:
                    progress(n, len(tasks))
    return sorted(rows, key=lambda r: (r["run_id"], r["law"]))


def write_parquet(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """``rows`` as a parquet table (pandas + pyarrow), written whole then renamed."""
    import pandas as pd

    tmp = path.with_name(path.name + ".partial")
    pd.DataFrame(list(rows)).to_parquet(tmp, index=False)
    tmp.replace(path)
