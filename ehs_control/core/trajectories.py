"""Reference trajectories with analytic derivatives up to the third.

Every trajectory maps time [s] to ``(yd, yd', yd'', yd''')`` in rad, rad/s, rad/s^2, rad/s^3.
``sample`` is vectorised (the engine samples a whole run at once) and the ROS controller samples
the same object at each tick, so the reference the laws see is exact, never a finite difference.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ehs_control.core.errors import TrajectoryError

__all__ = ["MultiSine", "PointToPoint", "Sine", "Trajectory", "trajectory_from_config"]

PAPER_PERIODS = {"low": 4.0, "high": 2.0}


class Trajectory(ABC):
    """A reference y_d(t) with analytic derivatives."""

    @abstractmethod
    def sample(self, t: np.ndarray | float) -> np.ndarray:
        """Rows ``[yd, yd', yd'', yd''']`` for each time in ``t``; shape ``(len(t), 4)``."""

    @abstractmethod
    def peak_speed(self) -> float:
        """An upper bound of |yd'| [rad/s] (used to spread the RBF centres, spec section 3)."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """Parameters that define the trajectory, for logs and reports."""


class MultiSine(Trajectory):
    """y_d = offset + sum_i a_i sin(2 pi t / T_i + phase_i)."""

    def __init__(
        self,
        amplitudes: Sequence[float],
        periods: Sequence[float],
        phases: Sequence[float] | None = None,
        offset: float = 0.0,
    ) -> None:
        a = np.asarray(amplitudes, dtype=float)
        p = np.asarray(periods, dtype=float)
        ph = np.zeros_like(a) if phases is None else np.asarray(phases, dtype=float)
        if not (a.shape == p.shape == ph.shape) or a.ndim != 1 or a.size == 0:
            raise TrajectoryError(
                "multisine amplitudes, periods and phases must be lists of the "
                f"same non-zero length (got {a.size}, {p.size}, {ph.size})"
            )
        if np.any(p <= 0):
            raise TrajectoryError("multisine periods must be positive")
        self.amplitudes, self.periods, self.phases, self.offset = a, p, ph, float(offset)
        self.omegas = 2.0 * np.pi / p

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        arg = np.outer(t, self.omegas) + self.phases
        s, c = np.sin(arg), np.cos(arg)
        a, w = self.amplitudes, self.omegas
        out = np.empty((t.size, 4))
        out[:, 0] = self.offset + s @ a
        out[:, 1] = c @ (a * w)
        out[:, 2] = -(s @ (a * w**2))
        out[:, 3] = -(c @ (a * w**3))
        return out

    def peak_speed(self) -> float:
        return float(np.sum(np.abs(self.amplitudes) * self.omegas))

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "multisine",
            "amplitudes": self.amplitudes.tolist(),
            "periods": self.periods.tolist(),
            "phases": self.phases.tolist(),
            "offset": self.offset,
        }


class Sine(MultiSine):
    """The paper's reference y_d = A0 sin(2 pi t / T) (section 5.1)."""

    def __init__(self, amplitude: float, period: float, offset: float = 0.0) -> None:
        super().__init__([amplitude], [period], [0.0], offset)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "sine",
            "amplitude": float(self.amplitudes[0]),
            "period": float(self.periods[0]),
            "offset": self.offset,
        }


# Septic rest-to-rest profile s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7: zero velocity,
# acceleration and jerk at both ends, so yd''' is continuous and the laws' dx3d stays bounded.
_SEPTIC = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
_SEPTIC_D = [_SEPTIC.deriv(k) for k in range(4)]
_SEPTIC_PEAK_RATE = 35.0 / 16.0  # max ds/dtau, at tau = 1/2


class PointToPoint(Trajectory):
    """Rest-to-rest moves through ``waypoints``, each lasting ``move_time``, with ``dwell`` at each.

    Starts at ``waypoints[0]`` at t = 0 (after one dwell) and holds the last waypoint at the end.
    """

    def __init__(self, waypoints: Sequence[float], move_time: float, dwell: float = 0.0) -> None:
        q = np.asarray(waypoints, dtype=float)
        if q.ndim != 1 or q.size < 1:
            raise TrajectoryError("p2p needs at least one waypoint")
        if move_time <= 0 or dwell < 0:
            raise TrajectoryError("p2p move_time must be > 0 and dwell >= 0")
        self.waypoints, self.move_time, self.dwell = q, float(move_time), float(dwell)
        self._segment = self.move_time + self.dwell

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((t.size, 4))
        n_moves = self.waypoints.size - 1
        out[:, 0] = self.waypoints[0]
        if n_moves == 0:
            return out
        shifted = np.maximum(t - self.dwell, 0.0)
        idx = np.minimum((shifted // self._segment).astype(int), n_moves - 1)
        local = shifted - idx * self._segment
        tau = np.clip(local / self.move_time, 0.0, 1.0)
        start, delta = self.waypoints[idx], self.waypoints[idx + 1] - self.waypoints[idx]
        moving = (local < self.move_time) & (t >= self.dwell)
        out[:, 0] = start + delta * _SEPTIC_D[0](tau)
        for k in (1, 2, 3):
            out[:, k] = np.where(moving, delta * _SEPTIC_D[k](tau) / self.move_time**k, 0.0)
        return out

    def peak_speed(self) -> float:
        steps = np.abs(np.diff(self.waypoints))
        return float(_SEPTIC_PEAK_RATE * steps.max() / self.move_time) if steps.size else 0.0

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "p2p",
            "waypoints": self.waypoints.tolist(),
            "move_time": self.move_time,
            "dwell": self.dwell,
        }


def trajectory_from_config(section: Mapping[str, Any]) -> Trajectory:
    """Build the trajectory a ``trajectory`` parameter section describes."""
    kind = section["kind"]
    if kind in PAPER_PERIODS:
        return Sine(section["sine.amplitude"], PAPER_PERIODS[kind], section["sine.offset"])
    if kind == "sine":
        return Sine(section["sine.amplitude"], section["sine.period"], section["sine.offset"])
    if kind == "multisine":
        return MultiSine(
            section["multisine.amplitudes"],
            section["multisine.periods"],
            section["multisine.phases"],
        )
    if kind == "p2p":
        return PointToPoint(
            section["p2p.waypoints"], section["p2p.move_time"], section["p2p.dwell"]
        )
    raise TrajectoryError(f"unknown trajectory kind {kind!r}")
