"""Matplotlib figures of single runs and of the paper reproduction (Figures 3-10 in spirit).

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

__all__ = ["RunPlots", "envelope", "plot_reproduction", "plot_rerun", "plot_run"]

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


def _switches(ax: Any, switches: Sequence[float]) -> None:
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


def _series(c: Columns, pp: np.ndarray) -> dict[str, np.ndarray]:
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
        f2 = model.f2(np.ascontiguousarray(c["w"]), pp)
        d2 = model.d2(np.ascontiguousarray(c["phi"]), np.ascontiguousarray(c["tau_load"]), pp)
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
        self.pp = model.physical_vector(result.config["plant"])
        self.per = max(1, n_ticks // buckets)
        self._env: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._carry: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, part: Any) -> None:
        """The traces of ``part`` (consecutive ticks of the run)."""
        c = part.columns()
        for name, y in _series(c, self.pp).items():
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
        tr = self._trace
        fig, axs = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
        axs[0].plot(*tr("yd_deg"), "k--", lw=1, label="reference $y_d$")
        axs[0].plot(*tr("phi_deg"), lw=1, label=r"angle $\varphi$")
        axs[0].set_ylabel("angle [deg]")
        axs[0].legend(loc="upper right")
        axs[1].plot(*tr("e1_deg"), lw=0.8)
        axs[1].set_ylabel(r"$e_1$ [deg]")
        axs[2].plot(*tr("e2_deg_s"), lw=0.8)
        axs[2].set_ylabel(r"$e_2$ [deg/s]")
        axs[3].plot(*tr("u"), lw=0.8)
        axs[3].set_ylabel("u [V]")
        axs[3].set_xlabel("time [s]")
        axs[0].set_title(f"{LAW_LABELS.get(self.law, self.law)}, trajectory {self.kind}")
        self._finish(fig, axs, path)

    def _finish(self, fig: Any, axs: Any, path: Path) -> None:
        """Switch lines, grid and short tick labels on every axis; save ``path``, close."""
        for ax in axs:
            _switches(ax, self.switches)
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))  # (fits the margin)
        fig.subplots_adjust(**_RUN_LAYOUT)
        fig.savefig(path, dpi=110)
        plt.close(fig)

    def _draw_estimates(self, path: Path) -> None:
        tr = self._trace
        fig, axs = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
        axs[0].plot(*tr("w"), lw=1, label="true w")
        axs[0].plot(*tr("x2h"), lw=0.8, label=r"$\hat x_2$")
        axs[0].set_ylabel("velocity [rad/s]")
        axs[1].plot(*tr("acc"), "k", lw=1, alpha=0.6, label="true $x_3 + f_2 + d_2$")
        axs[1].plot(*tr("x3"), lw=0.8, alpha=0.6, label="true $x_3$")
        axs[1].plot(*tr("x3h"), lw=0.8, label=r"$\hat x_3$")
        axs[1].set_ylabel(r"[rad/s$^2$]")
        axs[2].plot(*tr("xe2h"), lw=0.8, label=r"$\hat x_{e2}$")
        axs[2].set_ylabel(r"$\hat x_{e2}$ [rad/s$^3$]")
        axs[3].plot(*tr("f2d2"), "k", lw=1, alpha=0.6, label="true $f_2 + d_2$")
        axs[3].plot(*tr("f2h_xe1h"), lw=0.8, label=r"$\hat f_2 + \hat x_{e1}$")
        axs[3].plot(*tr("f2h"), lw=0.6, alpha=0.7, label=r"$\hat f_2$")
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


def _overlay(
    traces: Mapping[str, Columns],
    laws: Sequence[str],
    quantity: str,
    ylabel: str,
    title: str,
    path: Path,
    switches: Sequence[float],
    *,
    log: bool = False,
    truth: tuple[str, Columns, str] | None = None,
) -> Path:
    """One panel per law (shared x) of ``quantity`` for the given laws."""
    fig, axs = plt.subplots(
        len(laws), 1, figsize=(10, 2.2 * len(laws) + 0.8), sharex=True, squeeze=False
    )
    for ax, law in zip(axs[:, 0], laws, strict=True):
        c = traces[law]
        if truth is not None:
            tq, tc, tlabel = truth
            ax.plot(tc["t"], tc[tq], "k", lw=1.2, alpha=0.6, label=tlabel)
        ax.plot(c["t"], c[quantity], lw=0.8, color=LAW_COLORS[law], label=LAW_LABELS[law])
        if log:
            ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_ylabel(ylabel)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
        _switches(ax, switches)
    axs[0, 0].set_title(title)
    axs[-1, 0].set_xlabel("time [s]")
    _fixed_margins(fig, 2.2 * len(laws) + 0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fixed_margins(fig: Any, height: float) -> None:
    """Margins for a 10 in wide stack of panels ``height`` [in] tall: 0.5 in above (the title),
    0.6 in below (the time axis), the y labels in the left 8 %. What ``tight_layout`` gives these
    figures, without its text-extent pass (a third of ``ehs reproduce``'s plotting CPU)."""
    fig.subplots_adjust(
        left=0.08, right=0.98, top=1.0 - 0.5 / height, bottom=0.6 / height, hspace=0.35 / 2.2
    )


def plot_reproduction(
    traces: Mapping[tuple[str, str], Columns],
    table: Mapping[tuple[str, str], Mapping[str, Any]],
    paper: Mapping[tuple[str, str], Mapping[str, Any]],
    out_dir: Path,
    switches: Sequence[float],
    *,
    bars: bool = True,
) -> list[Path]:
    """Figures 3-10 in spirit: tracking, errors, estimates against C0, controls, RMSE bars.

    ``traces[(trajectory, law)]`` are decimated columns with derived ``e1_deg``/``e2_deg_s``;
    ``table`` our metrics, ``paper`` the paper's rows, keyed the same way. Figures 3-9 for the
    trajectories in ``traces``; with ``bars``, Fig. 10 for those in ``table``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    trajs = sorted({k[0] for k in traces}, key=["low", "high"].index)
    observer_laws = ["eso-bsmc", "dual-eso-bsmc", "ofnbsmc"]
    for traj in trajs:
        tr = {law: c for (tj, law), c in traces.items() if tj == traj}
        laws = [law for law in ("pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc") if law in tr]
        obs = [law for law in observer_laws if law in tr]
        c0 = tr.get("model-bsc")
        tag = f"{traj} frequency"
        paths.append(
            _overlay(
                tr,
                laws,
                "e1_deg",
                "$e_1$ [deg]",
                f"Fig. 3: angle tracking error, {tag}",
                out_dir / f"fig3_e1_{traj}.png",
                switches,
            )
        )
        paths.append(
            _overlay(
                tr,
                laws,
                "e2_deg_s",
                "$e_2$ [deg/s]",
                f"Fig. 4: velocity tracking error, {tag}",
                out_dir / f"fig4_e2_{traj}.png",
                switches,
            )
        )
        if c0 is not None and obs:
            paths.append(
                _overlay(
                    tr,
                    obs,
                    "xe2h",
                    r"$\hat x_{e2}$",
                    f"Fig. 5: lumped matched uncertainty estimate vs C0's ideal $f_3$, {tag}",
                    out_dir / f"fig5_xe2_{traj}.png",
                    switches,
                    truth=("xe2h", c0, "ideal (C0)"),
                )
            )
            paths.append(
                _overlay(
                    tr,
                    obs,
                    "x3h",
                    r"$\hat x_3$ [rad/s$^2$]",
                    f"Fig. 6: $\\hat x_3$ vs what it can estimate, $x_3 + f_2 + d_2$ "
                    f"(the split is unobservable from y, u), {tag}",
                    out_dir / f"fig6_x3_{traj}.png",
                    switches,
                    truth=("acc_total", c0, "true $x_3 + f_2 + d_2$ (C0's run)"),
                )
            )
            paths.append(
                _overlay(
                    tr,
                    [law for law in obs if law != "eso-bsmc"],
                    "xe1h",
                    r"$\hat x_{e1}$ [rad/s$^2$]",
                    f"Fig. 7-8: mismatched disturbance estimate vs C0's $d_2$, {tag}",
                    out_dir / f"fig7_xe1_{traj}.png",
                    switches,
                    truth=("xe1h", c0, "ideal $d_2$ (C0)"),
                )
            )
            if "ofnbsmc" in tr:
                paths.append(
                    _overlay(
                        tr,
                        ["ofnbsmc"],
                        "f2h_xe1h",
                        r"$\hat f_2 + \hat x_{e1}$ [rad/s$^2$]",
                        f"Fig. 7-8: C4's network + DO vs the true $f_2 + d_2$ they share, {tag}",
                        out_dir / f"fig8_f2_xe1_{traj}.png",
                        switches,
                        truth=("f2d2", c0, "true $f_2 + d_2$ (C0's run)"),
                    )
                )
                paths.append(
                    _overlay(
                        tr,
                        ["ofnbsmc"],
                        "f2h",
                        r"$\hat f_2$ [rad/s$^2$]",
                        f"Fig. 7: RBF friction estimate vs C0's true $f_2$, {tag}",
                        out_dir / f"fig7_f2_{traj}.png",
                        switches,
                        truth=("f2h", c0, "true $f_2$ (C0)"),
                    )
                )
        paths.append(
            _overlay(
                tr,
                [*laws, *(["model-bsc"] if c0 is not None else [])],
                "u",
                "u [V]",
                f"Fig. 9: control signals, {tag}",
                out_dir / f"fig9_u_{traj}.png",
                switches,
            )
        )
    if bars:
        paths.append(_l2_bars(table, paper, out_dir))
    return paths


def _l2_bars(
    table: Mapping[tuple[str, str], Mapping[str, Any]],
    paper: Mapping[tuple[str, str], Mapping[str, Any]],
    out_dir: Path,
) -> Path:
    """Fig. 10: the paper's first column against ours on the same metric, the integral norm
    sqrt(integral of e1^2 dt) (l2_e1_deg; the README shows that column is this norm), log
    scale, one panel per trajectory in ``table``."""
    trajs = sorted({k[0] for k in table}, key=["low", "high"].index)
    fig, axs = plt.subplots(1, len(trajs), figsize=(6 * len(trajs), 4), squeeze=False)
    for ax, traj in zip(axs[0], trajs, strict=True):
        laws = [
            law for law in ("pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc") if (traj, law) in table
        ]
        x = np.arange(len(laws))
        ours = [table[(traj, law)].get("l2_e1_deg") or np.nan for law in laws]
        theirs = [paper.get((traj, law), {}).get("paper_first_column", np.nan) for law in laws]
        ax.bar(x - 0.2, ours, 0.4, label="this implementation (L2 e1)")
        ax.bar(x + 0.2, theirs, 0.4, label="paper (first column = L2 e1)")
        ax.set_xticks(x, [LAW_LABELS[law].split()[0] for law in laws])
        ax.set_yscale("log")
        ax.set_ylabel("L2 e1 [deg s^0.5]")
        ax.set_title(f"Fig. 10: L2 norm of e1, {traj} frequency")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y", which="both")
    fig.tight_layout()
    path = out_dir / "fig10_l2.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
