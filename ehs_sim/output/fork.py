"""When a writer may work in a forked child process, and how such a child ends with its parent.

A fork copies only the calling thread: a lock another thread held at that moment stays held in
the child for ever. So a child is forked only from a process that runs one Python thread and has
not loaded the ROS middleware (whose own threads Python cannot see).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

__all__ = ["die_with_parent", "fork_is_safe"]


def fork_is_safe() -> bool:
    """True where ``os.fork`` exists, this process runs one Python thread and no rclpy."""
    return hasattr(os, "fork") and threading.active_count() == 1 and "rclpy" not in sys.modules


def die_with_parent(parent: int) -> None:
    """In a forked child: SIGKILL when the parent dies (Linux ``PR_SET_PDEATHSIG``; elsewhere
    nothing); gone already if the parent is."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)
