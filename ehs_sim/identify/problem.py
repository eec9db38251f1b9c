"""The output-error problem along the logs: segments, their initial states, residuals, Jacobian.

Multiple shooting: the training data is cut into segments (at every tick without a voltage,
and every ``segment`` seconds); each segment is simulated from its own initial state
(phi, w, P1 - P2), estimated with the parameters. The hydraulic actuator integrates its flow, so a
single simulation of a whole log drifts by the integral of any model error and leaves the angle
range long before a fit from the configured values converges; short segments keep the drift
small and their initial states absorb what came before. Parameters travel as multipliers
theta_i = p_i / p_i,start of the free physical parameters (:data:`~ehs_sim.identify.model.GROUPS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ehs_control.core.model import PP_CT, PP_TAU
from ehs_sim.identify.model import key_index, simulate_segments

__all__ = ["Problem", "Series", "cut_segments"]

#: finite-difference steps: theta (relative), phi0 [rad], w0 [rad/s], dP0 [MPa]
_STEPS = (1e-6, 1e-7, 1e-6, 1e-6)
_PRESSURE_UNIT = 1e6  # dP0 is fitted in MPa
#: the model's angle [rad] at every tick of a trial point it cannot be run at: a large residual
#: the optimiser steps back from
FAILED_ANGLE = 10.0


@dataclass
class Series:
    """The logs laid end to end on one grid of period ``h`` [s]: angle, voltage, whether the
    leakage and the load are on (the experiment's timeline), and each log's tick span."""

    h: float
    y: np.ndarray
    u: np.ndarray
    leak_on: np.ndarray
    load_on: np.ndarray
    spans: list[tuple[int, int]]


def cut_segments(
    u: np.ndarray, spans: Sequence[tuple[int, int]], length: int
) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of segments of at most ``length`` ticks inside ``spans``, split wherever
    u is not finite; a remainder shorter than ``length`` / 2 joins the segment before it."""
    starts: list[int] = []
    ends: list[int] = []
    for lo, hi in spans:
        ok = np.isfinite(u[lo:hi]).astype(np.int8)
        edges = np.diff(np.concatenate(([0], ok, [0])))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
            cuts = list(range(lo + a, lo + b, length)) + [lo + b]
            if len(cuts) > 2 and cuts[-1] - cuts[-2] < length // 2:
                del cuts[-2]
            starts += cuts[:-1]
            ends += cuts[1:]
    keep = [i for i in range(len(starts)) if ends[i] - starts[i] >= 8]
    return np.array([starts[i] for i in keep], np.int64), np.array(
        [ends[i] for i in keep], np.int64
    )


class Problem:
    """Residuals r(z) = phi_model - y at every training tick with an angle, z = [theta,
    then per segment (phi0, w0, dP0 in MPa)], and their Jacobian by forward differences whose
    columns run in ``jobs`` threads (the compiled simulation releases the GIL)."""

    def __init__(
        self,
        series: Series,
        pp0: np.ndarray,
        free: Sequence[str],
        starts: np.ndarray,
        ends: np.ndarray,
        integ: np.ndarray,
        angle_limit: float,
        jobs: int = 2,
    ) -> None:
        self.s, self.pp0, self.free = series, pp0.copy(), tuple(free)
        self.idx = [key_index(name) for name in self.free]
        self.starts, self.ends, self.integ, self.limit = starts, ends, integ, angle_limit
        self.jobs = max(1, int(jobs))
        inside = np.zeros(series.y.size, bool)
        seg_of = np.full(series.y.size, -1, np.int64)
        for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
            inside[a:b] = True
            seg_of[a:b] = i
        self.rows = np.flatnonzero(inside & np.isfinite(series.y))
        self.row_seg = seg_of[self.rows]
        self.n_free, self.n_seg = len(self.free), starts.size
        self.evaluations = 0

    @property
    def size(self) -> int:
        return self.n_free + 3 * self.n_seg

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta, x0 with dP0 in Pa) of ``z``."""
        x0 = z[self.n_free :].reshape(self.n_seg, 3).copy()
        x0[:, 2] *= _PRESSURE_UNIT
        return z[: self.n_free], x0

    def join(self, theta: np.ndarray, x0: np.ndarray) -> np.ndarray:
        x = np.asarray(x0, float).copy()
        x[:, 2] /= _PRESSURE_UNIT
        return np.concatenate([np.asarray(theta, float), x.ravel()])

    def pp_of(self, theta: np.ndarray) -> np.ndarray:
        """The physical vector with the free parameters at theta times their start."""
        pp = self.pp0.copy()
        for i, k in enumerate(self.idx):
            pp[k] = self.pp0[k] * theta[i]
        return pp

    def angles(self, theta: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """The model's angle at every tick of every segment (0 elsewhere)."""
        pp = self.pp_of(theta)
        ct = self.s.leak_on * pp[PP_CT]
        tau = self.s.load_on * pp[PP_TAU]
        out = np.zeros(self.s.y.size)
        u = np.nan_to_num(self.s.u)
        self.evaluations += 1
        try:
            simulate_segments(
                pp, self.starts, self.ends, x0, u, ct, tau, self.s.h, self.integ, self.limit, out
            )
        except ArithmeticError:  # a trial point where the model breaks down (a volume of 0)
            out[:] = FAILED_ANGLE
        return out

    def residuals(self, z: np.ndarray) -> np.ndarray:
        theta, x0 = self.split(z)
        return self.angles(theta, x0)[self.rows] - self.s.y[self.rows]

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """d r / d z (dense, rows x size) by forward differences: one simulation per free
        parameter and one per state component (all segments' at once: they do not interact)."""
        theta, x0 = self.split(z)
        jobs = [(theta, x0, None)]
        for i in range(self.n_free):
            t = theta.copy()
            t[i] += _STEPS[0] * max(1.0, abs(t[i]))
            jobs.append((t, x0, ("theta", i, t[i] - theta[i])))
        for c in range(3):
            x = x0.copy()
            step = _STEPS[1 + c] * (_PRESSURE_UNIT if c == 2 else 1.0)
            x[:, c] += step
            jobs.append((theta, x, ("state", c, _STEPS[1 + c])))
        with ThreadPoolExecutor(self.jobs) as pool:
            outs = list(pool.map(lambda j: self.angles(j[0], j[1])[self.rows], jobs))
        base = outs[0]
        jac = np.zeros((self.rows.size, self.size))
        segs = np.arange(self.rows.size)
        for (_, _, what), out in zip(jobs[1:], outs[1:], strict=True):
            kind, i, step = what
            col = (out - base) / step
            if kind == "theta":
                jac[:, i] = col
            else:
                jac[segs, self.n_free + 3 * self.row_seg + i] = col
        return jac

    def initial_states(self, theta: np.ndarray, window: int = 100) -> np.ndarray:
        """Each segment's (phi, w, P1 - P2) from the data: a quadratic through its first
        ``window`` angles gives phi, w and the acceleration a; the pressure difference is the
        one that gives a with the parameters theta (spec section 1's torque balance)."""
        pp = self.pp_of(theta)
        h, y = self.s.h, self.s.y
        x0 = np.zeros((self.n_seg, 3))
        for i, a in enumerate(self.starts):
            b = min(int(self.ends[i]), int(a) + window)
            t = np.arange(b - a) * h
            ok = np.isfinite(y[a:b])
            if ok.sum() < 3:
                near = y[a : self.ends[i]][np.isfinite(y[a : self.ends[i]])]
                x0[i, 0] = near[0] if near.size else 0.0
                continue
            c2, c1, c0 = np.polyfit(t[ok], y[a:b][ok], 2)
            x0[i, :2] = c0, c1
            x0[i, 2] = _pressure_for(c0, c1, 2.0 * c2, pp, self.s.load_on[a])
        return x0


def _pressure_for(phi: float, w: float, acc: float, pp: np.ndarray, load_on: float) -> float:
    """P1 - P2 [Pa] with J acc = A dP - tau_fr(w) - tau_ext(phi) (spec section 1)."""
    from ehs_control.core.model import PP_A, PP_J, external_torque, friction_torque

    torque = (
        pp[PP_J] * acc + friction_torque(w, pp) + external_torque(phi, load_on * pp[PP_TAU], pp)
    )
    return float(torque / pp[PP_A])
