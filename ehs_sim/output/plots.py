"""Matplotlib figures of single runs and of reruns (the paper's: :mod:`ehs_sim.report.figures`).

Every function takes plain column dictionaries (``RunResult.columns()``, possibly decimated), so
the same figures come from the engine, a ROS run or a log.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ehs_control.core import model  # noqa: E402

__all__ = ["RunPlots", "envelope", "plot_rerun", "plot_run"]

Columns = Mapping[str, np.ndarray]

LAW_LABELS = {
    "model-bsc": "C0 model-based BSC",
    "pid": "C1 PID",
    "eso-bsmc": "C2 ESO-BSMC",
    "dual-eso-bsmc": "C3 dual-ESO BSMC",
    "ofnbsmc": "C4 OF-NBSMC (proposed)",
}

LAW_COLORS = {
    "model-bsc": "k",
    "pid": "tab:red",
    "eso-bsmc": "tab:orange",
    "dual-eso-bsmc": "tab:green",
    "ofnbsmc": "tab:blue",
}

#: The run figures' margins (10 x 10 in, four axes sharing x): fixed, because
#: ``tight_layout`` measured every label first and cost a third of ``ehs simulate``'s plots.
_RUN_LAYOUT = {"left": 0.085, "right": 0.985, "bottom": 0.05, "top": 0.97, "hspace": 0.1}


def _fork_is_safe() -> bool:
    return hasattr(os, "fork") and threading.active_count() == 1 and "rclpy" not in sys.modules


@contextmanager
def _aside(draw: Callable[[], Any]) -> Iterator[None]:
    """``with _aside(draw): <the caller's figure>``: ``draw`` (a figure independent of it) runs
    in a forked child meanwhile, so two figures take the time of one on two cores. The block
    ends when the child has; if the child failed, ``draw`` runs again here and raises what it
    met. If the block raises (or is interrupted), the child is killed. Where a fork is not
    safe (no ``os.fork``, another Python thread alive, or the ROS middleware loaded: a fork
    copies only the calling thread, not the locks its other threads may hold) or fails,
    ``draw`` runs in-process first.

    The child never runs the parent's Python past the fork: SIGINT and SIGTERM are blocked
    across it and take their default action in the child (a Ctrl-C ends it at once), and on
    Linux it dies with its parent."""
    if not _fork_is_safe():
        draw()
        yield
        return
    stops = {signal.SIGINT, signal.SIGTERM}
    parent = os.getpid()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    try:
        pid = os.fork()
    except OSError:  # no process to be had (a pids limit, memory): draw here
        pid = -1
    if pid == 0:  # the child: draw, and leave without the parent's exit handlers
        code = 1
        try:
            for s in stops:
                signal.signal(s, signal.SIG_DFL)
            _die_with_parent(parent)
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
            draw()
            code = 0
        except BaseException:  # noqa: BLE001, S110 - the parent redraws and reports it
            pass
        finally:
            os._exit(code)
    signal.pthread_sigmask(signal.SIG_SETMASK, old)
    if pid < 0:
        draw()
        yield
        return
    try:
        yield
        _, status = os.waitpid(pid, 0)
    except BaseException:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        raise
    if os.waitstatus_to_exitcode(status) != 0:
        draw()


def _die_with_parent(parent: int) -> None:
    """In a forked child: SIGKILL when the parent dies (Linux ``PR_SET_PDEATHSIG``; elsewhere
    nothing); gone already if the parent is."""
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)


def draw_switches(ax: Any, switches: Sequence[float]) -> None:
    """Dashed vertical lines at the scenario switches [s]."""
    for ts in switches:
        ax.axvline(ts, color="0.6", lw=0.8, ls="--", zorder=0)


def envelope(t: np.ndarray, y: np.ndarray, per: int) -> tuple[np.ndarray, np.ndarray]:
    """A line's min/max envelope over slices of ``per`` samples: 2 points per slice (its min and
    max, in time order; the samples past the last full slice as they are), so a plot a few
    thousand pixels wide shows every peak and spike of a full-rate trace (every n-th sample
    would alias the noise and miss the peaks)."""
    n = t.size
    buckets = n // per if per > 1 else 0
    if buckets == 0:
        return t, y
    m = per * buckets
    ys = y[:m].reshape(buckets, per)
    with np.errstate(invalid="ignore"):
        lo = np.argmin(np.where(np.isnan(ys), np.inf, ys), axis=1)
        hi = np.argmax(np.where(np.isnan(ys), -np.inf, ys), axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    rows = np.arange(buckets)
    idx = np.column_stack((rows * per + first, rows * per + second)).reshape(-1)
    idx = np.concatenate((idx, np.arange(m, n)))
    return t[idx], y[idx]


def _series(c: Columns, physical: np.ndarray) -> dict[str, np.ndarray]:
    """The plotted traces of a run's columns. ESO-1 sees only y, u and g3, so it can estimate
    the velocity channel's total acceleration x3 + f2 + d2 but not split it (``docs/eso-study.md``):
    x3h is drawn against that total (and x3), and C4's f2h + xe1h against f2 + d2."""
    out = {
        "yd_deg": np.degrees(c["yd"]),
        "phi_deg": np.degrees(c["phi"]),
        "e1_deg": np.degrees(c["phi"] - c["yd"]),
        "e2_deg_s": np.degrees(c["w"] - c["yd_dot"]),
        "u": c["u"],
    }
    if "x2h" in c:
        f2 = model.f2(np.ascontiguousarray(c["w"]), physical)
        d2 = model.d2(np.ascontiguousarray(c["phi"]), np.ascontiguousarray(c["tau_load"]), physical)
        out |= {"w": c["w"], "x2h": c["x2h"], "acc": c["x3"] + f2 + d2, "x3": c["x3"],
                "x3h": c["x3h"], "xe2h": c["xe2h"], "f2d2": f2 + d2,
                "f2h_xe1h": c["f2h"] + c["xe1h"], "f2h": c["f2h"]}  # fmt: skip
    return out


class RunPlots:
    """``tracking.png`` (angle, errors, voltage) and ``estimates.png`` of a run handed over in
    pieces (:meth:`add`, the engine's ``sink``), every trace at full rate through
    :func:`envelope` (about ``buckets`` slices over the run): memory does not grow with it."""

    def __init__(self, result: Any, n_ticks: int, buckets: int = 2000) -> None:
        """``result``: any piece of the run (its settings, law and windows); ``n_ticks``: the
        run's length."""
        self.law, self.kind = result.law, result.trajectory["kind"]
        self.switches = [result.windows["S2"][0], result.windows["S3"][0]]
        self.physical = model.physical_vector(result.config["plant"])
        self.per = max(1, n_ticks // buckets)
        self._env: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._carry: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, part: Any) -> None:
        """The traces of ``part`` (consecutive ticks of the run)."""
        c = part.columns()
        for name, y in _series(c, self.physical).items():
            t0, y0 = self._carry.get(name, (np.zeros(0), np.zeros(0)))
            t, yy = np.concatenate((t0, c["t"])), np.concatenate((y0, np.asarray(y, float)))
            m = (t.size // self.per) * self.per
            env = self._env.setdefault(name, [])
            if m:  # whole slices only (fancy-indexed: copies, not views of this piece's arrays)
                env.append(envelope(t[:m], yy[:m], self.per))
            self._carry[name] = (t[m:].copy(), yy[m:].copy())

    def _trace(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        parts = [*self._env.get(name, []), self._carry.get(name, (np.zeros(0), np.zeros(0)))]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def draw(self, out_dir: Path) -> list[Path]:
        """Write the figures into ``out_dir``; returns their paths. ``estimates.png`` is drawn
        in a forked process meanwhile where that is safe (:func:`_aside`)."""
        paths = [out_dir / "tracking.png"]
        if "x2h" in self._env and np.any(np.isfinite(self._trace("x2h")[1])):
            paths.append(out_dir / "estimates.png")
            with _aside(lambda: self._draw_estimates(paths[1])):
                self._draw_tracking(paths[0])
        else:
            self._draw_tracking(paths[0])
        return paths

    def _draw_tracking(self, path: Path) -> None:
        trace = self._trace
        fig, axs = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
        axs[0].plot(*trace("yd_deg"), "k--", lw=1, label="reference $y_d$")
        axs[0].plot(*trace("phi_deg"), lw=1, label=r"angle $\varphi$")
        axs[0].set_ylabel("angle [deg]")
        axs[0].legend(loc="upper right")
        axs[1].plot(*trace("e1_deg"), lw=0.8)
        axs[1].set_ylabel(r"$e_1$ [deg]")
        axs[2].plot(*trace("e2_deg_s"), lw=0.8)
        axs[2].set_ylabel(r"$e_2$ [deg/s]")
        axs[3].plot(*trace("u"), lw=0.8)
        axs[3].set_ylabel("u [V]")
        axs[3].set_xlabel("time [s]")
        axs[0].set_title(f"{LAW_LABELS.get(self.law, self.law)}, trajectory {self.kind}")
        self._finish(fig, axs, path)

    def _finish(self, fig: Any, axs: Any, path: Path) -> None:
        """Switch lines, grid and short tick labels on every axis; save ``path``, close."""
        for ax in axs:
            draw_switches(ax, self.switches)
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))  # (fits the margin)
        fig.subplots_adjust(**_RUN_LAYOUT)
        fig.savefig(path, dpi=110)
        plt.close(fig)

    def _draw_estimates(self, path: Path) -> None:
        trace = self._trace
        fig, axs = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
        axs[0].plot(*trace("w"), lw=1, label="true w")
        axs[0].plot(*trace("x2h"), lw=0.8, label=r"$\hat x_2$")
        axs[0].set_ylabel("velocity [rad/s]")
        axs[1].plot(*trace("acc"), "k", lw=1, alpha=0.6, label="true $x_3 + f_2 + d_2$")
        axs[1].plot(*trace("x3"), lw=0.8, alpha=0.6, label="true $x_3$")
        axs[1].plot(*trace("x3h"), lw=0.8, label=r"$\hat x_3$")
        axs[1].set_ylabel(r"[rad/s$^2$]")
        axs[2].plot(*trace("xe2h"), lw=0.8, label=r"$\hat x_{e2}$")
        axs[2].set_ylabel(r"$\hat x_{e2}$ [rad/s$^3$]")
        axs[3].plot(*trace("f2d2"), "k", lw=1, alpha=0.6, label="true $f_2 + d_2$")
        axs[3].plot(*trace("f2h_xe1h"), lw=0.8, label=r"$\hat f_2 + \hat x_{e1}$")
        axs[3].plot(*trace("f2h"), lw=0.6, alpha=0.7, label=r"$\hat f_2$")
        axs[3].set_ylabel(r"[rad/s$^2$]")
        axs[3].set_xlabel("time [s]")
        for ax in axs:
            ax.legend(loc="upper right", fontsize=8)
        self._finish(fig, axs, path)


def plot_run(result: Any, out_dir: Path) -> list[Path]:
    """``tracking.png`` and ``estimates.png`` of a whole run (:class:`RunPlots` fed it at once)."""
    plots = RunPlots(result, result.t.size)
    plots.add(result)
    return plots.draw(out_dir)


def plot_rerun(res: Any, path: Path, every: int = 5) -> Path:
    """``rerun.png``: recorded vs rerun command, their difference, and the measured angle."""
    run = res.run
    t = run.t[::every]
    fig, axs = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    axs[0].plot(t, np.degrees(run.ref[::every, 0]), "k--", lw=1, label="reference $y_d$")
    axs[0].plot(t, np.degrees(run.y_meas[::every]), lw=0.8, label="measured angle (log)")
    axs[0].set_ylabel("angle [deg]")
    axs[1].plot(t, run.u[::every], lw=0.8, label=f"recorded: {LAW_LABELS.get(run.law, run.law)}")
    axs[1].plot(
        t, res.u[::every], lw=0.8, alpha=0.8, label=f"rerun: {LAW_LABELS.get(res.law, res.law)}"
    )
    axs[1].set_ylabel("u [V]")
    axs[2].plot(t, res.u[::every] - run.u[::every], lw=0.8)
    axs[2].set_ylabel("rerun - recorded [V]")
    axs[2].set_xlabel("time [s]")
    for ax in axs:
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[1].legend(loc="upper right")
    axs[0].set_title("open-loop rerun on the recorded measurements")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
