"""``ehs identify``: the logs, the excitation check, the fit, what it identifies, the held-out
comparison (the steps of docs/identification.md)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ehs_control.core.errors import EhsError
from ehs_control.core.model import PHYSICAL_KEYS, physical_vector
from ehs_control.core.safety import motion_figures
from ehs_sim.core.plant import METHODS
from ehs_sim.identify.data import Record, load_record
from ehs_sim.identify.fit import Z95, FitResult, degenerate_at, fit
from ehs_sim.identify.initial import equation_error
from ehs_sim.identify.model import DEFAULT_FREE, GROUPS, HELD_ALWAYS
from ehs_sim.identify.problem import Problem, Series, cut_segments

__all__ = ["Identification", "NotExcitingError", "identify"]

#: the angle must move more than this [rad] for anything to be identified
MIN_MOTION = 1e-3


class NotExcitingError(EhsError):
    """The logs do not identify a parameter that was asked for (exit 2, named)."""


@dataclass
class Identification:
    records: list[Record]
    series: Series
    free: list[str]
    held: dict[str, str]  # parameter -> why it is held
    start: dict[str, float]  # configured values (controller.nominal.*)
    estimate: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    result: FitResult
    train: list[tuple[int, int]]
    holdout: list[tuple[int, int]]
    simulated_holdout: np.ndarray  # the model's angle on the held-out spans (NaN elsewhere)
    train_angles: np.ndarray  # the multiple-shooting fit's angle on the training spans
    nrmse: list[float]  # fit [%] per held-out span
    wall_s: float = 0.0  # the whole identification (start values, fits, comparison)


def _series(records: list[Record], leak_start: float, load_start: float) -> Series:
    """The records end to end, with the experiment's leakage and load timeline."""
    h = records[0].period
    for r in records[1:]:
        if abs(r.period - h) > 1e-12:
            raise EhsError(f"{r.path}: controller.period {r.period:g} s, the first log's {h:g} s")
    spans, lo = [], 0
    for r in records:
        spans.append((lo, lo + r.y.size))
        lo += r.y.size
    t = np.concatenate([r.t for r in records])
    return Series(
        h,
        np.concatenate([r.y for r in records]),
        np.concatenate([r.u for r in records]),
        (t >= leak_start).astype(float),
        (t >= load_start).astype(float),
        spans,
    )


def _check_motion(series: Series, records: list[Record], free: Sequence[str]) -> None:
    """NotExcitingError unless the angle moves and the voltage varies somewhere."""
    y, u = series.y[np.isfinite(series.y)], series.u[np.isfinite(series.u)]
    motion = float(np.ptp(y)) if y.size else 0.0
    varies = u.size > 0 and float(np.ptp(u)) > 0.0
    if motion < MIN_MOTION or not varies:
        why = (f"the angle moves {motion:.3g} rad (at least {MIN_MOTION:g} needed)"
               if motion < MIN_MOTION else "the voltage is constant")  # fmt: skip
        raise NotExcitingError(
            f"{', '.join(r.path for r in records)} does not excite the actuator ({why}): not "
            f"identifiable: {', '.join(free)}. Record a run with an excitation reference "
            "(trajectory.kind chirp, prbs or steps; docs/identification.md)"
        )


def _split(series: Series, holdout: float) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Training and held-out spans: the last ``holdout`` share of each log is held out."""
    train, held = [], []
    for lo, hi in series.spans:
        cut = hi - int(round(holdout * (hi - lo)))
        train.append((lo, cut))
        if cut < hi:
            held.append((cut, hi))
    return train, held


def identify(
    paths: Sequence[str | Path],
    params: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
    *,
    free: Sequence[str] | None = None,
    holdout: float = 0.25,
    segment: float = 0.25,
    leak_start: float = 0.0,
    load_start: float = math.inf,
    ci_limit: float = 0.05,
    fit_seconds: float = 4.0,
    delay: int = 0,
    cycle: int | None = None,
    jobs: int = 2,
    note: Callable[[str], None] = lambda _: None,
) -> Identification:
    """Identify the free parameters from ``paths`` (see the module docstring of
    :mod:`ehs_sim.identify.model` for what can be); NotExcitingError names what cannot be.
    ``cycle``, ``delay``: the bus timing (:func:`ehs_sim.identify.data.load_record`)."""
    began = time.perf_counter()
    records = [load_record(p, params, overrides, delay, cycle) for p in paths]
    series = _series(records, leak_start, load_start)
    cfg = records[0].config
    start = {k: float(cfg["controller"][f"nominal.{k}"]) for k in PHYSICAL_KEYS}
    asked = free is not None
    candidates = list(free) if asked else list(DEFAULT_FREE)
    if not asked and np.any(series.load_on):
        candidates.append("load_torque")
    _check_names(candidates, start)
    _check_motion(series, records, candidates)
    train, held = _split(series, holdout)
    pp0 = physical_vector(cfg["controller"], "nominal.")
    guess = equation_error(series, train, pp0)
    note(f"equation-error start: {', '.join(f'{k} {v:.4g}' for k, v in guess.items())}")
    theta0 = np.array([guess.get(k, start[k]) / start[k] for k in candidates])
    ctx = _Context(series, pp0, _fit_integrator(cfg["plant"]),
                   float(cfg["plant"]["limits.angle"]), jobs, records, asked, note)  # fmt: skip
    starts, ends = cut_segments(series.u, train, max(8, int(round(segment / series.h))))
    segs = _spread(starts, ends, fit_seconds / series.h)
    held_why: dict[str, str] = {k: "not identifiable apart (module docstring)" for k in HELD_ALWAYS}
    candidates, theta0 = _warm_up(ctx, candidates, theta0, segs, held_why)
    problem, result, candidates = _fit_until_identified(ctx, candidates, theta0, segs,
                                                        ci_limit, held_why)  # fmt: skip
    estimate = dict(start)
    ci: dict[str, tuple[float, float]] = {}
    for i, k in enumerate(candidates):
        estimate[k] = start[k] * float(result.theta[i])
        half = Z95 * float(result.std[i]) * start[k]
        ci[k] = (estimate[k] - half, estimate[k] + half)
    for k in start:
        if k not in candidates and k not in held_why:
            held_why[k] = "held at its configured value"
    train_angles = problem.angles(result.theta, result.x0)
    sim, nrmse = _compare(series, held, problem.pp_of(result.theta), ctx.integ, ctx.limit, jobs)
    return Identification(records, series, candidates, held_why, start, estimate, ci, result,
                          train, held, sim, train_angles, nrmse,
                          time.perf_counter() - began)  # fmt: skip


@dataclass
class _Context:
    """What every fit of one identification shares."""

    series: Series
    pp0: np.ndarray
    integ: np.ndarray
    limit: float
    jobs: int
    records: list[Record]
    asked: bool  # the free parameters were named (--free): a weak one is refused, not held
    note: Callable[[str], None]

    def problem(self, free: Sequence[str], segs: tuple[np.ndarray, np.ndarray]) -> Problem:
        return Problem(self.series, self.pp0, free, *segs, self.integ, self.limit, self.jobs)


def _fit_integrator(plant: Any) -> np.ndarray:
    """The fit's model: sdirk3 at its fixed substeps (no error control), the cheapest form of
    the plant model that the identification's figures were measured with (docs)."""
    return np.array(
        [plant["integrator.substeps"], plant["integrator.newton_tol"], 0.0,
         plant["integrator.max_substeps"], METHODS.index("sdirk3")], float,
    )  # fmt: skip


def _warm_up(
    ctx: _Context,
    candidates: list[str],
    theta0: np.ndarray,
    segs: tuple[np.ndarray, np.ndarray],
    held_why: dict[str, str],
) -> tuple[list[str], np.ndarray]:
    """Drop the candidates structurally degenerate at the start (one Jacobian: no fit
    resolves them), then a fit on a quarter of the segments (most iterations cost a quarter
    there); returns the candidates left and their start."""
    few = _spread(*segs, 0.25 * float(np.sum(segs[1] - segs[0])))
    blind = degenerate_at(ctx.problem(candidates, few), theta0)
    if blind:
        why = "the data cannot tell it from the others (degenerate information)"
        _refuse_or_hold(ctx.records, dict.fromkeys(blind, why), ctx.asked, candidates)
        held_why |= {k: f"not identifiable from this log: {why}" for k in blind}
        keep = [i for i, k in enumerate(candidates) if k not in blind]
        candidates, theta0 = [candidates[i] for i in keep], theta0[keep]
    warm = fit(ctx.problem(candidates, few), theta0)
    ctx.note(f"warm-up on {few[0].size} segments: {warm.iterations} Jacobians, "
             f"{warm.wall_s:.1f} s")  # fmt: skip
    return candidates, warm.theta


def _fit_until_identified(
    ctx: _Context,
    candidates: list[str],
    theta0: np.ndarray,
    segs: tuple[np.ndarray, np.ndarray],
    ci_limit: float,
    held_why: dict[str, str],
) -> tuple[Problem, FitResult, list[str]]:
    """Fit; hold (or refuse) the candidates not identified (:func:`_weak`) and fit again
    without them, until every one left is identified."""
    while True:
        problem = ctx.problem(candidates, segs)
        result = fit(problem, theta0)
        ctx.note(f"fit of {', '.join(candidates)}: {result.iterations} Jacobians, residual "
                 f"RMS {result.rms:.3g} rad, {result.wall_s:.1f} s")  # fmt: skip
        weak = _weak(candidates, result, ci_limit)
        if not weak:
            return problem, result, candidates
        _refuse_or_hold(ctx.records, weak, ctx.asked, candidates)
        held_why |= {k: f"not identifiable from this log: {why}" for k, why in weak.items()}
        keep = [i for i, k in enumerate(candidates) if k not in weak]
        candidates, theta0 = [candidates[i] for i in keep], result.theta[keep]


def _refuse_or_hold(
    records: list[Record], weak: dict[str, str], asked: bool, candidates: list[str]
) -> None:
    """NotExcitingError naming the ``weak`` parameters if they were asked for (``--free``) or
    are all there is; else they will be held."""
    if weak and (asked or len(weak) == len(candidates)):
        raise NotExcitingError(
            f"{', '.join(r.path for r in records)}: not identifiable from this log: "
            + "; ".join(f"{k} ({why})" for k, why in weak.items())
            + ". Excite more (docs/identification.md) or leave it out of --free"
        )


def _spread(starts: np.ndarray, ends: np.ndarray, ticks: float) -> tuple[np.ndarray, np.ndarray]:
    """At most ``ticks`` of the segments, taken evenly over them (every segment's information
    costs one simulation of it per Jacobian column: the fit's time grows with it)."""
    total = float(np.sum(ends - starts))
    if total <= ticks:
        return starts, ends
    n = max(1, int(starts.size * ticks / total))
    pick = np.unique(np.round(np.linspace(0, starts.size - 1, n)).astype(int))
    return starts[pick], ends[pick]


def _check_names(names: Sequence[str], start: dict[str, float]) -> None:
    for k in names:
        if k not in GROUPS:
            raise EhsError(f"--free {k}: not a parameter the angle identifies (one of "
                           f"{', '.join(GROUPS)})")  # fmt: skip
        if not start[k] > 0:
            raise EhsError(f"controller.nominal.{k} = {start[k]:g}: the fit scales the "
                           "configured value, set a positive one")  # fmt: skip


def _weak(names: Sequence[str], result: FitResult, ci_limit: float) -> dict[str, str]:
    """Parameters whose information is degenerate or whose 95 % interval is too wide."""
    out = {}
    for i, k in enumerate(names):
        rel = Z95 * result.std[i] / max(result.theta[i], 1e-300)
        if k in result.degenerate:
            out[k] = "the data cannot tell it from the others (degenerate information)"
        elif not rel < ci_limit:
            out[k] = f"95 % interval +-{100 * rel:.3g} % (limit {100 * ci_limit:g} %)"
    return out


def _compare(
    series: Series,
    spans: list[tuple[int, int]],
    pp: np.ndarray,
    integ: np.ndarray,
    limit: float,
    jobs: int,
) -> tuple[np.ndarray, list[float]]:
    """The model simulated over each held-out span from an initial state fitted to its first
    0.1 s (as ``compare`` estimates initial conditions), and the NRMSE fit [%] of each:
    100 (1 - ||y - y_model|| / ||y - mean(y)||)."""
    out = np.full(series.y.size, np.nan)
    fits = []
    for lo, hi in spans:
        st, en = cut_segments(series.u, [(lo, hi)], hi - lo)
        if not st.size:
            continue
        first = Problem(series, pp, (), st[:1], np.minimum(st[:1] + 1000, en[:1]), integ,
                        limit, jobs)  # fmt: skip
        z = least_squares(first.residuals, first.join([], first.initial_states(np.zeros(0))),
                          jac=first.jacobian, method="lm", x_scale="jac").x  # fmt: skip
        whole = Problem(series, pp, (), st, en, integ, limit, jobs)
        x0 = whole.initial_states(np.zeros(0))
        x0[0] = first.split(z)[1][0]
        sim = whole.angles(np.zeros(0), x0)
        y = series.y[lo:hi]
        model = np.where(np.isin(np.arange(lo, hi), whole.rows), sim[lo:hi], np.nan)
        out[lo:hi] = model
        ok = np.isfinite(y) & np.isfinite(model)
        spread = np.linalg.norm(y[ok] - y[ok].mean())
        fits.append(float(100.0 * (1.0 - np.linalg.norm(y[ok] - model[ok]) / spread)))
    return out, fits


def report(ident: Identification) -> dict[str, Any]:
    """The JSON report of an identification."""
    from ehs_sim.identify.data import describe
    from ehs_sim.identify.model import group_values

    r = ident.result
    est_groups, start_groups = group_values(ident.estimate), group_values(ident.start)
    params = {}
    for i, k in enumerate(ident.free):
        group, formula = GROUPS[k]
        lo, hi = ident.ci95[k]
        params[k] = {
            "estimate": ident.estimate[k], "ci95": [lo, hi],
            "ci95_relative": (hi - lo) / 2 / ident.estimate[k],
            "configured": ident.start[k], "stands_for": f"{group} = {formula}",
            "group_estimate": est_groups[group], "group_configured": start_groups[group],
            "theta": float(r.theta[i]),
        }  # fmt: skip
    return {
        "logs": [describe(rec) for rec in ident.records],
        "identified": params,
        "held": ident.held,
        "fit": {
            "residual_rms_rad": r.rms,
            "jacobians": r.iterations,
            "simulations": r.simulations,
            "wall_s": r.wall_s,
            "status": r.status,
            "identification_wall_s": ident.wall_s,
            "segments": int(r.x0.shape[0]),
        },  # fmt: skip
        "holdout": {
            "spans_s": [[a * ident.series.h, b * ident.series.h] for a, b in ident.holdout],
            "nrmse_fit_percent": ident.nrmse,
        },  # fmt: skip
        "nominal": {f"controller.nominal.{k}": v for k, v in ident.estimate.items()},
        "safety_motion": motion_figures(ident.estimate),
    }
