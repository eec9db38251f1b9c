"""Full-rate plots from envelopes: every peak kept, memory bounded however the run is fed; the
second figure drawn in a forked child where that is safe, the same as in-process."""

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

import ehs_sim.output.plots as plot_module
from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.output.plots import RunPlots, envelope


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


def _plots() -> RunPlots:
    cfg = load_config([], ["controller.law=ofnbsmc", "run.duration=0.5"])
    run = simulate(cfg)
    plots = RunPlots(run, run.t.size)
    plots.add(run)
    return plots


def test_estimates_drawn_in_a_forked_child_are_the_ones_drawn_in_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plots = _plots()
    pixels = {}
    original = RunPlots._draw_estimates
    here = []  # the processes that drew estimates.png and told this one (a child cannot)

    def counted(self, path):  # noqa: ANN001, ANN202
        here.append(os.getpid())
        return original(self, path)

    monkeypatch.setattr(RunPlots, "_draw_estimates", counted)
    for forked in (True, False):
        monkeypatch.setattr(plot_module, "_fork_is_safe", lambda forked=forked: forked)
        out = tmp_path / str(forked)
        out.mkdir()
        paths = plots.draw(out)
        assert [p.name for p in paths] == ["tracking.png", "estimates.png"]
        assert here == ([] if forked else [os.getpid()])  # forked: the child drew it
        pixels[forked] = {p.name: plt.imread(p) for p in paths}
    for name in ("tracking.png", "estimates.png"):
        assert pixels[True][name].shape == (1100, 1100, 4)
        assert np.array_equal(pixels[True][name], pixels[False][name]), name


def test_a_child_that_fails_is_redrawn_and_its_error_raised_in_the_caller(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plots = _plots()
    monkeypatch.setattr(plot_module, "_fork_is_safe", lambda: True)
    parent = os.getpid()
    original = RunPlots._draw_estimates

    def only_in_the_parent(self, path):  # noqa: ANN001, ANN202
        if os.getpid() != parent:
            raise RuntimeError("the child fails")
        return original(self, path)

    monkeypatch.setattr(RunPlots, "_draw_estimates", only_in_the_parent)
    plots.draw(tmp_path)
    assert plt.imread(tmp_path / "estimates.png").shape == (1100, 1100, 4)

    def always(self, path):  # noqa: ANN001, ANN202
        raise RuntimeError("no estimates figure")

    monkeypatch.setattr(RunPlots, "_draw_estimates", always)
    (tmp_path / "again").mkdir()
    with pytest.raises(RuntimeError, match="no estimates figure"):
        plots.draw(tmp_path / "again")


def test_a_caller_that_fails_leaves_no_child_behind(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plots = _plots()
    monkeypatch.setattr(plot_module, "_fork_is_safe", lambda: True)
    forked = []
    real_fork = os.fork

    def fork() -> int:
        pid = real_fork()
        if pid:
            forked.append(pid)
        return pid

    def interrupted(self, path):  # noqa: ANN001, ANN202
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fork", fork)
    monkeypatch.setattr(RunPlots, "_draw_tracking", interrupted)
    with pytest.raises(KeyboardInterrupt):
        plots.draw(tmp_path)
    assert len(forked) == 1
    with pytest.raises(ChildProcessError):  # killed and reaped already
        os.waitpid(forked[0], os.WNOHANG)


def test_a_fork_that_fails_draws_in_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plots = _plots()
    monkeypatch.setattr(plot_module, "_fork_is_safe", lambda: True)

    def no_fork() -> int:
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(os, "fork", no_fork)
    paths = plots.draw(tmp_path)
    assert all(plt.imread(p).shape == (1100, 1100, 4) for p in paths) and len(paths) == 2
