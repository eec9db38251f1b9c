"""EHPS physical model (spec section 1, paper eqs. 1-5), as JIT-compiled scalar kernels.

The controller needs the nominal model (``g3`` for C2-C4, everything for the C0 benchmark) and the
simulator needs the same equations as its truth, so the model lives here and ``ehs_sim`` imports
it; ``ehs_control`` never imports ``ehs_sim``.

States ``x = [phi, w, P1, P2]`` in rad, rad/s, Pa, Pa (gauge). Parameters travel as a float64
vector laid out by the ``PP_*`` indices so that compiled loops can take them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ehs_control.core.jit import njit

__all__ = [
    "PHYSICAL_KEYS",
    "d2",
    "f2",
    "f3",
    "g3",
    "jacobian",
    "physical_vector",
    "rhs",
]

# Order of the physical-parameter vector (keys are the schema names without prefix).
PHYSICAL_KEYS = (
    "beta",
    "pump_displacement",
    "pump_gain",
    "volume_1",
    "volume_2",
    "area",
    "leak_coefficient",
    "inertia",
    "viscous_friction",
    "coulomb_friction",
    "coulomb_sharpness",
    "link_mass",
    "link_length",
    "gravity",
    "load_torque",
)
(
    PP_BETA,
    PP_DP,
    PP_KP,
    PP_V01,
    PP_V02,
    PP_A,
    PP_CT,
    PP_J,
    PP_B1,
    PP_B2,
    PP_KC,
    PP_M,
    PP_L,
    PP_G,
    PP_TAU,
) = range(len(PHYSICAL_KEYS))


def physical_vector(section: Mapping[str, Any], prefix: str = "") -> np.ndarray:
    """Pack ``section[prefix + key]`` for every physical key into the ``PP_*`` vector."""
    return np.array([float(section[prefix + k]) for k in PHYSICAL_KEYS], dtype=np.float64)


@njit(cache=True)
def friction_torque(w: float, pp: np.ndarray) -> float:
    """tau_fr = b1 w + b2 tanh(kc w) [N m] (spec section 1)."""
    return pp[PP_B1] * w + pp[PP_B2] * np.tanh(pp[PP_KC] * w)


@njit(cache=True)
def f2(w: float, pp: np.ndarray) -> float:
    """f2 = -tau_fr / J [rad/s^2] (paper eq. 5)."""
    return -friction_torque(w, pp) / pp[PP_J]


@njit(cache=True)
def df2_dw(w: float, pp: np.ndarray) -> float:
    """d f2 / d w = -(b1 + b2 kc sech^2(kc w)) / J [1/s]; reaches -5e5 at w = 0 (stiff)."""
    th = np.tanh(pp[PP_KC] * w)
    return -(pp[PP_B1] + pp[PP_B2] * pp[PP_KC] * (1.0 - th * th)) / pp[PP_J]


@njit(cache=True)
def external_torque(phi: float, tau_load: float, pp: np.ndarray) -> float:
    """tau_ext = tau_load + 0.5 M g L sin(phi) [N m]."""
    return tau_load + 0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * np.sin(phi)


@njit(cache=True)
def d2(phi: float, tau_load: float, pp: np.ndarray) -> float:
    """Mismatched disturbance d2 = -tau_ext / J [rad/s^2]."""
    return -external_torque(phi, tau_load, pp) / pp[PP_J]


@njit(cache=True)
def active_torque(p1: float, p2: float, pp: np.ndarray) -> float:
    """x3 = A (P1 - P2) / J [rad/s^2] (paper eq. 5); also works on arrays."""
    return pp[PP_A] * (p1 - p2) / pp[PP_J]


@njit(cache=True)
def volume_factor(phi: float, pp: np.ndarray) -> float:
    """1/V1 + 1/V2 with V1 = V01 + A phi, V2 = V02 - A phi [1/m^3]."""
    a = pp[PP_A]
    return 1.0 / (pp[PP_V01] + a * phi) + 1.0 / (pp[PP_V02] - a * phi)


@njit(cache=True)
def g3(phi: float, pp: np.ndarray) -> float:
    """Input gain g3 = (1/V1 + 1/V2) beta A Dp kp / J [rad/s^3/V] (about 1836 at phi = 0)."""
    return volume_factor(phi, pp) * pp[PP_BETA] * pp[PP_A] * pp[PP_DP] * pp[PP_KP] / pp[PP_J]


@njit(cache=True)
def f3(phi: float, w: float, p1: float, p2: float, ct: float, pp: np.ndarray) -> float:
    """f3 = -(1/V1 + 1/V2) beta A (A w + Ct (P1 - P2)) / J [rad/s^3] (paper eq. 5)."""
    a = pp[PP_A]
    return -volume_factor(phi, pp) * pp[PP_BETA] * a * (a * w + ct * (p1 - p2)) / pp[PP_J]


@njit(cache=True)
def rhs(
    x: np.ndarray, u: float, ct: float, tau_load: float, pp: np.ndarray, out: np.ndarray
) -> None:
    """Physical state derivative dx/dt into ``out`` (spec section 1, paper eqs. 1-3).

    ``ct`` is the leakage coefficient in force [m^3/(s Pa)], ``tau_load`` the load torque [N m].
    """
    phi, w, p1, p2 = x[0], x[1], x[2], x[3]
    a = pp[PP_A]
    q = pp[PP_DP] * pp[PP_KP] * u - a * w - ct * (p1 - p2)
    out[0] = w
    out[1] = (a * (p1 - p2) - friction_torque(w, pp) - external_torque(phi, tau_load, pp)) / pp[
        PP_J
    ]
    out[2] = pp[PP_BETA] / (pp[PP_V01] + a * phi) * q
    out[3] = -pp[PP_BETA] / (pp[PP_V02] - a * phi) * q


@njit(cache=True)
def jacobian(x: np.ndarray, u: float, ct: float, pp: np.ndarray, out: np.ndarray) -> None:
    """Analytic Jacobian d(rhs)/dx into the 4x4 ``out``."""
    phi, w, p1, p2 = x[0], x[1], x[2], x[3]
    a = pp[PP_A]
    beta = pp[PP_BETA]
    j = pp[PP_J]
    v1 = pp[PP_V01] + a * phi
    v2 = pp[PP_V02] - a * phi
    q = pp[PP_DP] * pp[PP_KP] * u - a * w - ct * (p1 - p2)
    out[:, :] = 0.0
    out[0, 1] = 1.0
    out[1, 0] = -0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * np.cos(phi) / j
    out[1, 1] = df2_dw(w, pp)
    out[1, 2] = a / j
    out[1, 3] = -a / j
    out[2, 0] = -beta * a * q / (v1 * v1)
    out[2, 1] = -beta * a / v1
    out[2, 2] = -beta * ct / v1
    out[2, 3] = beta * ct / v1
    out[3, 0] = -beta * a * q / (v2 * v2)
    out[3, 1] = beta * a / v2
    out[3, 2] = beta * ct / v2
    out[3, 3] = -beta * ct / v2
