"""The simulated EHPS: the physical model of spec section 1 integrated exactly enough to be truth.

Integrator (``plant.integrator.method``): ``rodas3`` (default), the Rosenbrock method RODAS3 with
step-size control inside the period (:mod:`ehs_sim.core.rodas`, docs/integrator.md); or
``sdirk3``, the former integrator, kept selectable (and as the machine baseline of
``bench/bench_core.py``) and described here.

sdirk3: Alexander's three-stage, stiffly accurate, L-stable SDIRK of order 3, with a
simplified Newton solve at every stage (the analytic 4x4 Jacobian at the step's start,
I - gamma dt J factorised once and shared by the three stages, rebuilt if an iteration
stalls), ``substeps`` steps per control period and the input held (zero-order hold).
L-stability is what makes it right at velocity reversals: the Coulomb term tanh(kc w) has a time
constant of J/(b2 kc) = 2 us there, which an explicit 1e-4 s step cannot follow, while an
implicit stage damps it exactly as the true dynamics do. Error control: an embedded
second-order estimate of each step's local error, weighted into the angle error it becomes
(:func:`_step_error`), decides whether a period needs more substeps (``integrator.error_tol``).
``test/sim/test_plant.py`` checks the angle against scipy's Radau at rtol = 1e-10 on held-out
voltage profiles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError
from ehs_control.core.jit import njit
from ehs_control.core.model import (
    PP_CT,
    PP_KC,
    PP_TAU,
    active_torque,
    jacobian,
    physical_vector,
    rhs,
)
from ehs_sim.core.rodas import RODAS_ROWS, hydraulic_weights, rodas_period

__all__ = ["METHODS", "Plant", "Scenario", "plant_step"]

#: ``plant.integrator.method`` choices, in the order of the kernel's ``method`` code
METHODS = ("rodas3", "sdirk3")

# Alexander (1977) SDIRK3, L-stable, stiffly accurate.
_G = 0.43586652150845899941601945
_T2 = (1.0 + _G) / 2.0
_B1 = -(6.0 * _G * _G - 16.0 * _G + 1.0) / 4.0
_B2 = (6.0 * _G * _G - 20.0 * _G + 5.0) / 4.0
SDIRK_A = np.array([[_G, 0.0, 0.0], [_T2 - _G, _G, 0.0], [_B1, _B2, _G]])
# Embedded second-order weights on the first two stages (sum b^ = 1, sum b^ c = 1/2 with
# c = [G, T2, 1]); the step's error estimate is dt sum (b - b^) k, b = SDIRK_A's last row.
_BH2 = (1.0 - 2.0 * _G) / (1.0 - _G)
_BH1 = 1.0 - _BH2
_E1, _E2, _E3 = _B1 - _BH1, _B2 - _BH2, _G

# Newton convergence: |dY_i| < tol * (|Y_i| + floor_i).
_FLOOR = np.array([1.0, 1.0, 1.0e6, 1.0e6])
_MAX_NEWTON = 16
_REFRESH = 4  # simplified-Newton iterations before the matrix is rebuilt
N_STATES = 4
WORK_ROWS = 10  # rows of the (WORK_ROWS, 4) workspace (either method)
assert RODAS_ROWS <= WORK_ROWS
STIFF_ZONE = 20.0  # |kc w| below which the Coulomb term is stiff (tanh not saturated)
ZONE_SUBSTEPS = 32  # substeps per period inside the stiff zone (at least)


@njit(cache=True)
def _lu4(m: np.ndarray, piv: np.ndarray) -> None:
    """LU factorisation of the 4x4 ``m`` in place with partial pivoting (unit lower triangle
    below the diagonal); ``piv[c]`` = the row exchanged with row c (stored as float)."""
    for c in range(N_STATES):
        p = c
        big = abs(m[c, c])
        for r in range(c + 1, N_STATES):
            if abs(m[r, c]) > big:
                big = abs(m[r, c])
                p = r
        piv[c] = p
        if p != c:
            for k in range(N_STATES):
                m[c, k], m[p, k] = m[p, k], m[c, k]
        inv = 1.0 / m[c, c]
        for r in range(c + 1, N_STATES):
            f = m[r, c] * inv
            m[r, c] = f
            if f != 0.0:
                for k in range(c + 1, N_STATES):
                    m[r, k] -= f * m[c, k]


@njit(cache=True)
def _lu_solve4(m: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:
    """Solve (the matrix factorised by :func:`_lu4`) x = b in place."""
    for c in range(N_STATES):
        p = int(piv[c])
        if p != c:
            b[c], b[p] = b[p], b[c]
    for c in range(N_STATES):
        acc = b[c]
        for k in range(c):
            acc -= m[c, k] * b[k]
        b[c] = acc
    for c in range(N_STATES - 1, -1, -1):
        acc = b[c]
        for k in range(c + 1, N_STATES):
            acc -= m[c, k] * b[k]
        b[c] = acc / m[c, c]


@njit(cache=True)
def _newton_matrix(
    x: np.ndarray, u: float, ct: float, pp: np.ndarray, dtg: float, jac: np.ndarray, piv: np.ndarray
) -> None:
    """I - gamma dt J(x), factorised into ``jac``/``piv`` (every stage of a step shares it)."""
    jacobian(x, u, ct, pp, jac)
    for i in range(N_STATES):
        for j in range(N_STATES):
            jac[i, j] = -dtg * jac[i, j]
        jac[i, i] += 1.0
    _lu4(jac, piv)


@njit(cache=True)
def _stage(
    base: np.ndarray,
    dtg: float,
    u: float,
    ct: float,
    tau: float,
    pp: np.ndarray,
    tol: float,
    y: np.ndarray,
    k: np.ndarray,
    r: np.ndarray,
    jac: np.ndarray,
    piv: np.ndarray,
) -> bool:
    """Solve Y = base + dtg f(Y) from the guess in ``y``; leaves f(Y) in ``k``.

    Simplified Newton: the step's factorised matrix (:func:`_newton_matrix`) for every
    iteration; if that has not converged after ``_REFRESH`` iterations, the matrix is rebuilt
    at every iterate from there (full Newton; the last one serves the step's later stages)."""
    for it in range(_MAX_NEWTON):
        if it >= _REFRESH:  # stalled: full Newton from here on
            _newton_matrix(y, u, ct, pp, dtg, jac, piv)
        rhs(y, u, ct, tau, pp, k)
        for i in range(N_STATES):
            r[i] = base[i] + dtg * k[i] - y[i]
        _lu_solve4(jac, piv, r)
        done = True
        for i in range(N_STATES):
            y[i] += r[i]
            if abs(r[i]) > tol * (abs(y[i]) + _FLOOR[i]):
                done = False
        if done:
            rhs(y, u, ct, tau, pp, k)
            return True
    rhs(y, u, ct, tau, pp, k)
    return False


@njit(cache=True)
def _sdirk_steps(
    x: np.ndarray,
    u: float,
    ct: float,
    tau: float,
    pp: np.ndarray,
    dt: float,
    n: int,
    tol: float,
    work: np.ndarray,
    jac: np.ndarray,
) -> tuple[bool, float, float]:
    """``n`` SDIRK3 steps of ``dt``; returns (Newton converged, min |kc w| seen at stage
    values, the summed local error estimate [rad], see :func:`_step_error`)."""
    dtg = dt * _G
    base, r, y = work[0], work[1], work[2]
    k1, k2, k3 = work[3], work[4], work[5]
    ok = True
    err = 0.0
    stiff = abs(pp[PP_KC] * x[1])
    piv = work[9]
    for _ in range(n):
        for i in range(N_STATES):
            base[i] = x[i]
            y[i] = x[i]
        _newton_matrix(x, u, ct, pp, dtg, jac, piv)
        ok &= _stage(base, dtg, u, ct, tau, pp, tol, y, k1, r, jac, piv)
        stiff = min(stiff, abs(pp[PP_KC] * y[1]))
        for i in range(N_STATES):
            base[i] = x[i] + dt * SDIRK_A[1, 0] * k1[i]
        ok &= _stage(base, dtg, u, ct, tau, pp, tol, y, k2, r, jac, piv)
        stiff = min(stiff, abs(pp[PP_KC] * y[1]))
        for i in range(N_STATES):
            base[i] = x[i] + dt * (SDIRK_A[2, 0] * k1[i] + SDIRK_A[2, 1] * k2[i])
        ok &= _stage(base, dtg, u, ct, tau, pp, tol, y, k3, r, jac, piv)
        if (y[1] > 0.0) != (x[1] > 0.0):
            stiff = 0.0
        stiff = min(stiff, abs(pp[PP_KC] * y[1]))
        err += _step_error(y, pp, dt, work, jac)
        for i in range(N_STATES):
            x[i] = y[i]
    return ok, stiff, err


@njit(cache=True)
def _step_error(
    y: np.ndarray, pp: np.ndarray, dt: float, work: np.ndarray, jac: np.ndarray
) -> float:
    """Local error estimate of the step just taken (stages in ``work[3:6]``, result ``y``) [rad].

    d = dt sum_i (b_i - b^_i) k_i against the embedded second-order solution, filtered as
    (I - gamma dt J)^-1 d with the step's own factorised matrix in ``jac`` (Hairer & Wanner,
    IV.8: without the filter a stiff component's estimate is far too large), then weighted into
    the angle it becomes within the plant's hydraulic time constant tau_h = 1/omega_h:
    max(|d_phi|, tau_h |d_w|, tau_h^2 A/J |d_P1|, tau_h^2 A/J |d_P2|).
    """
    d, wts = work[7], work[8]
    k1, k2, k3 = work[3], work[4], work[5]
    for i in range(N_STATES):
        d[i] = dt * (_E1 * k1[i] + _E2 * k2[i] + _E3 * k3[i])
    hydraulic_weights(y, pp, wts)
    raw = 0.0
    for i in range(N_STATES):
        raw = max(raw, abs(d[i]) * wts[i])
    if raw == 0.0:
        return 0.0
    _lu_solve4(jac, work[9], d)  # the step's own (I - gamma dt J), factorised
    out = 0.0
    for i in range(N_STATES):
        out = max(out, abs(d[i]) * wts[i])
    return out


@njit(cache=True)
def plant_step(
    x: np.ndarray,
    u: float,
    ct: float,
    tau: float,
    pp: np.ndarray,
    h: float,
    substeps: int,
    tol: float,
    err_tol: float,
    max_substeps: int,
    work: np.ndarray,
    jac: np.ndarray,
    method: int,
) -> int:
    """Advance the state ``x`` in place over one period ``h`` [s] with u [V] held.

    ``ct`` [m^3/(s Pa)] and ``tau`` [N m] are the leakage and load in force during the period.
    ``method`` 0 (``rodas3``, the default): :func:`ehs_sim.core.rodas.rodas_period` with
    ``err_tol`` [rad] per step and at most ``max_substeps`` steps tried; returns the steps
    tried (negated if they ran out). ``substeps`` and ``tol`` serve method 1 only.

    ``method`` 1 (``sdirk3``): ``substeps`` SDIRK3 steps cover the period; if the velocity
    comes near zero during it (|kc w| < ``STIFF_ZONE``, where the Coulomb term is stiff and
    SDIRK's stage order of 1 limits accuracy), the period is redone with ``ZONE_SUBSTEPS``
    steps. Error control (``err_tol`` [rad] > 0): while the period's summed local error estimate
    (:func:`_step_error`) exceeds ``err_tol``, the period is redone with as many substeps as the
    estimate asks for (the sum over a period falls as n^-2; x1.2 margin, at least doubled), up
    to ``max_substeps``.
    ``work`` is a (WORK_ROWS, 4) scratch array, ``jac`` a (4, 4) one. Returns the substeps the
    period took, negated if a Newton solve did not converge (the step is still taken).
    """
    if method == 0:
        return rodas_period(x, u, ct, tau, pp, h, err_tol, max_substeps, work)
    saved = work[6]
    for i in range(N_STATES):
        saved[i] = x[i]
    n = substeps
    ok, stiff, err = _sdirk_steps(x, u, ct, tau, pp, h / n, n, tol, work, jac)
    if stiff < STIFF_ZONE:
        for i in range(N_STATES):
            x[i] = saved[i]
        n = max(substeps, ZONE_SUBSTEPS)
        ok, stiff, err = _sdirk_steps(x, u, ct, tau, pp, h / n, n, tol, work, jac)
    while err_tol > 0.0 and err > err_tol and n < max_substeps:
        grow = 1.2 * math.sqrt(err / err_tol)
        n = min(max_substeps, max(2 * n, int(math.ceil(n * grow))))
        for i in range(N_STATES):
            x[i] = saved[i]
        ok, stiff, err = _sdirk_steps(x, u, ct, tau, pp, h / n, n, tol, work, jac)
    return n if ok else -n


class Scenario:
    """The paper's S1/S2/S3 timeline (section 5.1) on the control grid.

    Leakage ``Ct`` from ``leak_start`` and the load torque from ``load_start``; switch times are
    rounded up to the next control tick, so a period never straddles a switch.
    """

    def __init__(
        self, leak_start: float, load_start: float, leak: float, load: float, period: float
    ) -> None:
        self.leak_start, self.load_start = float(leak_start), float(load_start)
        self.leak, self.load, self.period = float(leak), float(load), float(period)
        self.leak_tick = _first_tick(self.leak_start, period)
        self.load_tick = _first_tick(self.load_start, period)

    def at_ticks(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Ct, tau_load) in force during each period in ``k`` (the compiled engine loop applies
        the same rule to ``leak_tick``/``load_tick``)."""
        return np.where(k >= self.leak_tick, self.leak, 0.0), np.where(
            k >= self.load_tick, self.load, 0.0
        )

    def at_tick(self, k: int) -> tuple[float, float]:
        """(Ct, tau_load) in force during period k (the rule of :meth:`at_ticks`, on a scalar)."""
        return (
            self.leak if k >= self.leak_tick else 0.0,
            self.load if k >= self.load_tick else 0.0,
        )

    def windows(self, duration: float, transient: float) -> dict[str, tuple[float, float]]:
        """Evaluation windows S1 [transient, leak), S2 [leak, load), S3 [load, end]."""
        leak = min(self.leak_start, duration)
        load = min(max(self.load_start, leak), duration)
        spans = {"S1": (transient, leak), "S2": (leak, load), "S3": (load, duration)}
        # A window that would open only at the very end of the run holds no sample.
        return {k: (a, b) if a < duration else (math.inf, math.inf) for k, (a, b) in spans.items()}


def _first_tick(t: float, period: float) -> int:
    if not math.isfinite(t):
        return 2**62
    return int(math.ceil(t / period - 1e-9))


class Plant:
    """The EHPS truth as an object: state, scenario, one ``step(u)`` per control period.

    Used by the ROS plant node; the offline engine runs the same :func:`plant_step` kernel from
    its compiled loop.
    """

    def __init__(self, section: Mapping[str, Any]) -> None:
        self.pp = physical_vector(section)
        self.period = float(section["period"])
        self.method = METHODS.index(section["integrator.method"])
        self.substeps = int(section["integrator.substeps"])
        self.tol = float(section["integrator.newton_tol"])
        self.err_tol = float(section["integrator.error_tol"])
        self.max_substeps = int(section["integrator.max_substeps"])
        self.angle_limit = float(section["limits.angle"])
        self.scenario = Scenario(
            section["scenario.leak_start"],
            section["scenario.load_start"],
            self.pp[PP_CT],
            self.pp[PP_TAU],
            self.period,
        )
        self.initial = np.array(
            [
                section["initial.angle"],
                section["initial.velocity"],
                section["initial.p1"],
                section["initial.p2"],
            ],
            dtype=float,
        )
        if self.method == 0 and not self.err_tol > 0.0:
            raise ConfigError(
                "plant.integrator.error_tol must be > 0 with plant.integrator.method = rodas3 "
                "(0 = fixed substeps exists for sdirk3 only)"
            )
        v1, v2 = section["volume_1"], section["volume_2"]
        a = section["area"]
        limit = min(v1, v2) / a
        if self.angle_limit >= limit:
            raise ConfigError(
                f"plant.limits.angle = {self.angle_limit:g} rad must be below "
                f"min(V01, V02)/A = {limit:g} rad, where a chamber volume reaches 0"
            )
        self.x = self.initial.copy()
        self.tick = 0
        self._work = np.zeros((WORK_ROWS, N_STATES))
        self._jac = np.zeros((N_STATES, N_STATES))

    def reset(self) -> None:
        """Back to the initial state at tick 0."""
        self.x[:] = self.initial
        self.tick = 0

    @property
    def time(self) -> float:
        """Simulated time of the current tick [s]."""
        return self.tick * self.period

    def disturbances(self) -> tuple[float, float]:
        """(Ct, tau_load) in force during the current period."""
        return self.scenario.at_tick(self.tick)

    def truth(self) -> np.ndarray:
        """[phi, w, P1, P2, Ct, tau_load] now (the controller's ``TRUTH_NAMES``)."""
        return np.concatenate([self.x, self.disturbances()])

    def x3(self) -> float:
        """Active torque per inertia x3 = A (P1 - P2) / J [rad/s^2]."""
        return float(active_torque(self.x[2], self.x[3], self.pp))

    def step(self, u: float) -> None:
        """Hold ``u`` [V] over one period and advance; raises if the state leaves its range."""
        ct, tau = self.disturbances()
        plant_step(
            self.x,
            float(u),
            ct,
            tau,
            self.pp,
            self.period,
            self.substeps,
            self.tol,
            self.err_tol,
            self.max_substeps,
            self._work,
            self._jac,
            self.method,
        )
        self.tick += 1
        phi, w, p1, p2 = self.x.tolist()
        finite = math.isfinite(phi + w + p1 + p2)  # a NaN or inf in any term propagates
        if not (finite and abs(phi) < self.angle_limit):
            raise FloatingPointError(
                f"plant state left its range at t = {self.time:.4f} s: "
                f"phi = {self.x[0]:.4g} rad (limit {self.angle_limit:g})"
            )
