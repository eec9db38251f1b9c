"""Start values by equation error: the quasi-static flow balance, linear in the unknowns.

Where the pressure settles much faster than the motion changes (the leakage relaxes it in
1 / (omega_h^2 Ct J / A^2), about 0.4 ms here), dx3 / omega_h^2 is negligible in the flow
equation of :mod:`ehs_sim.identify.model` and

    (Dp kp / A) u - w = c (dw + (b1/J) w + (b2/J) tanh(kc w) + (M g L / 2J) sin(phi)
                           + tau_load/J [load on]),    c = Ct J / A^2,

linear in (c, c b1/J, c b2/J, c M g L/2J, c tau_load/J) given the speed per volt: ordinary least
squares on w and dw from a Savitzky-Golay fit of the measured angle (u smoothed alike). A rough
estimate (it neglects the oil's compliance and differentiates the measurement), good enough to
start the output-error fit near its optimum; the oil's stiffness is not in it.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from ehs_control.core.model import PP_A, PP_DP, PP_G, PP_J, PP_KC, PP_KP, PP_L
from ehs_sim.identify.problem import Series

__all__ = ["equation_error"]

#: coefficient -> the free parameter it gives (with the groups' held parameters)
_TERMS = ("leak_coefficient", "viscous_friction", "coulomb_friction", "link_mass", "load_torque")


def _runs(ok: np.ndarray, spans: list[tuple[int, int]], least: int) -> list[tuple[int, int]]:
    """Stretches of at least ``least`` consecutive True in ``ok`` inside ``spans``."""
    out = []
    for lo, hi in spans:
        edges = np.diff(np.concatenate(([0], ok[lo:hi].astype(np.int8), [0])))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
            if b - a >= least:
                out.append((lo + a, lo + b))
    return out


def _bridge(y: np.ndarray, longest: int) -> tuple[np.ndarray, np.ndarray]:
    """``y`` with gaps of at most ``longest`` ticks filled linearly (samples held over a bus
    cycle and dropped), and where it is then known."""
    ok = np.isfinite(y)
    if ok.all() or not ok.any():
        return y, ok
    idx = np.arange(y.size)
    filled = np.interp(idx, idx[ok], y[ok])
    edges = np.diff(np.concatenate(([0], (~ok).astype(np.int8), [0])))
    known = ok.copy()
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        if b - a <= longest and a > 0 and b < y.size:
            known[a:b] = True
    return filled, known


def equation_error(
    series: Series, spans: list[tuple[int, int]], pp0: np.ndarray, window_s: float = 0.02
) -> dict[str, float]:
    """Physical start values of the quasi-static terms (keys of ``_TERMS`` the data moves),
    from the training ``spans``; {} where the regression is degenerate."""
    h = series.h
    win = max(7, int(round(window_s / h)) | 1)
    filled, known = _bridge(series.y, 2)
    ok = known & np.isfinite(series.u)
    rows, rhs = [], []
    g = pp0[PP_DP] * pp0[PP_KP] / pp0[PP_A]
    for a, b in _runs(ok, spans, 3 * win):
        y = filled[a:b]
        w = savgol_filter(y, win, 3, deriv=1, delta=h)
        dw = savgol_filter(y, win, 3, deriv=2, delta=h)
        phi = savgol_filter(y, win, 3)
        u = savgol_filter(series.u[a:b], win, 3)
        cut = slice(win, -win)  # the filter's ends are one-sided
        cols = [dw, w, np.tanh(pp0[PP_KC] * w), np.sin(phi), series.load_on[a:b]]
        rows.append(np.stack([c[cut] for c in cols], axis=1))
        rhs.append((g * u - w)[cut])
    if not rows:
        return {}
    x, r = np.concatenate(rows), np.concatenate(rhs)
    used = [i for i in range(x.shape[1]) if np.ptp(x[:, i]) > 0]
    coef, *_ = np.linalg.lstsq(x[:, used], r, rcond=None)
    full = np.zeros(x.shape[1])
    full[used] = coef
    c = full[0]
    if not c > 0:
        return {}
    j, a2 = pp0[PP_J], pp0[PP_A] ** 2
    values = {
        "leak_coefficient": c * a2 / j,
        "viscous_friction": full[1] / c * j,
        "coulomb_friction": full[2] / c * j,
        "link_mass": 2.0 * full[3] / c * j / (pp0[PP_G] * pp0[PP_L]),
        "load_torque": full[4] / c * j,
    }
    names = [_TERMS[i - 1] for i in used if i > 0]
    return {k: float(values[k]) for k in names if values[k] > 0}
