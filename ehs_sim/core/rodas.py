"""The plant's Rosenbrock integrator: RODAS3 with step-size control inside the control period.

Method: Sandu et al. (1997), "Benchmarking stiff ODE solvers for atmospheric chemistry II:
Rosenbrock solvers", RODAS3: four stages, order 3, stiffly accurate, L-stable, with an embedded
order-2 solution; three right-hand-side evaluations, one Jacobian and one factorisation per step,
no Newton iteration. In the form of Hairer & Wanner (IV.7), with M = I - gamma H Jf(z0):

    M K_i = gamma H f(z0 + sum_j a_ij K_j) + gamma sum_j c_ij K_j,     i = 1..4
    z1 = z0 + 2 K1 + K3 + K4,   local error estimate = K4.

State: the plant's pressures enter the dynamics only through dP = P1 - P2 (spec section 1:
J dw/dt = A dP - ..., and Q = Dp kp u - A w - Ct dP), so the kernel integrates
z = [phi, w, dP, sP = P1 + P2]: (phi, w, dP) is a closed three-state system with an analytic
3x3 Jacobian, and sP is driven by it without feeding back (block lower triangular), so the
linear solve is a 2x2 elimination plus two substitutions.

Error control, two conditions on every step, no memory between periods (a period's result
depends only on its start state and inputs, so the node and the offline engine agree bit for
bit however they split a run):

1. the estimate K4, weighted into the angle it becomes within the hydraulic time constant
   (:func:`hydraulic_weights`), max over the states, is at most ``tol`` [rad];
2. the friction knee: a step that starts or ends with |kc w| < ``KNEE`` or crosses w = 0 moves
   kc w by at most ``KAPPA`` and is at most ``KNEE_STEP`` long. Inside the knee tanh(kc w)
   bends within the step (time constant J/(b2 kc) = 2 us at w = 0) and the linearly implicit
   stages, linearised at the step's start, miss it, and so can K4: on a breakaway from
   sticking, measured, a 2.2 us step had a velocity error of 4e-6 rad/s with K4 2000 times
   smaller. The condition is what locates the switch: reversals and breakaways are crossed in
   steps of |kc dw| <= KAPPA. The step cap is for sticking phases (w on the slow manifold):
   there the stiff component's error is what K4 filters out, and a law that feeds back
   tanh(kc w) of the true state (C0) amplifies it; with longer steps C0's S1 maxima in
   ``ehs reproduce`` moved by up to 19 % against a Radau closed loop, with 3 us they agree
   with it to 1e-4 (docs/integrator.md).

Each period starts with one step over the whole period; a rejected step is retried shorter by
the factor both conditions ask for (order 3 for the estimate, linear for the knee), and an
accepted one proposes the next size the same way, up to ``max_steps`` tries.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_control.core.jit import njit
from ehs_control.core.model import (
    PP_A,
    PP_B1,
    PP_B2,
    PP_BETA,
    PP_DP,
    PP_G,
    PP_J,
    PP_KC,
    PP_KP,
    PP_L,
    PP_M,
    PP_V01,
    PP_V02,
)

__all__ = ["RODAS_ROWS", "hydraulic_weights", "rodas_period"]

GAMMA = 0.5
SAFETY = 0.9
FAC_MIN, FAC_MAX = 0.2, 6.0  # step factor bounds after an accepted step
FAC_REJECT = 1.0e-3  # smallest step factor after a rejection (a knee crossing can ask for it)
KNEE = 4.0  # |kc w| below which tanh(kc w) bends (sech^2 > 1.3e-3)
KAPPA = 0.1  # most |kc dw| per step inside the knee
KNEE_STEP = 3.0e-6  # longest step [s] that starts in or touches the knee
RODAS_ROWS = 9  # rows of the (RODAS_ROWS, 4) workspace


@njit(cache=True)
def reduced_rhs(
    z: np.ndarray, u: float, ct: float, tau: float, pp: np.ndarray, out: np.ndarray
) -> None:
    """dz/dt for z = [phi, w, dP, sP] (spec section 1 in the pressure difference and sum)."""
    phi, w, dp = z[0], z[1], z[2]
    a = pp[PP_A]
    inv1 = 1.0 / (pp[PP_V01] + a * phi)
    inv2 = 1.0 / (pp[PP_V02] - a * phi)
    q = pp[PP_DP] * pp[PP_KP] * u - a * w - ct * dp
    fr = pp[PP_B1] * w + pp[PP_B2] * math.tanh(pp[PP_KC] * w)
    ext = tau + 0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * math.sin(phi)
    out[0] = w
    out[1] = (a * dp - fr - ext) / pp[PP_J]
    bq = pp[PP_BETA] * q
    out[2] = bq * (inv1 + inv2)
    out[3] = bq * (inv1 - inv2)


@njit(cache=True)
def factorise(
    z: np.ndarray, u: float, ct: float, pp: np.ndarray, g: float
) -> tuple[float, float, float, float, float, float, float, float, float, float, float]:
    """M = I - g Jf(z) in the eliminated form :func:`solve` uses (11 numbers).

    Jf is the analytic Jacobian of :func:`reduced_rhs` (rows phi, w, dP, sP; the sP column is 0).
    """
    phi, w, dp = z[0], z[1], z[2]
    a, beta, j = pp[PP_A], pp[PP_BETA], pp[PP_J]
    inv1 = 1.0 / (pp[PP_V01] + a * phi)
    inv2 = 1.0 / (pp[PP_V02] - a * phi)
    q = pp[PP_DP] * pp[PP_KP] * u - a * w - ct * dp
    th = math.tanh(pp[PP_KC] * w)
    j10 = -0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * math.cos(phi) / j
    j11 = -(pp[PP_B1] + pp[PP_B2] * pp[PP_KC] * (1.0 - th * th)) / j
    j12 = a / j
    vf, vd = inv1 + inv2, inv1 - inv2
    j20 = beta * q * a * (inv2 * inv2 - inv1 * inv1)
    j21 = -beta * vf * a
    j22 = -beta * vf * ct
    j30 = -beta * q * a * (inv1 * inv1 + inv2 * inv2)
    j31 = -beta * vd * a
    j32 = -beta * vd * ct
    # k0 = b0 + g k1 (row phi) substituted into rows w and dP: a 2x2 system in (k1, k2)
    a11 = 1.0 - g * j11 - g * g * j10
    a12 = -g * j12
    a21 = -g * j21 - g * g * j20
    a22 = 1.0 - g * j22
    inv_det = 1.0 / (a11 * a22 - a12 * a21)
    return (g, g * j10, g * j20, a11, a12, a21, a22, inv_det, g * j30, g * j31, g * j32)


@njit(cache=True)
def solve(fac: tuple, b: np.ndarray) -> None:
    """Solve M k = b in place with the factors of :func:`factorise`."""
    g = fac[0]
    r1 = b[1] + fac[1] * b[0]
    r2 = b[2] + fac[2] * b[0]
    k1 = (fac[6] * r1 - fac[4] * r2) * fac[7]
    k2 = (fac[3] * r2 - fac[5] * r1) * fac[7]
    k0 = b[0] + g * k1
    b[3] = b[3] + fac[8] * k0 + fac[9] * k1 + fac[10] * k2
    b[0], b[1], b[2] = k0, k1, k2


@njit(cache=True)
def rodas3_step(
    z: np.ndarray,
    hs: float,
    u: float,
    ct: float,
    tau: float,
    pp: np.ndarray,
    f0: np.ndarray,
    work: np.ndarray,
) -> None:
    """One RODAS3 step of ``hs`` [s] from ``z`` (whose derivative is ``f0``): the new state
    into ``work[4]``, the error estimate K4 into ``work[3]``."""
    k1, k2, k3, k4, y, f = work[0], work[1], work[2], work[3], work[4], work[5]
    gh = GAMMA * hs
    fac = factorise(z, u, ct, pp, gh)
    for i in range(4):
        k1[i] = gh * f0[i]
    solve(fac, k1)
    for i in range(4):  # stage 2 evaluates f at z itself (a21 = 0)
        k2[i] = gh * f0[i] + GAMMA * 4.0 * k1[i]
    solve(fac, k2)
    for i in range(4):
        y[i] = z[i] + 2.0 * k1[i]
    reduced_rhs(y, u, ct, tau, pp, f)
    for i in range(4):
        k3[i] = gh * f[i] + GAMMA * (k1[i] - k2[i])
    solve(fac, k3)
    for i in range(4):
        y[i] = z[i] + 2.0 * k1[i] + k3[i]
    reduced_rhs(y, u, ct, tau, pp, f)
    for i in range(4):
        k4[i] = gh * f[i] + GAMMA * (k1[i] - k2[i] - (8.0 / 3.0) * k3[i])
    solve(fac, k4)
    for i in range(4):
        y[i] += k4[i]


@njit(cache=True)
def hydraulic_weights(x: np.ndarray, pp: np.ndarray, out: np.ndarray) -> None:
    """Weights that turn a state error into the angle error it causes within tau_h [rad per unit]:
    [1, tau_h, tau_h^2 A/J, tau_h^2 A/J], tau_h = 1/omega_h, omega_h^2 = beta A^2 (1/V1 + 1/V2)/J
    (the actuator's hydraulic natural frequency at the current angle ``x[0]``)."""
    a = pp[PP_A]
    v1 = pp[PP_V01] + a * x[0]
    v2 = pp[PP_V02] - a * x[0]
    tau2 = pp[PP_J] / (pp[PP_BETA] * a * a * (1.0 / v1 + 1.0 / v2))
    out[0] = 1.0
    out[1] = math.sqrt(tau2)
    out[2] = tau2 * a / pp[PP_J]
    out[3] = out[2]


@njit(cache=True)
def _knee_ratio(w0: float, w1: float, kc: float, hs: float) -> float:
    """For a step of ``hs`` [s] from w0 to w1 that touches the friction knee (starts or ends
    with |kc w| < ``KNEE``, or crosses w = 0): max(|kc (w1 - w0)| / KAPPA, hs / KNEE_STEP),
    which must be <= 1; 0 for a step that does not."""
    a0, a1 = kc * w0, kc * w1
    if (a0 > 0.0) != (a1 > 0.0) or min(abs(a0), abs(a1)) < KNEE:
        return max(abs(a1 - a0) / KAPPA, hs / KNEE_STEP)
    return 0.0


@njit(cache=True)
def rodas_period(
    x: np.ndarray,
    u: float,
    ct: float,
    tau: float,
    pp: np.ndarray,
    h: float,
    tol: float,
    max_steps: int,
    work: np.ndarray,
) -> int:
    """Advance x = [phi, w, P1, P2] in place over one period ``h`` [s] with u [V] held.

    Steps of RODAS3 under error control (module docstring): ``tol`` [rad] per step on the
    weighted estimate, and within the friction knee |kc dw| <= ``KAPPA`` and at most
    ``KNEE_STEP`` per step.
    Returns the steps tried (accepted and rejected), negated if ``max_steps`` ran out (the last
    step is then accepted whatever its estimate). ``work`` is a (RODAS_ROWS, 4) scratch array.
    """
    z, f0, wts = work[6], work[7], work[8]
    z[0], z[1] = x[0], x[1]
    z[2] = x[2] - x[3]
    z[3] = x[2] + x[3]
    kc = pp[PP_KC]
    t = 0.0
    hs = h
    tries = 0
    ok = True
    reduced_rhs(z, u, ct, tau, pp, f0)
    hydraulic_weights(z, pp, wts)
    while t < h:
        last = hs >= (h - t) * (1.0 - 1e-9)
        if last:
            hs = h - t
        rodas3_step(z, hs, u, ct, tau, pp, f0, work)
        tries += 1
        err = 0.0
        for i in range(4):
            err = max(err, abs(work[3, i]) * wts[i])
        err /= tol
        knee = _knee_ratio(z[1], work[4, 1], kc, hs)
        # the estimate's step factor (order 3) and the knee's (dw is linear in the step)
        fac = FAC_MAX if err == 0.0 else SAFETY * err ** (-1.0 / 3.0)
        if knee > 0.0:
            fac = min(fac, SAFETY / knee)
        if (err <= 1.0 and knee <= 1.0) or tries >= max_steps:
            ok &= err <= 1.0 and knee <= 1.0
            for i in range(4):
                z[i] = work[4, i]
            t = h if last else t + hs
            reduced_rhs(z, u, ct, tau, pp, f0)
            hydraulic_weights(z, pp, wts)
            hs *= min(FAC_MAX, max(FAC_MIN, fac))
        else:
            hs *= max(FAC_REJECT, min(fac, SAFETY))
    x[0], x[1] = z[0], z[1]
    x[2] = 0.5 * (z[3] + z[2])
    x[3] = 0.5 * (z[3] - z[2])
    return tries if ok else -tries
