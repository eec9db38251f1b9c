"""The ``run`` section: run-level settings no single node owns, read by the offline engine
(:mod:`ehs_sim.core.engine`: duration, metrics windows, the missed-period schedule of
:mod:`ehs_control.core.misses`) and by the drivers that end a simulated run (``run.duration``).

Registered on import (order 40) and named in the entry-point group ``ehs_control.parameters``.
"""

from __future__ import annotations

from ehs_control.core.params import Param, register_section

__all__ = ["RUN_PARAMS"]

RUN_PARAMS: list[Param] = [
    Param("duration", 20.0, "length of a run", "s", 0.0, None, True),
    Param("metrics.transient", 1.0, "start-up transient left out of the S1 window", "s", 0.0),
    Param(
        "metrics.switch_settle",
        0.5,
        "time after each switch left out of the *_steady maxima",
        "s",
        0.0,
    ),
    Param(
        "miss_rate",
        0.0,
        "offline engine: expected fraction of control periods the controller misses (the pump "
        "holds the last voltage; the law catches up at the next period); at most "
        "miss_burst/(miss_burst+1)",
        "",
        0.0,
        1.0,
        False,
        True,
    ),
    Param(
        "miss_burst",
        1,
        "offline engine: consecutive control periods missed per miss event",
        "periods",
        1,
    ),
    Param("miss_seed", 0, "offline engine: seed of the missed-period schedule", "", 0, 2**63 - 1),
]

register_section("run", RUN_PARAMS, order=40)
