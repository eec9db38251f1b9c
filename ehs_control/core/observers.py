"""Discrete-time observers (spec section 2), one forward-Euler step of period ``h`` each.

Each kernel takes the current estimates and returns the next ones as a tuple; the caller owns the
state. Forward Euler maps the continuous poles -alpha to z = 1 - alpha h, so every observer here is
stable for alpha h < 2 (alpha = 800, h = 1e-4 gives z = 0.92).
"""

from __future__ import annotations

from ehs_control.core.jit import njit

__all__ = ["disturbance_observer_step", "eso1_step", "eso2_step"]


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
