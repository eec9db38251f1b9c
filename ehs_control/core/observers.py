"""Discrete-time observers (spec section 2).

Two discretisations of the linear ESOs, chosen by ``controller.discretisation``:

- ``euler``: one forward-Euler step of the continuous observer per period (the paper's form).
  Its poles are z = 1 - alpha h, but the law reads the estimate predicted from the previous
  sample, one period old, and the chain of integrators is integrated to first order only; at
  alpha h ~ 0.3 and above (alpha = 800 below 3 kHz) the closed loop diverges.
  :func:`eso1_zoh_step` is the exact zero-order-hold discretisation of the same predictor.
- ``exact``: the *current estimator* of a discrete observer designed in z (Franklin, Powell
  and Workman, Digital Control, section 8.2; for ESOs, Miklosovic, Radke and Gao, "Discrete
  implementation and generalization of the extended state observer", ACC 2006). The model is
  the ESO's chain of integrators under a zero-order hold, x[k+1] = Phi x[k] + Gamma u[k]
  (exact for the model), the period's sample corrects the prediction before the law reads it,
  x_hat[k] = x_bar[k] + Lc (y[k] - x_bar1[k]), and Lc places every pole of the estimation error
  e[k+1] = (I - Lc C) Phi e[k] at z = exp(-alpha h), the exact image of the continuous
  (s + alpha)^n. It is correct at any period: at h -> 0 its gains tend to the continuous ones
  times h; at 1 kHz it keeps alpha = 800 (z = 0.45).

Each kernel takes the current estimates and returns the next ones as a tuple; the caller owns the
state.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_control.core.jit import njit

__all__ = [
    "chain_current_gains",
    "disturbance_observer_step",
    "eso1_correct",
    "eso1_predict",
    "eso1_step",
    "eso1_zoh_step",
    "eso2_correct",
    "eso2_predict",
    "eso2_step",
]

_PHI1_TERMS = 12  # Taylor terms of phi1 after scaling to norm <= 0.5 (error < 0.5^12 / 13!)


@njit(cache=True)
def eso1_step(
    x1h: float,
    x2h: float,
    x3h: float,
    xe2h: float,
    y: float,
    u: float,
    g3y: float,
    f2h: float,
    f2h_slope: float,
    alpha: float,
    h: float,
) -> tuple[float, float, float, float]:
    """ESO-1 (paper eq. 8), characteristic polynomial (s + alpha)^4.

    ``e = y - x1h``;  dx1h = x2h + 4 alpha e,  dx2h = x3h + f2h + 6 alpha^2 e,
    dx3h = g3(y) u + xe2h + 4 alpha^3 e,  dxe2h = alpha^4 e.

    ``f2h`` is the law's friction estimate (0 when the law has none). ``f2h_slope`` = d f2h/d x2h
    makes the x2h row linearly implicit: the step becomes h dx2h / (1 - h min(slope, 0)), which
    keeps the row stable when the learned friction is steep (spec section 6, first trap). Pass
    0 for plain forward Euler.
    """
    e = y - x1h
    a2 = alpha * alpha
    nx1 = x1h + h * (x2h + 4.0 * alpha * e)
    slope = f2h_slope if f2h_slope < 0.0 else 0.0
    nx2 = x2h + h * (x3h + f2h + 6.0 * a2 * e) / (1.0 - h * slope)
    nx3 = x3h + h * (g3y * u + xe2h + 4.0 * a2 * alpha * e)
    nxe2 = xe2h + h * (a2 * a2 * e)
    return nx1, nx2, nx3, nxe2


@njit(cache=True)
def _phi1(z: np.ndarray) -> np.ndarray:
    """phi1(Z) = (exp(Z) - I) / Z = sum_n Z^n / (n + 1)! of a 4x4 matrix (scaling and squaring).

    Z is scaled by 2^-q to infinity-norm <= 0.5, phi1 is summed by Taylor there and doubled back
    q times with phi1(2Z) = phi1(Z) (I + exp(Z)) / 2, exp(Z) = I + Z phi1(Z).
    """
    n = z.shape[0]
    norm = 0.0
    for i in range(n):
        row = 0.0
        for j in range(n):
            row += abs(z[i, j])
        norm = max(norm, row)
    q = 0
    while norm > 0.5:
        norm *= 0.5
        q += 1
    zs = z / (2.0**q)
    eye = np.eye(n)
    p = eye.copy()  # Horner: phi1 = I + Z/2! + Z^2/3! + ... = I + Z/2 (I + Z/3 (I + ...))
    for k in range(_PHI1_TERMS, 0, -1):
        p = eye + (zs @ p) / (k + 1.0)
    for _ in range(q):
        e = eye + zs @ p
        p = 0.5 * (p @ (eye + e))
        zs = 2.0 * zs
    return p


@njit(cache=True)
def eso1_zoh_step(
    x1h: float,
    x2h: float,
    x3h: float,
    xe2h: float,
    y: float,
    u: float,
    g3y: float,
    f2h: float,
    f2h_slope: float,
    alpha: float,
    h: float,
) -> tuple[float, float, float, float]:
    """ESO-1 (paper eq. 8) discretised exactly under a zero-order hold of y, u and f2h.

    Over one period the observer is dx = M x + b with y, g3(y) u held and the network linearised
    about the current x2h, f2h(x2h') ~ f2h + sigma (x2h' - x2h), sigma = min(f2h_slope, 0) [1/s]:

        M = [[-4a, 1, 0, 0], [-6a^2, sigma, 1, 0], [-4a^3, 0, 0, 1], [-a^4, 0, 0, 0]],

    and the exact solution is x' = x + h phi1(h M) r, r = M x + b the forward-Euler derivative of
    :func:`eso1_step`. With sigma = 0 the poles are exp(-alpha h) (the continuous (s + alpha)^4
    exactly); a steep learned friction (sigma -> -inf) is damped instead of amplified, which is the
    implicit treatment of the RBF term. phi1 is evaluated in the scaled states x_i / alpha^(i-1),
    where every entry of h M except sigma h is O(alpha h).
    """
    e = y - x1h
    a2 = alpha * alpha
    sig = f2h_slope if f2h_slope < 0.0 else 0.0
    r = np.array(
        [
            x2h + 4.0 * alpha * e,
            x3h + f2h + 6.0 * a2 * e,
            g3y * u + xe2h + 4.0 * a2 * alpha * e,
            a2 * a2 * e,
        ]
    )
    ah = alpha * h
    zs = np.zeros((4, 4))  # D^-1 (h M) D, D = diag(1, alpha, alpha^2, alpha^3)
    zs[0, 0] = -4.0 * ah
    zs[0, 1] = ah
    zs[1, 0] = -6.0 * ah
    zs[1, 1] = sig * h
    zs[1, 2] = ah
    zs[2, 0] = -4.0 * ah
    zs[2, 3] = ah
    zs[3, 0] = -ah
    p = _phi1(zs)
    d = np.array([1.0, alpha, a2, a2 * alpha])
    dx = np.zeros(4)
    for i in range(4):
        acc = 0.0
        for j in range(4):
            acc += p[i, j] * r[j] / d[j]
        dx[i] = h * d[i] * acc
    return x1h + dx[0], x2h + dx[1], x3h + dx[2], xe2h + dx[3]


@njit(cache=True)
def eso2_step(
    z1: float, z2: float, z3: float, y: float, x3h: float, omega: float, h: float
) -> tuple[float, float, float]:
    """ESO-2 of the dual-ESO law C3 (spec section 2), poles (s + omega)^3.

    ``ez = y - z1``;  dz1 = z2 + 3 omega ez,  dz2 = x3h + z3 + 3 omega^2 ez,  dz3 = omega^3 ez.
    ``z3`` estimates the lumped mechanical disturbance d2 + f2 [rad/s^2].
    """
    ez = y - z1
    return (
        z1 + h * (z2 + 3.0 * omega * ez),
        z2 + h * (x3h + z3 + 3.0 * omega * omega * ez),
        z3 + h * (omega * omega * omega * ez),
    )


@njit(cache=True)
def disturbance_observer_step(
    v: float,
    s: float,
    x3h: float,
    f2h: float,
    ydd: float,
    eps2: float,
    lam: float,
    omega: float,
    h: float,
) -> float:
    """Auxiliary state of the disturbance observer of C4 (paper eq. 31), one forward-Euler step.

    xe1h = v + omega s;  dv = -omega v - omega (omega s + x3h + f2h - ydd + lambda eps2).
    Along the observer model this makes d xe1h/dt = omega (xe1 - xe1h) + omega (f2 - f2h).

    The same step is the exact discrete DO (``controller.discretisation = exact``) when omega is
    the matched gain omega_d = (1 - exp(-omega h)) / h and x3h is its period average under
    ESO-1's prediction: then xe1h[k+1] = exp(-omega h) xe1h[k] + (1 - exp(-omega h)) r[k], r[k]
    = (s[k+1] - s[k]) / h - (x3h_avg + f2h - ydd + lambda eps2), the discrete residual of the
    sliding variable (with the feed-through omega s of the continuous form, x3h would leak into
    xe1h as (omega h)^2 / 2 x3h per period: kilovolt period-2 chatter at 0.5 kHz).
    """
    drive = omega * s + x3h + f2h - ydd + lam * eps2
    return v + h * (-omega * v - omega * drive)


def chain_current_gains(n: int, bandwidth: float, h: float) -> np.ndarray:
    """Current-estimator gains Lc of an ``n``-integrator chain observed through its first state,
    every error pole at z = exp(-bandwidth h) (module docstring).

    Ackermann's formula for the pair (Phi, C Phi): Lc = p(Phi) [C Phi; ...; C Phi^n]^-1 e_n,
    p(z) = (z - exp(-bandwidth h))^n, evaluated in the scaled states xi_i = h^i x_i, where
    Phi_ij = 1 / (j - i)! does not depend on h; then Lc_i = Lc(xi)_i / h^i [1/s^i].
    """
    if n < 1 or not (bandwidth > 0.0 and h > 0.0):
        raise ValueError(f"need n >= 1, bandwidth > 0 and h > 0 (got {n}, {bandwidth}, {h})")
    phi = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            phi[i, j] = 1.0 / math.factorial(j - i)
    pole = math.exp(-bandwidth * h)
    p_phi = np.linalg.matrix_power(phi - pole * np.eye(n), n)
    obs = np.array([np.linalg.matrix_power(phi, k + 1)[0] for k in range(n)])
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    lc = p_phi @ np.linalg.solve(obs, e_n)
    return lc / h ** np.arange(n)


@njit(cache=True)
def eso1_correct(
    x1h: float,
    x2h: float,
    x3h: float,
    xe2h: float,
    y: float,
    l0: float,
    l1: float,
    l2: float,
    l3: float,
) -> tuple[float, float, float, float]:
    """ESO-1, current form: the prediction corrected by this period's sample,
    x_hat = x_bar + Lc (y - x1_bar), Lc from :func:`chain_current_gains` (n = 4, alpha)."""
    e = y - x1h
    return x1h + l0 * e, x2h + l1 * e, x3h + l2 * e, xe2h + l3 * e


@njit(cache=True)
def eso1_predict(
    x1h: float, x2h: float, x3h: float, xe2h: float, u: float, g3y: float, f2h: float, h: float
) -> tuple[float, float, float, float]:
    """ESO-1, current form: the model's exact step over one period, u and f2h held (ZOH).

    dx1 = x2, dx2 = x3 + f2h, dx3 = g3(y) u + xe2, dxe2 = 0 integrated over h:
    x1 += h x2 + h^2/2 (x3 + f2h) + h^3/6 b,  x2 += h (x3 + f2h) + h^2/2 b,  x3 += h b,
    b = g3(y) u + xe2.
    """
    b = g3y * u + xe2h
    a2 = x3h + f2h
    return (
        x1h + h * x2h + 0.5 * h * h * a2 + h * h * h / 6.0 * b,
        x2h + h * a2 + 0.5 * h * h * b,
        x3h + h * b,
        xe2h,
    )


@njit(cache=True)
def eso2_correct(
    z1: float, z2: float, z3: float, y: float, l0: float, l1: float, l2: float
) -> tuple[float, float, float]:
    """ESO-2 of C3, current form: z_hat = z_bar + Lc (y - z1_bar), Lc for n = 3, omega."""
    e = y - z1
    return z1 + l0 * e, z2 + l1 * e, z3 + l2 * e


@njit(cache=True)
def eso2_predict(
    z1: float, z2: float, z3: float, x3h: float, dx3h: float, h: float
) -> tuple[float, float, float]:
    """ESO-2 of C3, current form: dz1 = z2, dz2 = x3h(t) + z3, dz3 = 0 over one period, with
    x3h(t) = x3h + dx3h t the ramp ESO-1's exact prediction gives it (dx3h = g3(y) u + xe2h):
    z1 += h z2 + h^2/2 (x3h + z3) + h^3/6 dx3h,  z2 += h (x3h + z3) + h^2/2 dx3h."""
    a = x3h + z3
    return (
        z1 + h * z2 + 0.5 * h * h * a + h * h * h / 6.0 * dx3h,
        z2 + h * a + 0.5 * h * h * dx3h,
        z3,
    )
