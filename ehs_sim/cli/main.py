"""The ``ehs`` command: simulation, the ROS stack, logs, operator actions, fault injection.

PyPI's ROS 2 has no ``ros2`` CLI, so the project ships its own entry points. Every command that
builds a configuration (simulate, up, reproduce, report, rerun, config) takes ``--params FILE``
(ROS 2 parameter files, repeatable) and ``--set section.key=value`` (repeatable) and rejects
invalid values before running, naming the key.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_sim.cli.parser import build_parser

__all__ = ["main"]

#: Commands that write a run's outputs: SIGTERM and SIGHUP stop them as Ctrl-C does (their
#: partial files removed, no metrics.json), instead of killing them mid-write.
STOPPED_LIKE_CTRL_C = ("simulate", "up", "report", "rerun", "identify")


def _stop_like_ctrl_c(received: list[int]) -> dict[int, Any]:
    """Make SIGTERM and SIGHUP raise ``KeyboardInterrupt`` (their numbers appended to
    ``received``); returns the handlers they replace (none off the main thread)."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        return {}

    def interrupt(signum: int, frame: object) -> None:
        del frame
        received.append(signum)
        raise KeyboardInterrupt

    return {s: signal.signal(s, interrupt) for s in (signal.SIGTERM, signal.SIGHUP)}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ehs``; returns the exit status.

    1 = a fault case or an operator action failed, 2 = invalid input or an output that cannot
    be written (one line naming the key or file), 3 = a damaged log, 4 = ``reproduce --strict``
    checks failed, 5 = an invalid run (:data:`ehs_sim.core.verdict.EXIT_INVALID_RUN`: its
    verdict names why), 130 = Ctrl-C (128 + the signal's number for SIGTERM and SIGHUP, which
    stop :data:`STOPPED_LIKE_CTRL_C` as Ctrl-C does).
    """
    import signal

    args = build_parser().parse_args(argv)
    if getattr(args, "every", 1) < 1:
        print("ehs: error: --every must be >= 1", file=sys.stderr)
        return 2
    received: list[int] = []
    previous = _stop_like_ctrl_c(received) if args.command in STOPPED_LIKE_CTRL_C else {}
    try:
        return _run(args, received)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace, received: list[int]) -> int:
    """``args.func(args)`` with every expected failure as one line and its exit status."""
    import signal

    try:
        return int(args.func(args))
    except EhsError as err:
        print(f"ehs: error: {' '.join(str(err).split())}", file=sys.stderr)  # one line
        return 2
    except OSError as err:  # a file error no command named: still one line, no traceback
        where = f"{err.filename}: " if err.filename else ""
        print(f"ehs: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except MemoryError as err:
        print(f"ehs: error: out of memory ({err or 'no detail'})", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        by = f" by {signal.Signals(received[0]).name}" if received else ""
        print(f"ehs: interrupted{by}{f' {err}' if err.args else ''}", file=sys.stderr)
        return 128 + (received[0] if received else signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
