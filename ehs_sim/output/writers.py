"""Writing a run to disk: ``metrics.json``, ``timeseries.csv``, ``params.yaml`` and PNG plots.

Every file is written under a temporary name in its directory (``<name>.partial``) and renamed
into place when complete, so a file under its final name is never cut short. ``metrics.json``
comes last: its presence means that the run's outputs are complete. A run that was cut short
(``ehs up`` interrupted, timed out, or a node's record incomplete) writes its metrics to
``metrics.partial.json`` instead (:data:`METRICS_PARTIAL`), never ``metrics.json``. A write
that fails (an ``OSError`` such as a full disk) or is interrupted (Ctrl-C, SIGTERM, SIGHUP)
removes its partial file and raises :class:`~ehs_control.core.errors.OutputError` or
``KeyboardInterrupt`` naming the file. No fsync: a power cut can still lose what the OS had not
written.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import OutputError
from ehs_control.ros.bag import partial_path
from ehs_sim.core.engine import RunResult

__all__ = [
    "BackgroundSink",
    "METRICS_PARTIAL",
    "RUN_FILES",
    "RunOutputs",
    "every_nth",
    "finish_run",
    "atomic_path",
    "csv_rows",
    "prepare_out_dir",
    "write_csv",
    "write_json",
    "write_run",
    "write_text",
    "writing",
]

#: What ``ehs simulate`` and ``ehs up`` write into their output directory, ``metrics.json`` last.
RUN_FILES = (
    "params.yaml",
    "timeseries.csv",
    "tracking.png",
    "estimates.png",
    "run.mcap",
    "metrics.json",
)
_PLOTS_DIR = "plots.partial"
#: Where the metrics of a run that was cut short go (``ehs up`` interrupted or failed), so
#: that ``metrics.json`` always means a complete run; ``partial`` in it is true.
METRICS_PARTIAL = "metrics.partial.json"


@contextlib.contextmanager
def writing(what: Path | str) -> Iterator[None]:
    """Name ``what`` in whatever goes wrong inside the block: an ``OSError`` becomes
    :class:`OutputError`, a bare Ctrl-C a ``KeyboardInterrupt`` saying what was being written."""
    try:
        yield
    except OutputError:
        raise
    except OSError as err:
        raise OutputError(f"cannot write {what}: {err.strerror or err}") from err
    except KeyboardInterrupt as err:
        if err.args:  # already says where
            raise
        raise KeyboardInterrupt(f"while writing {what}") from None


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """The name to write ``path`` under (:func:`~ehs_control.ros.bag.partial_path`): renamed onto
    ``path`` when the block completes, removed when it fails (errors as in :func:`writing`)."""
    tmp = partial_path(path)
    with writing(path):
        try:
            yield tmp
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            raise


def write_text(path: Path, text: str) -> None:
    """``text`` into ``path``, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: Path, obj: Any) -> None:
    """Strict JSON (no NaN), indented, newline-terminated, written atomically."""
    write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_csv(path: Path, columns: dict[str, np.ndarray], every: int = 1) -> int:
    """A header row of column names and one row per ``every``-th sample; returns the row count.

    Plain comma-separated text with 9 significant digits, NaN written as ``nan``: pandas
    (``read_csv``), numpy and spreadsheets open it directly. Written atomically.
    """
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float)[::every] for n in names])
    with atomic_path(path) as tmp, tmp.open("w") as f:
        f.write(",".join(names) + "\n")
        f.write(csv_rows(data))
    return int(data.shape[0])


def csv_rows(data: np.ndarray) -> str:
    """The rows of a 2-D float array as CSV text, ``%.9g`` each (``nan``, ``inf`` as Python
    prints them), newline-terminated: what ``np.savetxt(fmt="%.9g", delimiter=",")`` writes,
    in one formatting call instead of one per row (about 25 % less CPU)."""
    rows, cols = data.shape
    if rows == 0:
        return ""
    line = ",".join(["%.9g"] * cols) + "\n"
    return (line * rows) % tuple(data.ravel().tolist())


def prepare_out_dir(out_dir: Path, stale: Iterable[str] = ()) -> Path:
    """Create ``out_dir``, check that files can be written into it, and remove an earlier run's
    ``metrics.json`` (first: it marks a complete run), the ``stale`` files and partial files.

    Raises :class:`OutputError` naming the directory (a regular file, read-only, missing parent).
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"output directory {out_dir} is an existing file, not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "metrics.json").unlink(missing_ok=True)
        (out_dir / METRICS_PARTIAL).unlink(missing_ok=True)
        for name in stale:
            (out_dir / name).unlink(missing_ok=True)
        for name in RUN_FILES:
            partial_path(out_dir / name).unlink(missing_ok=True)
        probe = partial_path(out_dir / "metrics.json")  # can files be created here at all?
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        cause = err.strerror or err
        raise OutputError(f"cannot write into output directory {out_dir}: {cause}") from err
    shutil.rmtree(out_dir / _PLOTS_DIR, ignore_errors=True)
    return out_dir


class BackgroundSink:
    """An engine ``sink`` that hands each piece (a copy) to ``sink`` on a worker thread, so the
    writers (CSV, ``run.mcap``, the plots' envelopes) run while the compiled loop, which
    releases the GIL, computes the next chunk. At most ``depth`` pieces wait (memory stays
    bounded; the engine waits when the writers are behind). An error of ``sink`` is raised in
    the caller, at the next piece or at :meth:`close`. ``detach=False``: the pieces are handed
    over as they are (for pieces that do not change after the call, e.g. already detached)."""

    def __init__(
        self,
        sink: Callable[[RunResult], None],
        depth: int = 4,
        *,
        detach: bool = True,
        name: str = "ehs-writers",
    ) -> None:
        self.sink = sink
        self.detach = detach
        self._queue: queue.Queue[RunResult | None] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while (part := self._queue.get()) is not None:
            if self._stop or self._error is not None:
                continue  # drain: nothing more is written
            try:
                self.sink(part)
            except BaseException as err:  # noqa: BLE001 - re-raised in the caller
                self._error = err

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def __call__(self, part: RunResult) -> None:
        self._raise()
        self._queue.put(part.detached() if self.detach else part)

    def close(self) -> None:
        """Wait until every piece is written; raise the writers' error if there was one."""
        self._queue.put(None)
        self._thread.join()
        self._raise()

    def stop(self) -> None:
        """Abandon what is queued and wait for the piece being written (before an abort)."""
        self._stop = True
        with contextlib.suppress(queue.Empty):
            while True:
                self._queue.get_nowait()
        self._queue.put(None)  # (room now: only this thread puts)
        while self._thread.is_alive():  # (in slices: a second Ctrl-C still gets through)
            self._thread.join(0.5)


def every_nth(part: RunResult, every: int) -> dict[str, np.ndarray]:
    """``part``'s columns (``timeseries.csv``'s) at the run's ticks 0, ``every``, 2 ``every``,
    ... (``part`` starts at tick ``part.k0``), as float arrays."""
    take = (part.k0 + np.arange(part.t.size)) % every == 0
    return {k: np.asarray(v, dtype=float)[take] for k, v in part.columns().items()}


class RunOutputs:
    """Everything a run writes into ``out_dir``, fed as the run goes (:meth:`add`: the engine's
    ``sink``, or a whole result at once), finished by :meth:`finish`: ``timeseries.csv`` and
    ``run.mcap`` are written along the run under their partial names, the plots keep only their
    envelopes (:class:`ehs_sim.output.plots.RunPlots`), the metrics come from the result; so
    memory does not grow with the run. ``finish`` writes ``params.yaml``, renames the CSV, draws
    the plots, closes ``run.mcap`` and writes ``metrics.json`` last. A failure or an interruption
    anywhere (:meth:`abort`) removes every partial file: as :func:`write_run` documents.

    ``mcap``: a function of (path, the first piece) opening a writer with ``add``, ``close``
    and ``abort`` (:class:`ehs_sim.log.run_log.RunLogWriter`), or None for no ``run.mcap``.
    ``run.mcap`` is written on a thread of its own (:class:`BackgroundSink`): its packing,
    checksums and compression release the GIL and overlap the CSV and the plots, so the pieces
    handed to :meth:`add` must not change afterwards (a detached piece or a whole result).
    """

    def __init__(
        self,
        out_dir: Path,
        n_ticks: int,
        *,
        every: int = 10,
        plots: bool = True,
        mcap: Callable[[Path, RunResult], Any] | None = None,
    ) -> None:
        self.out_dir, self.n_ticks, self.every, self.plots = out_dir, n_ticks, every, plots
        self._csv_path = out_dir / "timeseries.csv"
        self._csv: Any = None
        self._plots: Any = None
        self._mcap: Any = None
        self._mcap_factory = mcap
        self._mcap_thread: BackgroundSink | None = None
        self.rows = 0

    def add(self, part: RunResult) -> None:
        """Consecutive ticks of the run (row 0 is tick ``part.k0``), unchanged after the call."""
        if self._mcap_factory is not None:
            if self._mcap_thread is None:
                self._mcap_thread = BackgroundSink(self._add_mcap, detach=False, name="ehs-mcap")
            self._mcap_thread(part)
        cols = every_nth(part, self.every)
        with writing(self._csv_path):
            if self._csv is None:
                self._csv = partial_path(self._csv_path).open("w")
                self._csv.write(",".join(cols) + "\n")
            data = np.column_stack(list(cols.values()))
            self._csv.write(csv_rows(data))
            self.rows += int(data.shape[0])
        if self.plots:
            from ehs_sim.output.plots import RunPlots  # matplotlib only when plotting

            if self._plots is None:
                self._plots = RunPlots(part, self.n_ticks)
            self._plots.add(part)

    def _add_mcap(self, part: RunResult) -> None:
        """``part`` into ``run.mcap`` (on the MCAP thread)."""
        path = self.out_dir / "run.mcap"
        with writing(path):
            if self._mcap is None:
                self._mcap = self._mcap_factory(path, part)
            self._mcap.add(part)

    def finish(
        self, result: RunResult, extra: dict[str, Any] | None = None, complete: bool = True
    ) -> dict[str, Any]:
        """Write what is left and ``metrics.json`` (last; :data:`METRICS_PARTIAL` unless
        ``complete``); returns the metrics."""
        out_dir = self.out_dir
        metrics = result.metrics()
        metrics["timeseries_every"] = self.every
        metrics.update(extra or {})
        try:
            # the MCAP thread ends first: its error, if any, comes before any file is renamed
            # into place, and the plots' fork needs this process to run one thread
            if self._mcap_thread is not None:
                thread, self._mcap_thread = self._mcap_thread, None
                thread.close()
            write_text(out_dir / "params.yaml", result.config.to_ros_yaml())
            with writing(self._csv_path):
                if self._csv is None:  # a run of no tick
                    self._csv = partial_path(self._csv_path).open("w")
                self._csv.close()
                os.replace(partial_path(self._csv_path), self._csv_path)
            if self._plots is not None:
                _write_plots(self._plots, out_dir)
            if self._mcap is not None:
                with writing(out_dir / "run.mcap"):
                    self._mcap.close()
                    self._mcap = None
            write_json(out_dir / ("metrics.json" if complete else METRICS_PARTIAL), metrics)
        except BaseException:
            self.abort()
            raise
        return metrics

    def abort(self) -> None:
        """Remove every partial file."""
        if self._csv is not None:
            with contextlib.suppress(OSError):
                self._csv.close()
            partial_path(self._csv_path).unlink(missing_ok=True)
        if self._mcap_thread is not None:
            thread, self._mcap_thread = self._mcap_thread, None
            thread.stop()
        if self._mcap is not None:
            with contextlib.suppress(OSError):
                self._mcap.abort()
            self._mcap = None


def _write_plots(plots: Any, out_dir: Path) -> None:
    """The PNG plots, drawn into a scratch directory and moved into place when all are done."""
    scratch = out_dir / _PLOTS_DIR
    with writing(f"the plots in {out_dir}"):
        try:
            scratch.mkdir(exist_ok=True)
            for path in plots.draw(scratch):
                os.replace(path, out_dir / path.name)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def write_run(
    result: RunResult,
    out_dir: Path,
    *,
    every: int = 10,
    plots: bool = True,
    extra: dict[str, Any] | None = None,
    complete: bool = True,
) -> dict[str, Any]:
    """Write everything about ``result`` into ``out_dir``; returns the metrics.

    ``params.yaml``, ``timeseries.csv`` (every ``every``-th tick), the plots and
    ``metrics.json`` last (:class:`RunOutputs` fed the whole result). ``extra`` entries are added
    to ``metrics.json`` (``ehs up`` adds the nodes' counters). ``partial`` in it is true when the
    record ends before ``run.duration`` (``requested_duration_s``); ``stopped_early`` says why
    and at what simulated time. ``complete=False`` (a run cut short by its tools: ``ehs up``
    interrupted, timed out, a node killed): the metrics go to :data:`METRICS_PARTIAL` and no
    ``metrics.json`` is written.

    A file that cannot be written (:class:`OutputError`) or an interruption (``KeyboardInterrupt``)
    leaves no partial file and no ``metrics.json``, and the error says so.
    """
    prepare_out_dir(out_dir)
    outs = RunOutputs(out_dir, result.t.size, every=every, plots=plots)
    return finish_run(outs, result, lambda: outs.add(result), extra, complete)


def finish_run(
    outs: RunOutputs,
    result: RunResult | None,
    feed: Callable[[], RunResult | None],
    extra: dict[str, Any] | None = None,
    complete: bool = True,
) -> dict[str, Any]:
    """``feed()`` (which hands the run to ``outs``, and may return the result), then
    ``outs.finish`` (``complete``: see :func:`write_run`); any failure or interruption removes
    the partial files and says that the directory holds no complete run."""
    incomplete = f"no metrics.json: {outs.out_dir} does not hold a complete run"
    try:
        try:
            got = feed()
        except BaseException:
            outs.abort()
            raise
        return outs.finish(got if result is None else result, extra, complete)
    except OutputError as err:
        raise OutputError(f"{err}; {incomplete}") from err
    except KeyboardInterrupt as err:
        raise KeyboardInterrupt(
            f"{err or f'while writing into {outs.out_dir}'}; {incomplete}"
        ) from None
