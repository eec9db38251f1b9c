"""The offline closed-loop engine: plant + controller at the control rate, compiled end to end.

Per tick k (t_k = k h): the plant's angle plus noise is measured (then quantised if
``plant.noise.quantisation_bits``: ``ehs_sim.core.noise.quantise``), the controller computes u_k
(``ehs_control.core.laws.controller_step``, the very function the ROS node calls), u_k is held
over [t_k, t_k + h) while the plant advances (``ehs_sim.core.plant.plant_step``). Everything is
recorded at full rate. The loop runs in chunks so a progress bar can follow long runs.

Missed control periods (``run.miss_rate``, ``run.miss_burst``, ``run.miss_seed``; off by
default): events of ``miss_burst`` consecutive periods in which the controller does not run and
the pump holds the last voltage, as when a real-time loop wakes late. At the first tick after a
burst the engine does what such a loop does: the core catch-up
(``ehs_control.core.laws.controller_catch_up``: the missed periods with the held voltage and the
angle interpolated between the last sample used and the current one), then the normal period.
Recorded for a missed tick: ``u`` = the held voltage, ``est`` = the read-out of its missed
period (computed at the catch-up tick; NaN if the run ends or stops before it), ``missed`` = True.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.core.jit import njit
from ehs_control.core.laws import (
    ESTIMATE_NAMES,
    N_ESTIMATES,
    N_TRUTH,
    RBF_WORK_SHAPE,
    Controller,
    controller_catch_up,
    controller_step,
)
from ehs_control.core.misses import miss_schedule
from ehs_control.core.model import active_torque
from ehs_control.core.params import Config
from ehs_control.core.trajectories import Trajectory, trajectory_from_config
from ehs_sim.core.metrics import MetricsAccumulator, compute_metrics
from ehs_sim.core.noise import NoiseStream, quantise
from ehs_sim.core.plant import N_STATES, WORK_ROWS, Plant, plant_step
from ehs_sim.core.verdict import LoopEvidence, diverged, saturated_ticks, verdict

__all__ = ["RunResult", "simulate"]

CHUNK_TICKS = 5000


@njit(cache=True, nogil=True)  # (nogil: the writers of a streamed run work meanwhile)
def run_ticks(
    k0: int,
    k1: int,
    x: np.ndarray,
    pp: np.ndarray,
    h: float,
    substeps: int,
    tol: float,
    err_tol: float,
    max_substeps: int,
    leak_tick: int,
    load_tick: int,
    ct_on: float,
    tau_on: float,
    angle_limit: float,
    cp: np.ndarray,
    pp_nom: np.ndarray,
    centres: np.ndarray,
    xs: np.ndarray,
    refs: np.ndarray,
    noise: np.ndarray,
    quant_bits: int,
    u_open: np.ndarray,
    open_loop: bool,
    rec_x: np.ndarray,
    rec_y: np.ndarray,
    rec_u: np.ndarray,
    rec_est: np.ndarray,
    work: np.ndarray,
    jac: np.ndarray,
    truth: np.ndarray,
    est: np.ndarray,
    rbf_work: np.ndarray,
    missed: np.ndarray,
    base: int,
    method: int,
) -> int:
    """Run ticks [k0, k1); returns the first tick not run (< k1 if the plant left its range).

    The per-tick arrays (``refs``, ``noise``, ``u_open`` and the ``rec_*`` records) hold ticks
    from ``base`` on (row ``k - base`` is tick k): the whole run (``base`` = 0), or a window that
    the caller slides along the run. ``missed`` covers the whole run.

    ``missed`` (bool per tick, or empty for none): ticks at which the controller does not run
    (never tick 0); see the module docstring.
    """
    any_missed = missed.size > 0
    for k in range(k0, k1):
        ct = ct_on if k >= leak_tick else 0.0
        tau = tau_on if k >= load_tick else 0.0
        y = quantise(x[0] + noise[k - base], quant_bits)
        for i in range(4):
            truth[i] = x[i]
        truth[4] = ct
        truth[5] = tau
        if open_loop:
            u = u_open[k - base]
        elif any_missed and missed[k]:
            u = rec_u[k - 1 - base]  # the pump holds the last voltage
        else:
            if any_missed and k > 0:
                m = 0  # the missed periods just before this tick
                while missed[k - 1 - m]:
                    m += 1
                if m > 0:
                    controller_catch_up(
                        cp,
                        pp_nom,
                        centres,
                        xs,
                        rec_y[k - m - 1 - base],
                        y,
                        refs[k - m - base : k - base],
                        rec_u[k - 1 - base],
                        truth,
                        est,
                        rbf_work,
                        rec_est[k - m - base : k - base],
                    )
            r = refs[k - base]
            u = controller_step(cp, pp_nom, centres, xs, y, r, truth, est, rbf_work, math.nan)
            for i in range(est.size):
                rec_est[k - base, i] = est[i]
        for i in range(4):
            rec_x[k - base, i] = x[i]
        rec_y[k - base] = y
        rec_u[k - base] = u
        plant_step(x, u, ct, tau, pp, h, substeps, tol, err_tol, max_substeps, work, jac, method)
        if not (math.isfinite(x[0]) and math.isfinite(x[1]) and abs(x[0]) < angle_limit):
            return k + 1
    return k1


@dataclass
class RunResult:
    """Full-rate record of one run. Arrays have one row per control tick."""

    law: str
    trajectory: dict[str, Any]
    t: np.ndarray
    x: np.ndarray  # (N, 4) true phi, w, P1, P2 at t_k
    y_meas: np.ndarray  # measured (noisy) angle
    ref: np.ndarray  # (N, 4) yd and derivatives
    u: np.ndarray  # applied voltage over [t_k, t_k + h)
    est: np.ndarray  # (N, N_ESTIMATES) controller read-out (NaN for open loop)
    ct: np.ndarray  # leakage coefficient in force
    tau_load: np.ndarray  # load torque in force
    x3: np.ndarray  # true A (P1 - P2) / J
    windows: dict[str, tuple[float, float]]
    config: Config
    stopped_early: str | None = None
    wall_time_s: float = 0.0
    missed: np.ndarray | None = None  # True where the controller missed the period (engine)
    k0: int = 0  # the tick of row 0 (a chunk handed to a sink)
    #: the engine's metrics of the whole run, accumulated chunk by chunk (None: from the arrays)
    accumulated: MetricsAccumulator | None = None
    ticks: int | None = None  # ticks the run took (None: the arrays' length)
    missed_total: int | None = None  # missed periods of the whole run (None: from ``missed``)
    #: what a stack's or a log's records say about its loop (None: the offline engine's run)
    loop: LoopEvidence | None = None

    def metrics(self) -> dict[str, Any]:
        """``metrics.json`` content (see :func:`ehs_sim.core.metrics.compute_metrics`): of the
        whole run, also when the result keeps no record (``simulate(keep=False)``)."""
        ticks = self.t.size if self.ticks is None else self.ticks
        h = float(self.config["plant"]["period"])
        missed = (
            self.missed_total
            if self.missed_total is not None
            else (0 if self.missed is None else int(np.count_nonzero(self.missed)))
        )
        extra = {
            "law": self.law,
            "trajectory": self.trajectory["kind"],
            "trajectory_params": self.trajectory,
            "duration_s": float(self.t[-1]) if self.t.size else max(ticks - 1, 0) * h,
            "noise": bool(self.config["plant"]["noise.enabled"]),
            "seed": int(self.config["plant"]["noise.seed"]),
            "stopped_early": self.stopped_early,
            # the record ends before run.duration: the run was cut short (``stopped_early``)
            "partial": self.stopped_early is not None,
            "requested_duration_s": float(self.config["run"]["duration"]),
            "wall_time_s": self.wall_time_s,
            # periods the offline engine's run.miss_* injection made the controller miss
            "missed_periods": missed,
        }
        if self.accumulated is not None:
            out = self.accumulated.result(extra)
        else:
            out = compute_metrics(
                self.t,
                self.x[:, 0],
                self.x[:, 1],
                self.ref,
                self.u,
                self.windows,
                extra,
                settle=float(self.config["run"]["metrics.switch_settle"]),
            )
        return self._with_verdict(out, ticks, h)

    def _with_verdict(self, out: dict[str, Any], ticks: int, h: float) -> dict[str, Any]:
        """``out`` with ``stable`` (the angle stayed in range and finite) and the run's
        verdict, ``valid`` and ``verdict_reasons`` (:mod:`ehs_sim.core.verdict`)."""
        limit = float(self.config["plant"]["limits.angle"])
        left = diverged(self.stopped_early, self.x[:, 0] if self.x.size else None, limit)
        out["stable"] = not left
        expected = int(round(float(self.config["run"]["duration"]) / h)) + 1
        loop = self.loop
        if loop is not None:  # the actuator side's limit: the smallest one in force
            sections = ("controller", "plant")
            limits = [self.config[s]["safety.voltage_limit"] for s in sections]
            n_sat, limit = saturated_ticks(self.u, limits)
            loop = replace(loop, saturated=n_sat, limit_v=limit)
        out.update(verdict(out, is_diverged=left, ticks=ticks, expected=expected, loop=loop))
        return out

    def rows(self, lo: int, hi: int) -> RunResult:
        """Rows [lo, hi) as a result of their own (views; ``k0`` = the first one's tick)."""
        sl = slice(lo, hi)
        return replace(
            self,
            t=self.t[sl], x=self.x[sl], y_meas=self.y_meas[sl], ref=self.ref[sl], u=self.u[sl],
            est=self.est[sl], ct=self.ct[sl], tau_load=self.tau_load[sl], x3=self.x3[sl],
            missed=None if self.missed is None else self.missed[sl], k0=self.k0 + lo,
            accumulated=None, ticks=None, missed_total=None,
        )  # fmt: skip

    def detached(self) -> RunResult:
        """A copy whose arrays are its own (a sink's piece is a view, valid during the call)."""
        return replace(
            self,
            t=self.t.copy(), x=self.x.copy(), y_meas=self.y_meas.copy(), ref=self.ref.copy(),
            u=self.u.copy(), est=self.est.copy(), ct=self.ct.copy(),
            tau_load=self.tau_load.copy(), x3=self.x3.copy(),
            missed=None if self.missed is None else self.missed.copy(),
        )  # fmt: skip

    def columns(self) -> dict[str, np.ndarray]:
        """Named columns (SI units) for a table: t, truth, measurement, reference, u, estimates."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        for i, name in enumerate(("phi", "w", "p1", "p2")):
            cols[name] = self.x[:, i]
        cols.update(
            {"x3": self.x3, "ct": self.ct, "tau_load": self.tau_load, "y_meas": self.y_meas}
        )
        for i, name in enumerate(("yd", "yd_dot", "yd_ddot", "yd_dddot")):
            cols[name] = self.ref[:, i]
        cols["u"] = self.u
        weights = self.law == "ofnbsmc"
        for i, name in enumerate(ESTIMATE_NAMES):
            if name.startswith("w") and name[1:].isdigit() and not weights:
                continue
            cols[name] = self.est[:, i]
        return cols


def simulate(
    config: Config,
    *,
    voltage_profile: tuple[np.ndarray, np.ndarray] | None = None,
    trajectory: Trajectory | None = None,
    progress: Callable[[int, int], None] | None = None,
    sink: Callable[[RunResult], None] | None = None,
    keep: bool = True,
) -> RunResult:
    """Run one closed-loop (or open-loop) simulation described by ``config``.

    Parameters
    ----------
    config : Config
        Validated parameters (plant, controller, trajectory, run sections).
    voltage_profile : (t, u) arrays, optional
        Drive the plant open loop with u(t) sampled at each tick (zero-order hold of the table:
        the last row at or before t_k); the controller is not run.
    trajectory : Trajectory, optional
        Overrides the one the ``trajectory`` section describes.
    progress : callable(done_ticks, total_ticks), optional
        Called after every chunk.
    sink : callable(RunResult), optional
        Called after every chunk with a :class:`RunResult` of that chunk's ticks (views, valid
        during the call; ``k0`` = the chunk's first tick): stream writers follow the run.
    keep : bool
        Keep the full-rate record in the result (default). False: the engine holds one chunk
        (and the few ticks before it that a catch-up reads), the result's arrays are empty and
        its metrics are the ones accumulated along the run: memory no longer grows with the run.
    """
    run = _Run(config, voltage_profile, trajectory)
    size = run.n if keep else min(run.n, CHUNK_TICKS + run.margin)
    buf = _Buffers.allocate(size)
    rsec = config["run"]
    acc = MetricsAccumulator(run.windows, float(rsec["metrics.switch_settle"]))
    start = time.perf_counter()
    n_done = _run_chunks(run, buf, acc, keep, sink, progress)
    if keep:
        result = run.chunk_result(buf, 0, n_done)
    else:
        result = run.chunk_result(buf, n_done, n_done, base=n_done)
    if n_done < run.n:
        result.stopped_early = (
            f"plant left its range at t = {(n_done - 1) * run.h:.4f} s "
            f"(|phi| >= {run.plant.angle_limit:g} rad or non-finite): the loop is unstable"
        )
    result.wall_time_s = time.perf_counter() - start
    result.accumulated = acc
    result.ticks = n_done
    result.missed_total = int(np.count_nonzero(run.missed[:n_done])) if run.missed.size else 0
    return result


class _Run:
    """What one run is made of: plant, controller, trajectory, noise, missed periods, the
    scenario's windows; checked and built from the configuration before any tick."""

    def __init__(
        self,
        config: Config,
        voltage_profile: tuple[np.ndarray, np.ndarray] | None,
        trajectory: Trajectory | None,
    ) -> None:
        self.config = config
        self.plant = plant = Plant(config["plant"])
        self.h = h = plant.period
        duration = float(config["run"]["duration"])
        self.n = int(round(duration / h)) + 1
        self.traj = trajectory or trajectory_from_config(config["trajectory"])
        psec = config["plant"]
        self.noisy = bool(psec["noise.enabled"] and psec["noise.power"] > 0)
        self.noise = NoiseStream(
            h, psec["noise.power"], psec["noise.sample_time"], psec["noise.seed"]
        )
        self.quant_bits = int(psec["noise.quantisation_bits"])
        csec = config["controller"]
        self.profile = voltage_profile
        self.open_loop = open_loop = voltage_profile is not None
        if not open_loop and abs(float(csec["period"]) - h) > 1e-15:
            raise ConfigError(
                f"controller.period ({csec['period']:g} s) must equal plant.period "
                f"({h:g} s) in the offline engine"
            )
        if open_loop:
            _sample_profile(voltage_profile, np.zeros(1))  # reject a bad table before running
        self.controller = Controller(csec, self.traj.peak_speed())
        rsec = config["run"]
        self.missed = np.zeros(0, dtype=np.bool_)
        if not open_loop and rsec["miss_rate"] > 0.0:
            self.missed = miss_schedule(
                self.n, rsec["miss_rate"], rsec["miss_burst"], rsec["miss_seed"]
            )
        # ticks before a chunk that the first tick after a missed burst reads (catch-up)
        self.margin = 1 + (_longest_run(self.missed) if self.missed.size else 0)
        self.windows = plant.scenario.windows(duration, float(rsec["metrics.transient"]))
        self.law = "open-loop" if open_loop else self.controller.law
        self.described = self.traj.describe() | {"kind": config["trajectory"]["kind"]}

    def fill_inputs(self, buf: _Buffers, k: int, k_end: int) -> None:
        """The reference, noise and open-loop voltage of ticks [k, k_end) into ``buf``."""
        sl = slice(k - buf.base, k_end - buf.base)
        t_chunk = np.arange(k, k_end) * self.h
        buf.refs[sl] = self.traj.sample(t_chunk)
        buf.noise[sl] = self.noise.take(k, k_end) if self.noisy else 0.0
        if self.open_loop:
            buf.u_open[sl] = _sample_profile(self.profile, t_chunk)

    def run_ticks(self, buf: _Buffers, k: int, k_end: int) -> int:
        """The compiled loop (:func:`run_ticks`) over ticks [k, k_end); the first not run."""
        plant, ctl, sc = self.plant, self.controller, self.plant.scenario
        return run_ticks(
            k, k_end, plant.x, plant.pp, self.h, plant.substeps, plant.tol, plant.err_tol,
            plant.max_substeps, sc.leak_tick, sc.load_tick, sc.leak, sc.load,
            plant.angle_limit, ctl.cp, ctl.pp, ctl.centres, ctl.xs, buf.refs, buf.noise,
            self.quant_bits, buf.u_open, self.open_loop, buf.rec_x, buf.rec_y, buf.rec_u,
            buf.rec_est, buf.work, buf.jac, buf.truth, ctl.estimates, buf.rbf_work,
            self.missed, buf.base, plant.method,
        )  # fmt: skip

    def chunk_result(self, buf: _Buffers, lo: int, hi: int, base: int | None = None) -> RunResult:
        """The record of ticks [lo, hi) (views of ``buf``, whose row 0 is tick ``base``,
        default ``buf.base``)."""
        base = buf.base if base is None else base
        sl = slice(lo - base, hi - base)
        ticks = np.arange(lo, hi)
        ct, tau = self.plant.scenario.at_ticks(ticks)
        rec_x = buf.rec_x
        return RunResult(
            law=self.law,
            trajectory=self.described,
            t=ticks * self.h,
            x=rec_x[sl],
            y_meas=buf.rec_y[sl],
            ref=buf.refs[sl],
            u=buf.rec_u[sl],
            est=buf.rec_est[sl],
            ct=ct,
            tau_load=tau,
            x3=active_torque(rec_x[sl, 2], rec_x[sl, 3], self.plant.pp),
            windows=self.windows,
            config=self.config,
            missed=self.missed[lo:hi] if self.missed.size else np.zeros(hi - lo, dtype=np.bool_),
            k0=lo,
        )


@dataclass
class _Buffers:
    """The compiled loop's arrays: per tick (row ``k - base`` is tick k; the whole run, or a
    window slid along it) and its scratch."""

    rec_x: np.ndarray
    rec_y: np.ndarray
    rec_u: np.ndarray
    rec_est: np.ndarray
    refs: np.ndarray
    noise: np.ndarray
    u_open: np.ndarray
    work: np.ndarray
    jac: np.ndarray
    truth: np.ndarray
    rbf_work: np.ndarray
    base: int = 0

    @classmethod
    def allocate(cls, size: int) -> _Buffers:
        """Buffers of ``size`` ticks from tick 0."""
        return cls(
            rec_x=np.zeros((size, N_STATES)),
            rec_y=np.zeros(size),
            rec_u=np.zeros(size),
            rec_est=np.full((size, N_ESTIMATES), np.nan),
            refs=np.zeros((size, 4)),
            noise=np.zeros(size),
            u_open=np.zeros(size),
            work=np.zeros((WORK_ROWS, N_STATES)),
            jac=np.zeros((N_STATES, N_STATES)),
            truth=np.zeros(N_TRUTH),
            rbf_work=np.zeros(RBF_WORK_SHAPE),
        )

    def make_room(self, k: int, k_end: int, margin: int) -> None:
        """Slide the window so that it holds ticks [k - margin, k_end) when [base, k_end) does
        not fit: the ``margin`` ticks before ``k`` are the catch-up's and the sink's lag."""
        base = self.base
        if k_end - base <= self.rec_y.size:
            return
        keep_from = k - margin
        for arr in (self.rec_x, self.rec_y, self.rec_u, self.rec_est, self.refs, self.noise,
                    self.u_open):  # fmt: skip
            arr[: k - keep_from] = arr[keep_from - base : k - base]
        self.rec_est[k - keep_from :] = np.nan
        self.base = keep_from


def _run_chunks(
    run: _Run,
    buf: _Buffers,
    acc: MetricsAccumulator,
    keep: bool,
    sink: Callable[[RunResult], None] | None,
    progress: Callable[[int, int], None] | None,
) -> int:
    """The run, chunk by chunk: inputs, the compiled loop, the metrics, the sink and the
    progress after each; returns the ticks run (fewer than ``run.n`` if the plant left its
    range)."""
    k = 0
    emitted = 0  # ticks handed to the sink
    n = run.n
    while k < n:
        k_end = min(k + CHUNK_TICKS, n)
        if not keep:
            buf.make_room(k, k_end, run.margin)
        run.fill_inputs(buf, k, k_end)
        reached = run.run_ticks(buf, k, k_end)
        sl = slice(k - buf.base, reached - buf.base)
        rows = (buf.rec_x[sl, 0], buf.rec_x[sl, 1], buf.refs[sl], buf.rec_u[sl])
        acc.add(np.arange(k, reached) * run.h, *rows)
        if sink is not None:
            # a missed tick's read-out is filled in at its burst's catch-up tick, up to
            # `margin - 1` ticks later: hand over only the ticks whose read-out is final
            last = reached < k_end or reached == n
            upto = reached if last else max(emitted, reached - (run.margin - 1))
            if upto > emitted:
                sink(run.chunk_result(buf, emitted, upto))
                emitted = upto
        if progress is not None:
            progress(reached, n)
        if reached < k_end:
            return reached
        k = k_end
    return n


def _longest_run(mask: np.ndarray) -> int:
    """The longest stretch of consecutive True in ``mask``."""
    if not mask.any():
        return 0
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return int(np.max(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)))


def _sample_profile(profile: tuple[np.ndarray, np.ndarray], t: np.ndarray) -> np.ndarray:
    """Zero-order hold of a (t, u) table on the tick times (before the first row: first value)."""
    tp, up = (np.asarray(a, dtype=float) for a in profile)
    if tp.ndim != 1 or tp.shape != up.shape or tp.size == 0:
        raise EhsError("voltage profile needs matching, non-empty t and u columns")
    if np.any(np.diff(tp) <= 0):
        raise EhsError("voltage profile times must be strictly increasing")
    if not (np.all(np.isfinite(tp)) and np.all(np.isfinite(up))):
        raise EhsError("voltage profile contains non-finite values")
    idx = np.clip(np.searchsorted(tp, t + 1e-12, side="right") - 1, 0, tp.size - 1)
    return np.ascontiguousarray(up[idx])
