"""Full-rate plots from envelopes: every peak kept, memory bounded however the run is fed."""

import numpy as np

from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.tools.plots import RunPlots, envelope


def test_the_envelope_keeps_every_extreme_in_time_order() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(100_003) * 1e-4
    y = np.sin(t) + rng.normal(0, 1e-3, t.size)
    y[12_345], y[77_777] = 7.0, -5.0  # one-sample spikes that every-n-th decimation misses
    te, ye = envelope(t, y, 50)
    assert te.size == 2 * (t.size // 50) + t.size % 50
    assert ye.max() == 7.0 and ye.min() == -5.0 and np.all(np.diff(te) >= 0)
    for lo in range(0, t.size - 50, 5000):  # each slice's min and max are there
        sl = slice(lo, lo + 50)
        assert y[sl].max() in ye and y[sl].min() in ye


def test_run_plots_hold_a_few_thousand_points_whatever_the_pieces() -> None:
    """Slices longer than the pieces (a long run: 18,000 ticks a slice, 5,000-tick chunks) once
    kept every piece's arrays alive through empty views: 13 GB for an hour."""
    cfg = load_config([], ["controller.law=ofnbsmc", "run.duration=2"])
    run = simulate(cfg)
    plots = RunPlots(run, run.t.size, buckets=4)  # 5,000 ticks a slice
    step = 700
    for lo in range(0, run.t.size, step):
        plots.add(run.rows(lo, min(lo + step, run.t.size)))
    held = sum(a.size + b.size for parts in plots._env.values() for a, b in parts)
    held += sum(a.size + b.size for a, b in plots._carry.values())
    n_series = len(plots._carry)
    assert held <= n_series * 2 * (2 * 4 + 5_000)  # 2 points a slice, a slice's carry
    t, y = plots._trace("u")
    assert t.size == 2 * 4 + run.t.size % 5_000 and np.max(y) == np.max(run.u)
