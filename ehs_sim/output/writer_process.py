"""A writer run in a forked child process, fed the run's pieces through a pipe.

``run.mcap`` costs more CPU than the simulation that feeds it (packing, checksums and zstd of
about 300 MB of messages for a 20 s run at 10 kHz). Run on a thread, it shares the Python
interpreter with the CSV and the plots; in a process of its own it runs on the second core,
beside them. The writer is opened in the child on the first piece and keeps the partial-file
contract of :mod:`ehs_sim.output.writers`: :meth:`WriterProcess.drain` waits until every piece
is written and raises the child's error, :meth:`WriterProcess.close` finishes the file (renamed
into place), :meth:`WriterProcess.abort` removes it.

The child ignores SIGINT (a Ctrl-C reaches the whole process group; the parent decides what
becomes of the file) and dies with its parent. It is forked only where that is safe
(:func:`ehs_sim.output.fork.fork_is_safe`): create it before any other thread starts.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Protocol

from ehs_control.core.errors import OutputError
from ehs_sim.output.fork import die_with_parent

__all__ = ["PieceWriter", "WriterProcess"]


class PieceWriter(Protocol):
    """What the child runs: :class:`ehs_sim.log.run_log.RunLogWriter`'s interface."""

    def add(self, part: Any) -> None: ...
    def close(self) -> None: ...
    def abort(self) -> None: ...


def _serve(conn: Connection, opener: Callable[[Any], PieceWriter], parent: int) -> None:
    """The child's loop: ``("part", piece)`` is written (the writer opened on the first one),
    ``("drain",)``, ``("close",)`` and ``("abort",)`` are answered with ``(error or None)``;
    at the first error the writer is aborted (its partial file removed), the error is sent at
    once (:meth:`WriterProcess.check` sees it), later pieces are dropped and every answer
    carries the error."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    writer: PieceWriter | None = None
    error: BaseException | None = None
    told = False  # the parent was sent the error
    while True:
        try:
            msg = conn.recv()
        except EOFError:  # the parent is gone without a word: leave the partial file
            return
        kind = msg[0]
        try:
            if kind == "part" and error is None:
                if writer is None:
                    writer = opener(msg[1])
                writer.add(msg[1])
            elif kind == "close" and error is None and writer is not None:
                writer.close()
            elif kind == "abort" and writer is not None:
                writer.abort()
        except BaseException as err:  # noqa: BLE001 - answered to the parent
            error = err
            if writer is not None and kind != "abort":
                with contextlib.suppress(BaseException):
                    writer.abort()
            writer = None
        if kind != "part" or (error is not None and not told):
            conn.send(_portable(error))
            told = error is not None
        if kind in ("close", "abort"):
            return


def _portable(error: BaseException | None) -> BaseException | None:
    """``error`` as it can cross the pipe (an exception that does not pickle becomes an
    :class:`OutputError` with its text)."""
    import pickle

    if error is None:
        return None
    try:
        pickle.dumps(error)
    except Exception:  # noqa: BLE001 - any pickling failure
        return OutputError(f"{type(error).__name__}: {error}")
    return error


class WriterProcess:
    """``opener(first piece)`` -> a :class:`PieceWriter`, run in a forked child; ``add`` hands
    it the pieces (pickled; they must not change during the call), the other methods as the
    module says. ``what``: the file, for the messages of a child that died."""

    def __init__(self, opener: Callable[[Any], PieceWriter], what: str) -> None:
        ctx = multiprocessing.get_context("fork")
        for stream in (sys.stdout, sys.stderr):  # else the child would print them again
            stream.flush()
        self.what = what
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, opener, os.getpid()), name="ehs-writer", daemon=True
        )
        self._proc.start()
        child.close()
        self._done = False

    def add(self, part: Any) -> None:
        """Hand ``part`` to the child (blocks while the pipe is full)."""
        try:
            self._conn.send(("part", part))
        except OSError as err:
            raise self._died() from err

    def _ask(self, kind: str) -> None:
        """Send ``kind``, wait for the answer, raise the child's error if there was one."""
        try:
            self._conn.send((kind,))
            error = self._conn.recv()
        except (OSError, EOFError) as err:
            raise self._died() from err
        if error is not None:
            raise error

    def _died(self) -> OutputError:
        self._proc.join(1.0)
        return OutputError(
            f"cannot write {self.what}: its writer process ended (exit code {self._proc.exitcode})"
        )

    def check(self) -> None:
        """Raise the child's error now if it has already met one (no waiting)."""
        try:
            error = self._conn.recv() if self._conn.poll() else None
        except (OSError, EOFError) as err:
            raise self._died() from err
        if error is not None:
            raise error

    def drain(self) -> None:
        """Wait until every piece handed over is written; the child's error if it met one."""
        self._ask("drain")

    def close(self) -> None:
        """Finish the file (renamed into place) and end the child."""
        try:
            self._ask("close")
        finally:
            self._end()

    def abort(self) -> None:
        """Stop, remove the partial file, end the child (killed if it does not answer)."""
        if self._done:
            return
        try:
            if self._proc.is_alive():
                self._conn.send(("abort",))
                if self._conn.poll(5.0):
                    self._conn.recv()
        except (OSError, EOFError):
            pass
        finally:
            self._end()

    def _end(self) -> None:
        self._done = True
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()
