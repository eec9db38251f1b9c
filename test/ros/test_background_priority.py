"""``background_priority``: every thread of the process yields the CPU to the control loops."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import os, sys, threading
    from ehs_control.ros.loop import background_priority

    started = threading.Event()
    stop = threading.Event()
    tids = {}

    def worker(name):
        tids[name] = threading.get_native_id()
        started.set()
        stop.wait()

    before = threading.Thread(target=worker, args=("before",))  # as DDS's threads are
    before.start(); started.wait(); started.clear()
    applied = background_priority(nice=int(sys.argv[1]), idle=sys.argv[2] == "1")
    after = threading.Thread(target=worker, args=("after",))  # as a node's writer thread
    after.start(); started.wait()
    for name in ("main", "before", "after"):
        tid = threading.get_native_id() if name == "main" else tids[name]
        policy = os.sched_getscheduler(tid)
        nice = os.getpriority(os.PRIO_PROCESS, tid)
        print(name, "idle" if policy == os.SCHED_IDLE else "other", nice)
    print("applied", applied)
    stop.set(); before.join(); after.join()
    """
)


def _run(nice: int, idle: bool) -> dict[str, tuple[str, ...]]:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(nice), "1" if idle else "0"],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    return {line.split()[0]: tuple(line.split()[1:]) for line in out.stdout.splitlines()}


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="Linux scheduling policies")
def test_every_thread_runs_at_sched_idle_also_one_started_before() -> None:
    got = _run(19, True)
    assert got["applied"] == ("SCHED_IDLE",)
    for name in ("main", "before", "after"):
        assert got[name][0] == "idle", got


def test_without_idle_every_thread_gets_the_nice_level() -> None:
    got = _run(12, False)
    assert got["applied"] == ("nice", "12")
    for name in ("main", "before", "after"):
        assert got[name] == ("other", "12"), got


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="Linux scheduling policies")
def test_idle_false_ends_sched_idle_for_every_thread() -> None:
    script = SCRIPT.replace(
        'applied = background_priority(nice=int(sys.argv[1]), idle=sys.argv[2] == "1")',
        "background_priority(idle=True); "
        'applied = background_priority(nice=int(sys.argv[1]), idle=sys.argv[2] == "1")',
    )
    out = subprocess.run(
        [sys.executable, "-c", script, "7", "0"], capture_output=True, text=True, timeout=60,
        check=True,
    )  # fmt: skip
    got = {line.split()[0]: tuple(line.split()[1:]) for line in out.stdout.splitlines()}
    for name in ("main", "before", "after"):
        assert got[name] == ("other", "7"), got
