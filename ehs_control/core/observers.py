"""Discrete-time observers (spec section 2), one forward-Euler step of period ``h`` each.

Each kernel takes the current estimates and returns the next ones as a tuple; the caller owns the
state. Forward Euler maps the continuous poles -alpha to z = 1 - alpha h, so every observer here is
stable for alpha h < 2 (alpha = 800, h = 1e-4 gives z = 0.92). :func:`eso1_zoh_step` is the exact
zero-order-hold discretisation of ESO-1 instead (poles z = exp(-alpha h)).
"""

from __future__ import annotations

import numpy as np

from ehs_control.core.jit import njit

__all__ = ["disturbance_observer_step", "eso1_step", "eso1_zoh_step", "eso2_step"]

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
    """Auxiliary state of the disturbance observer of C4 (paper eq. 31).

    xe1h = v + omega s;  dv = -omega v - omega (omega s + x3h + f2h - ydd + lambda eps2).
    Along the observer model this makes d xe1h/dt = omega (xe1 - xe1h) + omega (f2 - f2h).
    """
    return v + h * (-omega * v - omega * (omega * s + x3h + f2h - ydd + lam * eps2))
