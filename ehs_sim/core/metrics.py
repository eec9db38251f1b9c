"""Tracking metrics of a run (the paper's Tables 4-5 columns, plus a few more).

Works on plain arrays, so the offline engine, a ROS run and a recorded log all go through the
same function. Errors are true-state errors: e1 = phi - yd [deg], e2 = w - yd' [deg/s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["METRIC_WINDOWS", "MetricsAccumulator", "compute_metrics"]

METRIC_WINDOWS = ("S1", "S2", "S3")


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
    acc = MetricsAccumulator(windows, settle)
    acc.add(t, phi, w, ref, u)
    return acc.result(extra)


#: samples per reduction block: sums are taken per block of this many samples (by position in
#: the run) and the block sums added in order, so the metrics do not depend on how a run was
#: handed over in pieces (:class:`MetricsAccumulator`)
BLOCK = 1 << 16


class MetricsAccumulator:
    """The metrics of :func:`compute_metrics`, over a run handed over in pieces of any size.

    ``add`` takes consecutive samples (t [s], true phi [rad] and w [rad/s], reference rows
    [yd, yd', ...], applied u [V]); :meth:`result` gives the dict :func:`compute_metrics`
    documents. The integral norms take the sample interval h as the median spacing of the first
    block's t (the control period on a run's grid). Memory: one block, whatever the run's length.
    """

    def __init__(self, windows: Mapping[str, tuple[float, float]], settle: float = 0.0) -> None:
        self.windows = dict(windows)
        self.settle = float(settle)
        self._carry: list[np.ndarray] | None = None  # t, e1, e2, u not yet reduced
        self._n = 0
        self._finite = True
        self._h: float | None = None
        self._sum_e1 = self._sum_e2 = 0.0
        self._max_e1 = self._max_u = -math.inf
        self._win = {
            name: {"n": 0, "sum_e1": 0.0, "e1": -math.inf, "e2": -math.inf, "u": -math.inf,
                   "e1_steady": -math.inf, "e2_steady": -math.inf}
            for name in self.windows
        }  # fmt: skip

    def add(
        self, t: np.ndarray, phi: np.ndarray, w: np.ndarray, ref: np.ndarray, u: np.ndarray
    ) -> None:
        """Consecutive samples of the run."""
        ref = np.asarray(ref)
        e1 = np.degrees(np.asarray(phi) - ref[:, 0])
        e2 = np.degrees(np.asarray(w) - ref[:, 1])
        parts = [np.asarray(t, float), e1, e2, np.asarray(u, float)]
        if self._carry is not None:
            parts = [np.concatenate((c, p)) for c, p in zip(self._carry, parts, strict=True)]
        full = (parts[0].size // BLOCK) * BLOCK
        for lo in range(0, full, BLOCK):
            self._reduce(*(p[lo : lo + BLOCK] for p in parts))
        self._carry = [p[full:].copy() for p in parts]  # the caller may reuse its arrays

    def _reduce(self, t: np.ndarray, e1: np.ndarray, e2: np.ndarray, u: np.ndarray) -> None:
        if t.size == 0:
            return
        if self._h is None and t.size >= 2:
            self._h = float(np.median(np.diff(t)))
        self._n += t.size
        self._finite &= bool(np.all(np.isfinite(e1)) and np.all(np.isfinite(u)))
        self._sum_e1 += float(np.sum(e1**2))
        self._sum_e2 += float(np.sum(e2**2))
        self._max_e1 = max(self._max_e1, float(np.max(np.abs(e1))))
        self._max_u = max(self._max_u, float(np.max(np.abs(u))))
        names = list(self.windows)
        for i, name in enumerate(names):
            t0, t1 = self.windows[name]
            last = i == len(names) - 1
            mask = (t >= t0 - 1e-12) & ((t <= t1 + 1e-12) if last else (t < t1 - 1e-12))
            if not mask.any():
                continue
            steady = mask & (t >= t0 + (self.settle if i > 0 else 0.0) - 1e-12)
            acc = self._win[name]
            acc["n"] += int(np.count_nonzero(mask))
            acc["sum_e1"] += float(np.sum(e1[mask] ** 2))
            for key, x, m in (("e1", e1, mask), ("e2", e2, mask), ("u", u, mask),
                              ("e1_steady", e1, steady), ("e2_steady", e2, steady)):  # fmt: skip
                if m.any():
                    acc[key] = max(acc[key], float(np.max(np.abs(x[m]))))

    def result(self, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The metrics of everything added (what is not reduced yet is reduced first)."""
        if self._carry is not None:
            self._reduce(*self._carry)
            self._carry = None
        n, h = self._n, self._h

        def peak(v: float) -> float | None:
            return None if v == -math.inf else v

        out: dict[str, Any] = dict(extra or {})
        out.update(
            {
                "rmse_deg": math.sqrt(self._sum_e1 / n) if n else None,
                "l2_e1_deg": math.sqrt(self._sum_e1 * h) if n >= 2 and h else None,
                "l2_e2_deg_s": math.sqrt(self._sum_e2 * h) if n >= 2 and h else None,
                "max_abs_e1_deg": peak(self._max_e1),
                "max_abs_u_v": peak(self._max_u),
                "samples": n,
                "finite": self._finite,
                "scenarios": {},
            }
        )
        for name, (t0, t1) in self.windows.items():
            acc = self._win[name]
            out["scenarios"][name] = {
                "window_s": [t0, t1],
                "max_abs_e1_deg": peak(acc["e1"]),
                "max_abs_e2_deg_s": peak(acc["e2"]),
                "rmse_deg": math.sqrt(acc["sum_e1"] / acc["n"]) if acc["n"] else None,
                "max_abs_u_v": peak(acc["u"]),
                "max_abs_e1_deg_steady": peak(acc["e1_steady"]),
                "max_abs_e2_deg_s_steady": peak(acc["e2_steady"]),
            }
        return _clean(out)


def _clean(obj: Any) -> Any:
    """Replace non-finite floats by None so the result is strict JSON."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
