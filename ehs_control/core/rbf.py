"""Radial-basis-function network for the friction estimate of C4 (spec section 3, paper eq. 25).

Input ``xb = [x2h, tanh(x2h), tanh(10 x2h), tanh(100 x2h), tanh(1000 x2h)]`` (the LuGre-inspired
features), 21 Gaussian nodes with centres ``c_j = [S j/10, j/10, j/10, j/10, j/10]``,
j = -10..10, S the velocity spread (the reference's peak speed), width sigma:

    phi_j = exp(-||xb - c_j||^2 / sigma^2),   f2h = xi^T phi(xb).

Two conditioning options (``controller.rbf.normalised_input``, ``rbf.tanh_gain_scale``; the
paper's form by default): feature 0 may be ``x2h / S`` against centres ``j/10`` (``input_scale``
= 1/S, centres from ``rbf_centres(1)``), and the tanh gains may be scaled, ``tanh(k g x2h)``.
"""

from __future__ import annotations

import numpy as np

from ehs_control.core.jit import njit

__all__ = ["N_NODES", "N_FEATURES", "FEATURE_GAINS", "rbf_centres", "rbf_eval", "rbf_features"]

N_NODES = 21
FEATURE_GAINS = np.array([1.0, 10.0, 100.0, 1000.0])  # tanh gains of features 1..4
N_FEATURES = 1 + FEATURE_GAINS.size


def rbf_centres(speed_scale: float) -> np.ndarray:
    """The (21, 5) centre matrix for a velocity spread ``speed_scale`` [rad/s]."""
    j = np.arange(-10, 11) / 10.0
    centres = np.repeat(j[:, None], N_FEATURES, axis=1)
    centres[:, 0] *= speed_scale
    return centres


def rbf_features(
    x2h: np.ndarray | float, input_scale: float = 1.0, gain_scale: float = 1.0
) -> np.ndarray:
    """Input vectors xb for each velocity (vectorised reference of the kernel's features)."""
    x = np.atleast_1d(np.asarray(x2h, dtype=float))
    return np.column_stack([input_scale * x, *(np.tanh(gain_scale * g * x) for g in FEATURE_GAINS)])


@njit(cache=True)
def rbf_eval(
    x2h: float,
    centres: np.ndarray,
    sigma: float,
    weights: np.ndarray,
    phi: np.ndarray,
    input_scale: float = 1.0,
    gain_scale: float = 1.0,
) -> tuple[float, float]:
    """Evaluate the network at ``x2h``; fills ``phi`` and returns ``(f2h, d f2h / d x2h)``.

    Features xb = [input_scale x2h, tanh(k x2h), tanh(10 k x2h), tanh(100 k x2h),
    tanh(1000 k x2h)], k = ``gain_scale`` (1 and 1: the paper's). The slope uses
    d phi_j/d x2h = -2 phi_j / sigma^2 * sum_i (xb_i - c_ji) d xb_i/d x2h with
    d tanh(g x)/dx = g (1 - tanh^2(g x)).
    """
    k = gain_scale
    xb0 = input_scale * x2h
    xb1 = np.tanh(k * x2h)
    xb2 = np.tanh(10.0 * k * x2h)
    xb3 = np.tanh(100.0 * k * x2h)
    xb4 = np.tanh(1000.0 * k * x2h)
    d1 = k * (1.0 - xb1 * xb1)
    d2 = 10.0 * k * (1.0 - xb2 * xb2)
    d3 = 100.0 * k * (1.0 - xb3 * xb3)
    d4 = 1000.0 * k * (1.0 - xb4 * xb4)
    inv_s2 = 1.0 / (sigma * sigma)
    f = 0.0
    slope = 0.0
    for j in range(centres.shape[0]):
        r0 = xb0 - centres[j, 0]
        r1 = xb1 - centres[j, 1]
        r2 = xb2 - centres[j, 2]
        r3 = xb3 - centres[j, 3]
        r4 = xb4 - centres[j, 4]
        p = np.exp(-(r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3 + r4 * r4) * inv_s2)
        phi[j] = p
        f += weights[j] * p
        slope += (
            weights[j]
            * p
            * (-2.0 * inv_s2)
            * (r0 * input_scale + r1 * d1 + r2 * d2 + r3 * d3 + r4 * d4)
        )
    return f, slope
