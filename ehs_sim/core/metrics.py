"""Tracking metrics of a run (the paper's Tables 4-5 columns, plus a few more).

Works on plain arrays, so the offline engine, a ROS run and a recorded log all go through the
same function. Errors are true-state errors: e1 = phi - yd [deg], e2 = w - yd' [deg/s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["METRIC_WINDOWS", "compute_metrics"]

METRIC_WINDOWS = ("S1", "S2", "S3")


def _max_abs(x: np.ndarray, mask: np.ndarray) -> float | None:
    sel = x[mask]
    return float(np.max(np.abs(sel))) if sel.size else None


def compute_metrics(
    t: np.ndarray,
    phi: np.ndarray,
    w: np.ndarray,
    ref: np.ndarray,
    u: np.ndarray,
    windows: Mapping[str, tuple[float, float]],
    extra: Mapping[str, Any] | None = None,
    settle: float = 0.0,
) -> dict[str, Any]:
    """Metrics over the whole run and per scenario window.

    Parameters
    ----------
    t, phi, w, u : (N,) arrays
        Time [s], true angle [rad], true velocity [rad/s] and applied voltage [V] per tick.
    ref : (N, >= 2) array
        Reference rows [yd, yd', ...] [rad, rad/s].
    windows : mapping
        ``{"S1": (t0, t1), ...}``; a sample belongs to [t0, t1), the last window to [t0, t1].
    extra : mapping, optional
        Entries copied verbatim into the result (law, trajectory, ...).
    settle : float >= 0
        The ``*_steady`` maxima leave out the first ``settle`` seconds of every window but the
        first (the transient right after a leakage or load switch).

    Returns
    -------
    dict
        ``rmse_deg`` (true-angle RMSE over the whole run), ``l2_e1_deg`` and ``l2_e2_deg_s``
        (the integral norms sqrt(integral of e^2 dt) over the whole run, in deg s^0.5 and
        deg/s s^0.5: each sample stands for one period, so l2 = sqrt(N h) RMSE; very likely
        the paper's first column, see the README), ``max_abs_u_v`` and, per window,
        ``max_abs_e1_deg``, ``max_abs_e2_deg_s``, ``rmse_deg``, ``max_abs_u_v`` and the
        ``max_abs_e1_deg_steady`` / ``max_abs_e2_deg_s_steady`` variants. Windows that hold no
        sample report ``None``.
    """
    e1 = np.degrees(phi - ref[:, 0])
    e2 = np.degrees(w - ref[:, 1])
    finite = bool(np.all(np.isfinite(e1)) and np.all(np.isfinite(u)))
    out: dict[str, Any] = dict(extra or {})
    out.update(
        {
            "rmse_deg": float(np.sqrt(np.mean(e1**2))) if e1.size else None,
            "l2_e1_deg": _l2(e1, t),
            "l2_e2_deg_s": _l2(e2, t),
            "max_abs_e1_deg": float(np.max(np.abs(e1))) if e1.size else None,
            "max_abs_u_v": float(np.max(np.abs(u))) if u.size else None,
            "samples": int(t.size),
            "finite": finite,
            "scenarios": {},
        }
    )
    names = list(windows)
    for i, name in enumerate(names):
        t0, t1 = windows[name]
        last = i == len(names) - 1
        mask = (t >= t0 - 1e-12) & ((t <= t1 + 1e-12) if last else (t < t1 - 1e-12))
        sel = e1[mask]
        steady = mask & (t >= t0 + (settle if i > 0 else 0.0) - 1e-12)
        out["scenarios"][name] = {
            "window_s": [t0, t1],
            "max_abs_e1_deg": _max_abs(e1, mask),
            "max_abs_e2_deg_s": _max_abs(e2, mask),
            "rmse_deg": float(np.sqrt(np.mean(sel**2))) if sel.size else None,
            "max_abs_u_v": _max_abs(u, mask),
            "max_abs_e1_deg_steady": _max_abs(e1, steady),
            "max_abs_e2_deg_s_steady": _max_abs(e2, steady),
        }
    return _clean(out)


def _l2(e: np.ndarray, t: np.ndarray) -> float | None:
    """sqrt(integral of e^2 dt), each sample held for one sample interval (rectangle rule;
    the interval is the median spacing of ``t``, the control period on a run's grid)."""
    if e.size < 2:
        return None
    h = float(np.median(np.diff(t)))
    return float(np.sqrt(np.sum(e**2) * h))


def _clean(obj: Any) -> Any:
    """Replace non-finite floats by None so the result is strict JSON."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
