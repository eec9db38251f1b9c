"""Missed control periods, injected at seeded random ticks (``run.miss_rate``, ``run.miss_burst``,
``run.miss_seed``): the schedule the offline engine and the in-process executive's lockstep
both apply, so a late period's effect on a law can be studied offline and reproduced live.
"""

from __future__ import annotations

import numpy as np

from ehs_control.core.errors import ConfigError

__all__ = ["miss_schedule"]


def miss_schedule(n: int, rate: float, burst: int, seed: int) -> np.ndarray:
    """Ticks (of ``n``) at which the controller misses its period: True = missed.

    Bursts of ``burst`` consecutive missed periods, separated by runs of G >= 1 periods that run,
    G geometric with mean 1/p (each period after the one that follows a burst starts the next
    burst with probability p). The expected missed fraction is burst / (burst + 1/p) = ``rate``
    for p = rate / (burst (1 - rate)). The first run contains tick 0, so it is never missed;
    at least one period runs between bursts (the catch-up), so ``rate`` <= burst / (burst + 1).
    Seeded with ``numpy.random.default_rng(seed)``.
    """
    if rate <= 0.0 or n < 2:
        return np.zeros(n, dtype=np.bool_)
    p = rate / (burst * (1.0 - rate))
    if p > 1.0 + 1e-12:
        raise ConfigError(
            f"run.miss_rate = {rate:g} is above run.miss_burst/(run.miss_burst+1) = "
            f"{burst / (burst + 1):g}: bursts of {burst} missed period(s) need at least one "
            "period that runs between them (raise run.miss_burst or lower run.miss_rate)"
        )
    p = min(p, 1.0)
    rng = np.random.default_rng(seed)
    size = int(n * rate / burst * 1.2) + 16  # gaps drawn per batch (about the expected count)
    edges = np.zeros(n + 1, dtype=np.int8)  # +1 where a burst begins, -1 after its last tick
    start = 0  # the tick the current run of periods begins at
    while start < n:
        begins = start + np.cumsum(rng.geometric(p, size)) + burst * np.arange(size)
        first = begins[begins < n]
        edges[first] += 1
        edges[np.minimum(first + burst, n)] -= 1
        start = int(begins[-1]) + burst
    return np.cumsum(edges[:n]) > 0
