"""Many offline runs, on this machine's cores or on a Dask cluster, streamed and resumable.

The one runner behind ``ehs montecarlo`` and ``ehs sweep``: each task is a run id with its
parameter overrides; each law runs it (``ehs simulate``'s engine, :func:`run_task`), and the
rows (the overrides and every metric, stable or not) come back as runs finish. Where they go:

- ``runs.jsonl`` gets each finished task's rows at once (a study killed midway keeps what
  finished; started again with the same settings it skips the tasks already there: a task is
  known by a hash of the base configuration, its overrides and its laws, so a changed setting
  runs again instead of reusing a stale row);
- ``runs.parquet`` (one row per run and law) is written from it at the end;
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

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_sim.core.engine import simulate
from ehs_sim.tools.output import write_text

__all__ = ["Task", "executor", "read_rows", "run_batch", "run_task", "task_key", "write_parquet"]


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
    key = task_key(base, task)
    rows = []
    for law in task.laws:
        cfg = base.replace({**task.overrides, "controller.law": law})
        result = simulate(cfg, keep=False)  # metrics only: no full-rate record to allocate
        m = result.metrics()
        row: dict[str, Any] = {"run_id": task.run_id, "law": law, "task_key": key, **task.extra}
        row.update({f"param:{k}": v for k, v in task.overrides.items()})
        row["stable"] = result.stopped_early is None
        row["t_end_s"] = float(m["duration_s"])
        for key in ("rmse_deg", "l2_e1_deg", "l2_e2_deg_s", "max_abs_e1_deg", "max_abs_u_v"):
            row[key] = _num(m.get(key))
        for name in ("S1", "S2", "S3"):
            row[f"{name}_rmse_deg"] = _num(m["scenarios"].get(name, {}).get("rmse_deg"))
        row["wall_time_s"] = float(result.wall_time_s)
        row["stopped_early"] = result.stopped_early or ""
        rows.append(row)
    return rows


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
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    with ProcessPoolExecutor(max_workers=jobs or os.cpu_count() or 1, mp_context=ctx) as pool:
        yield pool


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
) -> list[dict[str, Any]]:
    """Run the ``tasks`` not yet in ``out_dir/runs.jsonl``; returns every row, old and new,
    sorted by run id and law."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text(out_dir / "params.yaml", base.to_ros_yaml())
    log = out_dir / "runs.jsonl"
    keys = {t.run_id: task_key(base, t) for t in tasks}
    wanted = set(keys.values())
    rows = [r for r in read_rows(log) if r.get("task_key") in wanted]  # stale ones: not ours
    done = {r["task_key"] for r in rows}
    todo = [t for t in tasks if keys[t.run_id] not in done]
    if progress is not None:
        progress(len(tasks) - len(todo), len(tasks))
    if todo:
        simulate(base.replace({"run.duration": 0.01}))  # compile before the workers fork
        with executor(jobs, scheduler) as pool, log.open("a") as sink:
            futures = [pool.submit(run_task, base, t) for t in todo]
            for n, future in enumerate(as_completed(futures), len(tasks) - len(todo) + 1):
                new = future.result()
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
