"""The in-process executive's parameters (:mod:`ehs_control.executive.node`,
:mod:`ehs_control.executive.loop`): which driver the controller node runs in its own process
(``controller.driver``) and how its real-time loop runs (``controller.executive.*``)."""

from __future__ import annotations

from ehs_control.core.params.schema import Param

__all__ = ["EXECUTIVE_PARAMS"]

#: ``driver`` and ``executive.*``: they close the ``controller`` section.
EXECUTIVE_PARAMS: list[Param] = [
    Param(
        "driver",
        "topic",
        "controller node: 'topic' = the actuator side over the topic contract (another process);"
        " a driver plugin name (e.g. 'sim') = that driver in this process, one real-time loop",
    ),
    Param(
        "executive.spin_us",
        50.0,
        "in-process loop (wall): sleep to this long before each deadline, then spin",
        "us",
        0.0,
        1.0e5,
    ),
    Param(
        "executive.block_ticks",
        1000,
        "in-process loop (lockstep): run steady stretches as compiled blocks of this many "
        "ticks when the driver can (sim), each tick checked by the safety layers and the "
        "block cut where one would act (same result; 0 or 1 = every tick through Python)",
        "",
        0,
    ),
    Param(
        "executive.publish_every",
        10,
        "in-process loop: publish the per-tick topics every N ticks (0 = never; the log has all)",
        "",
        0,
    ),
    Param(
        "executive.mcap",
        "",
        "in-process loop: record every tick to this MCAP file from the ring ('' = no log)",
    ),
    Param(
        "executive.ring_size",
        65536,
        "in-process loop: rows the ring between the loop and its publisher/recorder holds",
        "",
        16,
        1 << 24,
    ),
    Param(
        "executive.switch_interval",
        1.0e-4,
        "in-process loop: Python's thread switch interval while it runs (how long another "
        "thread may hold the GIL before the loop gets it)",
        "s",
        1.0e-6,
        0.1,
    ),
    Param(
        "executive.rt_priority",
        0,
        "in-process loop: SCHED_FIFO priority of the loop thread (0 = normal scheduling)",
        "",
        0,
        99,
    ),
    Param(
        "executive.cpu",
        -1,
        "in-process loop: pin the loop thread to this CPU, and its streamer to the others "
        "(-1 = no pinning)",
        "",
        -1,
    ),
    Param("executive.lock_memory", False, "in-process loop: mlockall (no page faults)"),
]
