"""The plant's ODE written out again for an independent solver (scipy's Radau), as the
reference the compiled integrators (:mod:`ehs_sim.core.plant`, :mod:`ehs_sim.core.rodas`) are
measured against: spec section 1 (paper eqs. 1-3) in numpy, sharing no code with the kernels.

State x = [phi (rad), w (rad/s), P1 (Pa), P2 (Pa)]; arguments (u [V], Ct [m^3/(s Pa)],
tau_load [N m]) held over each call's interval (zero-order hold).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = ["plant_ode"]

Rhs = Callable[..., list]


def plant_ode(p: Mapping[str, Any]) -> tuple[Rhs, Rhs]:
    """(f, jac) of the plant with the ``plant`` section ``p``, each ``(t, x, u, ct, tau)``:

    phi' = w,  J w' = A (P1 - P2) - b1 w - b2 tanh(kc w) - tau - (m g L / 2) sin(phi),
    P1' = beta / (V01 + A phi) q,  P2' = -beta / (V02 - A phi) q,  q = Dp kp u - A w - Ct (P1 - P2).
    """
    beta, dp, kp, a, j = p["beta"], p["pump_displacement"], p["pump_gain"], p["area"], p["inertia"]
    v01, v02 = p["volume_1"], p["volume_2"]
    b1, b2, kc = p["viscous_friction"], p["coulomb_friction"], p["coulomb_sharpness"]
    mgl = 0.5 * p["link_mass"] * p["gravity"] * p["link_length"]

    def f(_t: float, x: np.ndarray, u: float, ct: float, tl: float) -> list:
        phi, w, p1, p2 = x
        q = dp * kp * u - a * w - ct * (p1 - p2)
        return [
            w,
            (a * (p1 - p2) - b1 * w - b2 * np.tanh(kc * w) - tl - mgl * np.sin(phi)) / j,
            beta / (v01 + a * phi) * q,
            -beta / (v02 - a * phi) * q,
        ]

    def jac(_t: float, x: np.ndarray, u: float, ct: float, tl: float) -> list:
        del tl
        phi, w, p1, p2 = x
        v1, v2 = v01 + a * phi, v02 - a * phi
        q = dp * kp * u - a * w - ct * (p1 - p2)
        sech2 = 1.0 - np.tanh(kc * w) ** 2
        return [
            [0.0, 1.0, 0.0, 0.0],
            [-mgl * np.cos(phi) / j, -(b1 + b2 * kc * sech2) / j, a / j, -a / j],
            [-beta * a * q / v1**2, -beta * a / v1, -beta * ct / v1, beta * ct / v1],
            [-beta * a * q / v2**2, beta * a / v2, beta * ct / v2, -beta * ct / v2],
        ]

    return f, jac
