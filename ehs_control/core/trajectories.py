"""Reference trajectories with analytic derivatives up to the third.

Every trajectory maps time [s] to ``(yd, yd', yd'', yd''')`` in rad, rad/s, rad/s^2, rad/s^3.
``sample`` is vectorised (the engine samples a whole run at once) and the ROS controller samples
the same object at each tick, so the reference the laws see is exact, never a finite difference.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import TrajectoryError

__all__ = [
    "Chirp",
    "MultiSine",
    "PointToPoint",
    "Prbs",
    "Sine",
    "Steps",
    "Trajectory",
    "Waypoints",
    "trajectory_from_config",
]

PAPER_PERIODS = {"low": 4.0, "high": 2.0}
#: |offset| + amplitude of an excitation reference stays within this [rad] (the schema's angle
#: bound, below the plant's limits.angle and the chambers' end, min(V0)/A = 1.26 rad)
ANGLE_ENVELOPE = 1.2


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


def _within_envelope(kind: str, offset: float, amplitude: float) -> None:
    """TrajectoryError unless |offset| + amplitude <= :data:`ANGLE_ENVELOPE`."""
    if abs(offset) + abs(amplitude) > ANGLE_ENVELOPE + 1e-12:
        raise TrajectoryError(
            f"{kind}: |offset| + amplitude = {abs(offset) + abs(amplitude):.4g} rad leaves the "
            f"angle envelope of {ANGLE_ENVELOPE:g} rad"
        )


class Steps(PointToPoint):
    """Steps both ways around ``offset``: for each amplitude a, offset -> offset + a -> offset ->
    offset - a -> offset, each a septic rest-to-rest move of ``move_time`` then ``dwell`` at rest
    (:class:`PointToPoint`); the response to each shows gain, lag and friction both ways."""

    def __init__(
        self, amplitudes: Sequence[float], offset: float, move_time: float, dwell: float
    ) -> None:
        a = np.asarray(amplitudes, dtype=float)
        if a.ndim != 1 or a.size == 0:
            raise TrajectoryError("steps needs at least one amplitude")
        _within_envelope("steps", offset, float(np.max(np.abs(a))))
        points = [offset]
        for amp in a:
            points += [offset + amp, offset, offset - amp, offset]
        super().__init__(points, move_time, dwell)
        self.amplitudes, self.offset = a, float(offset)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "steps",
            "amplitudes": self.amplitudes.tolist(),
            "offset": self.offset,
            "move_time": self.move_time,
            "dwell": self.dwell,
        }


def _sine_derivatives(theta: np.ndarray, rates: Sequence[np.ndarray]) -> np.ndarray:
    """[s, s', s'', s'''] of s = sin(theta(t)) given theta', theta'', theta''' in ``rates``."""
    d1, d2, d3 = rates
    sn, cs = np.sin(theta), np.cos(theta)
    return np.stack(
        [
            sn,
            cs * d1,
            -sn * d1**2 + cs * d2,
            -cs * d1**3 - 3.0 * sn * d1 * d2 + cs * d3,
        ],
        axis=1,
    )


def _taper(t: np.ndarray, duration: float, ramp: float) -> np.ndarray:
    """[e, e', e'', e'''] of a window that rises from 0 to 1 over [0, ramp], stays 1, and falls
    back to 0 over [duration - ramp, duration] along the septic profile (0 outside)."""
    out = np.zeros((t.size, 4))
    inside = (t >= 0.0) & (t <= duration)
    out[inside, 0] = 1.0
    if ramp <= 0.0:
        return out
    rise = inside & (t < ramp)
    fall = inside & (t > duration - ramp) & ~rise
    for k in range(4):
        tau_r = t[rise] / ramp
        out[rise, k] = _SEPTIC_D[k](tau_r) / ramp**k
        tau_f = (duration - t[fall]) / ramp
        out[fall, k] = (-1) ** k * _SEPTIC_D[k](tau_f) / ramp**k
    return out


class Chirp(Trajectory):
    """A linear sweep y_d = offset + a e(t) sin(theta(t)), theta = 2 pi (f0 t + (f1 - f0) t^2 /
    (2 T)) over [0, T], f0 -> f1 Hz, faded in and out by the septic window e(t) of ``taper``
    seconds at each end (so y_d starts and ends at ``offset`` at rest); ``offset`` after T.
    Derivatives by Leibniz's rule on e and sin(theta), all analytic."""

    def __init__(
        self, amplitude: float, f0: float, f1: float, duration: float, taper: float, offset: float
    ) -> None:
        if not (f0 > 0 and f1 > 0 and duration > 0 and taper >= 0):
            raise TrajectoryError("chirp: f0, f1 and duration must be > 0, taper >= 0")
        if 2.0 * taper > duration:
            raise TrajectoryError(
                f"chirp: two tapers of {taper:g} s do not fit in a sweep of {duration:g} s"
            )
        _within_envelope("chirp", offset, amplitude)
        self.amplitude, self.f0, self.f1 = float(amplitude), float(f0), float(f1)
        self.duration, self.taper, self.offset = float(duration), float(taper), float(offset)
        self._rate = (self.f1 - self.f0) / self.duration  # [Hz/s]

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.clip(t, 0.0, self.duration)
        theta = 2.0 * np.pi * (self.f0 * tc + 0.5 * self._rate * tc**2)
        d1 = 2.0 * np.pi * (self.f0 + self._rate * tc)
        d2 = np.full_like(tc, 2.0 * np.pi * self._rate)
        s = _sine_derivatives(theta, (d1, d2, np.zeros_like(tc)))
        e = _taper(t, self.duration, self.taper)
        out = np.empty((t.size, 4))
        out[:, 0] = e[:, 0] * s[:, 0]
        out[:, 1] = e[:, 1] * s[:, 0] + e[:, 0] * s[:, 1]
        out[:, 2] = e[:, 2] * s[:, 0] + 2 * e[:, 1] * s[:, 1] + e[:, 0] * s[:, 2]
        out[:, 3] = (
            e[:, 3] * s[:, 0] + 3 * e[:, 2] * s[:, 1] + 3 * e[:, 1] * s[:, 2] + e[:, 0] * s[:, 3]
        )
        out *= self.amplitude
        out[:, 0] += self.offset
        return out

    def peak_speed(self) -> float:
        ramp = _SEPTIC_PEAK_RATE / self.taper if self.taper > 0 else 0.0
        return float(self.amplitude * (2.0 * np.pi * max(self.f0, self.f1) + ramp))

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "chirp",
            "amplitude": self.amplitude,
            "f0": self.f0,
            "f1": self.f1,
            "duration": self.duration,
            "taper": self.taper,
            "offset": self.offset,
        }


#: Feedback taps (1-based) of a maximal-length Fibonacci LFSR per register length (Xilinx
#: XAPP052's table): the sequence repeats after 2^order - 1 bits.
PRBS_TAPS = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
    9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1),
    14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4),
}  # fmt: skip


def prbs_bits(order: int, seed: int) -> np.ndarray:
    """One period (2^order - 1 bits, 0/1) of the maximal-length sequence of
    :data:`PRBS_TAPS` from the register state ``seed`` (taken mod 2^order; 0 is the LFSR's
    lock-up state and refused)."""
    if order not in PRBS_TAPS:
        raise TrajectoryError(f"prbs.order must be in 2..16 (got {order})")
    state = int(seed) % (1 << order)
    if state == 0:
        raise TrajectoryError(f"prbs.seed mod 2^{order} must not be 0 (the LFSR's lock-up state)")
    n = (1 << order) - 1
    out = np.empty(n, dtype=np.int8)
    for i in range(n):
        out[i] = state & 1
        fb = 0
        for tap in PRBS_TAPS[order]:
            fb ^= (state >> (order - tap)) & 1
        state = (state >> 1) | (fb << (order - 1))
    return out


class Prbs(Trajectory):
    """A pseudo-random binary sequence around an operating point: in bit i (each ``bit_time``
    long) the reference is offset + amplitude (bit 1) or offset - amplitude (bit 0), reached
    from the previous level (from ``offset`` for the first bit) by a septic rest-to-rest move of
    ``move_time`` at the bit's start; the bits repeat after 2^order - 1."""

    def __init__(
        self,
        amplitude: float,
        offset: float,
        bit_time: float,
        move_time: float,
        order: int,
        seed: int,
    ) -> None:
        if not (bit_time > 0 and 0 < move_time <= bit_time):
            raise TrajectoryError("prbs: bit_time > 0 and 0 < move_time <= bit_time")
        _within_envelope("prbs", offset, amplitude)
        self.amplitude, self.offset = float(amplitude), float(offset)
        self.bit_time, self.move_time = float(bit_time), float(move_time)
        self.order, self.seed = int(order), int(seed)
        self.bits = prbs_bits(self.order, self.seed)
        self._levels = self.offset + self.amplitude * (2.0 * self.bits - 1.0)

    def _level(self, i: np.ndarray) -> np.ndarray:
        """The level of bit i (``offset`` for i < 0)."""
        out = self._levels[np.mod(i, self.bits.size)]
        return np.where(i < 0, self.offset, out)

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tc = np.maximum(t, 0.0)
        i = np.floor(tc / self.bit_time).astype(np.int64)
        local = tc - i * self.bit_time
        start = self._level(i - 1)
        delta = self._level(i) - start
        tau = np.clip(local / self.move_time, 0.0, 1.0)
        moving = (local < self.move_time) & (t >= 0.0)
        out = np.zeros((t.size, 4))
        out[:, 0] = np.where(t >= 0.0, start + delta * _SEPTIC_D[0](tau), self.offset)
        for k in (1, 2, 3):
            out[:, k] = np.where(moving, delta * _SEPTIC_D[k](tau) / self.move_time**k, 0.0)
        return out

    def peak_speed(self) -> float:
        return float(_SEPTIC_PEAK_RATE * 2.0 * self.amplitude / self.move_time)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "prbs",
            "amplitude": self.amplitude,
            "offset": self.offset,
            "bit_time": self.bit_time,
            "move_time": self.move_time,
            "order": self.order,
            "seed": self.seed,
        }


#: Quintic Hermite basis on tau in [0, 1]: p(tau) = sum_j H_j(tau) b_j for the boundary values
#: b = (p0, h v0, h^2 a0, p1, h v1, h^2 a1) of a segment of length h.
_HERMITE5 = np.array(
    [
        [1, 0, 0, -10, 15, -6],
        [0, 1, 0, -6, 8, -3],
        [0, 0, 0.5, -1.5, 1.5, -0.5],
        [0, 0, 0, 10, -15, 6],
        [0, 0, 0, -4, 7, -3],
        [0, 0, 0, 0.5, -1, 0.5],
    ]
)  # row j = coefficients of H_j in powers tau^0 .. tau^5


class Waypoints(Trajectory):
    """Through timed points: a quintic Hermite segment between each pair of points, matching
    position, velocity and acceleration at both ends, so y_d is C2 and y_d''' exists inside
    every segment (it may jump at a point). Before the first time and after the last, the first
    and the last point hold at rest.

    ``velocities`` / ``accelerations`` not given: 0 at the first and the last point, central
    differences in between (of the positions, then of those velocities). The last point must be
    at rest (velocity and acceleration 0): a trajectory that ends holds it.
    """

    def __init__(
        self,
        times: Sequence[float],
        positions: Sequence[float],
        velocities: Sequence[float] | None = None,
        accelerations: Sequence[float] | None = None,
    ) -> None:
        t = np.asarray(times, dtype=float)
        p = np.asarray(positions, dtype=float)
        if t.ndim != 1 or t.size < 2 or p.shape != t.shape:
            raise TrajectoryError(
                f"waypoints need at least two points, times and positions alike "
                f"(got {t.size} times, {p.size} positions)"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise TrajectoryError("waypoints must be finite numbers")
        if t[0] < 0 or np.any(np.diff(t) <= 0):
            bad = int(np.argmax(np.diff(t) <= 0)) + 1 if t[0] >= 0 else 0
            raise TrajectoryError(
                f"waypoint times must start at >= 0 and increase strictly (point {bad}: "
                f"t = {t[bad]:g} s)"
            )
        v = _central(t, p) if velocities is None else np.asarray(velocities, dtype=float)
        a = _central(t, v) if accelerations is None else np.asarray(accelerations, dtype=float)
        for name, x in (("velocities", v), ("accelerations", a)):
            if x.shape != t.shape or not np.all(np.isfinite(x)):
                raise TrajectoryError(f"waypoint {name}: one finite number per point")
        if abs(v[-1]) > 1e-9 or abs(a[-1]) > 1e-9:  # rad/s, rad/s^2: 0 up to rounding
            raise TrajectoryError(
                "the last waypoint must be at rest (velocity and acceleration 0): the "
                f"reference holds it (got {v[-1]:g} rad/s, {a[-1]:g} rad/s^2)"
            )
        self.times, self.positions, self.velocities, self.accelerations = t, p, v, a
        h = np.diff(t)
        b = np.stack([p[:-1], h * v[:-1], h**2 * a[:-1], p[1:], h * v[1:], h**2 * a[1:]], axis=1)
        self._h = h
        self._coef = b @ _HERMITE5  # (segments, 6): powers tau^0 .. tau^5 of each segment

    @classmethod
    def continuing(
        cls,
        state: Sequence[float],
        times: Sequence[float],
        positions: Sequence[float],
        velocities: Sequence[float] | None = None,
        accelerations: Sequence[float] | None = None,
    ) -> Waypoints:
        """Points reached from ``state`` = (y_d, y_d', y_d'') at t = 0, the reference in force
        when this one takes over (as a joint_trajectory_controller starts a new trajectory from
        where it is): a first point later than 0 gets ``state`` put before it, so the switch is
        C2; missing velocities/accelerations are estimated over the whole set."""
        t = [float(x) for x in times]
        if t and t[0] <= 0.0:
            return cls(t, positions, velocities, accelerations)
        t = [0.0, *t]
        p = [float(state[0]), *positions]
        v = None if velocities is None else [float(state[1]), *velocities]
        a = None if accelerations is None else [float(state[2]), *accelerations]
        if v is None:
            v = _central(np.asarray(t), np.asarray(p))
            v[0] = float(state[1])
        if a is None:
            a = _central(np.asarray(t), np.asarray(v))
            a[0] = float(state[2])
        return cls(t, p, v, a)

    @classmethod
    def from_csv(cls, path: str | Path) -> Waypoints:
        """Columns ``t`` [s], ``position`` [rad], optional ``velocity`` [rad/s] and
        ``acceleration`` [rad/s^2], with a header row; ``TrajectoryError`` names the line."""
        import csv

        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise TrajectoryError(f"cannot read the waypoint file {path}: {err}") from err
        rows = list(csv.reader(line for line in text.splitlines() if line.strip()))
        if not rows:
            raise TrajectoryError(f"{path}: empty (expected a header t,position[,velocity...])")
        header = [h.strip().lower() for h in rows[0]]
        known = ("t", "position", "velocity", "acceleration")
        if "t" not in header or "position" not in header or set(header) - set(known):
            raise TrajectoryError(
                f"{path}: line 1: the header must name t and position, and may name velocity "
                f"and acceleration (got {', '.join(header)})"
            )
        columns: dict[str, list[float]] = {h: [] for h in header}
        for line, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise TrajectoryError(f"{path}: line {line}: {len(row)} fields, header has "
                                      f"{len(header)}")  # fmt: skip
            for name, cell in zip(header, row, strict=True):
                try:
                    columns[name].append(float(cell))
                except ValueError:
                    raise TrajectoryError(
                        f"{path}: line {line}: {name} {cell.strip()!r} is not a number"
                    ) from None
        try:
            return cls(
                columns["t"],
                columns["position"],
                columns.get("velocity"),
                columns.get("acceleration"),
            )
        except TrajectoryError as err:
            raise TrajectoryError(f"{path}: {err}") from None

    def sample(self, t: np.ndarray | float) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((t.size, 4))
        first, last = t < self.times[0], t >= self.times[-1]
        out[first, 0], out[last, 0] = self.positions[0], self.positions[-1]
        inside = ~(first | last)
        if np.any(inside):
            ti = t[inside]
            i = np.clip(np.searchsorted(self.times, ti, side="right") - 1, 0, self._h.size - 1)
            h = self._h[i]
            tau = (ti - self.times[i]) / h
            c = self._coef[i]
            powers = tau[:, None] ** np.arange(6)
            out[inside, 0] = np.sum(c * powers, axis=1)
            for k in (1, 2, 3):  # d^k/dt^k = (d^k/dtau^k) / h^k
                d = np.array([_falling(j, k) for j in range(6)])
                shifted = np.zeros_like(powers)
                shifted[:, k:] = powers[:, : 6 - k]
                out[inside, k] = np.sum(c * d * shifted, axis=1) / h**k
        return out

    def peak_speed(self) -> float:
        grid = np.concatenate(
            [np.linspace(a, b, 65) for a, b in zip(self.times[:-1], self.times[1:], strict=True)]
        )
        return float(np.max(np.abs(self.sample(grid)[:, 1])))

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "waypoints",
            "points": int(self.times.size),
            "duration": float(self.times[-1]),
        }


def _central(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """dx/dt by central differences inside, 0 at both ends."""
    out = np.zeros_like(x)
    out[1:-1] = (x[2:] - x[:-2]) / (t[2:] - t[:-2])
    return out


def _falling(j: int, k: int) -> float:
    """j (j-1) ... (j-k+1): the factor of tau^(j-k) in d^k/dtau^k of tau^j."""
    out = 1.0
    for m in range(k):
        out *= j - m
    return out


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
    if kind == "chirp":
        return Chirp(
            section["chirp.amplitude"],
            section["chirp.f0"],
            section["chirp.f1"],
            section["chirp.duration"],
            section["chirp.taper"],
            section["chirp.offset"],
        )
    if kind == "prbs":
        return Prbs(
            section["prbs.amplitude"],
            section["prbs.offset"],
            section["prbs.bit_time"],
            section["prbs.move_time"],
            section["prbs.order"],
            section["prbs.seed"],
        )
    if kind == "steps":
        return Steps(
            section["steps.amplitudes"],
            section["steps.offset"],
            section["steps.move_time"],
            section["steps.dwell"],
        )
    if kind == "waypoints":
        if not section.get("file"):
            raise TrajectoryError(
                "trajectory.kind = waypoints needs trajectory.file (a CSV: t, position[, "
                "velocity, acceleration])"
            )
        return Waypoints.from_csv(section["file"])
    raise TrajectoryError(f"unknown trajectory kind {kind!r}")
