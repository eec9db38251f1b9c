"""Safety logic shared by the controller and the actuator side (pure: no rclpy, no clock).

The rule everywhere: a non-finite or out-of-range number never reaches the pump, and when in
doubt the output is 0 V. Each class takes the time or the tick it needs as an argument, so the
same code runs in lockstep (simulated time) and wall-clock mode and is tested without ROS.

- :class:`CommandLimiter`: voltage limit |u| <= U and slew-rate limit |du/dt| <= S (finite by
  default, above what the paper's laws command: ``VOLTAGE_LIMIT_V`` in the schema); used on
  both sides.
- :class:`MeasurementGuard`: the controller's input check (finite, within the physical range,
  no faster than the plant can move); an invalid sample is replaced by the last valid one for
  a bounded number of ticks.
- :class:`FaultLatch`: the first fault wins and stays until :meth:`FaultLatch.reset`.
- :class:`SaturationWatch`: the command pinned at the voltage limit for too long.
- :class:`ControllerSafety`: all of the above around the law, per controller tick.
- :class:`DriverSafety`: the actuator side's arming, e-stop, watchdog and limits.
- :class:`MotionCheck`: the actuator side's sensor plausibility (measured against commanded
  motion).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehs_control.core.safety_params import motion_figures

__all__ = [
    "CommandLimiter",
    "ControllerSafety",
    "DriverSafety",
    "Fault",
    "FaultLatch",
    "MeasurementGuard",
    "MotionCheck",
    "SaturationWatch",
    "motion_figures",
]


class CommandLimiter:
    """Clamp a voltage command: |u| <= ``voltage_limit`` [V], |u_k - u_{k-1}| <= ``slew_limit`` h.

    ``slew_limit`` [V/s] acts against the previous *output*, so a step is spread over several
    periods; a non-finite input gives 0 V (through the slew limit, which then ramps to 0).
    """

    def __init__(self, voltage_limit: float, slew_limit: float, period: float) -> None:
        self.configure(voltage_limit, slew_limit, period)
        self.last = 0.0

    def configure(self, voltage_limit: float, slew_limit: float, period: float) -> None:
        if not voltage_limit > 0 or not slew_limit > 0 or not period > 0:
            raise ValueError("voltage_limit, slew_limit and period must be > 0")
        self.voltage_limit, self.slew_limit, self.period = voltage_limit, slew_limit, period
        self.max_step = slew_limit * period

    def reset(self, u: float = 0.0) -> None:
        """Forget the history; the next output slews from ``u``."""
        self.last = u

    def __call__(self, u: float) -> float:
        if not math.isfinite(u):
            u = 0.0
        v = self.voltage_limit
        u = -v if u < -v else (v if u > v else u)
        d = u - self.last
        if d > self.max_step:
            u = self.last + self.max_step
        elif d < -self.max_step:
            u = self.last - self.max_step
        self.last = u
        return u

    def passes(self, u: np.ndarray) -> int:
        """Block form of :meth:`__call__`: how many leading commands of ``u`` it would pass
        through unchanged (finite, within the voltage limit, within the slew limit of the one
        before), without changing any state; :meth:`passed` then commits them."""
        v = self.voltage_limit
        d = np.diff(u, prepend=self.last)
        ok = np.isfinite(u) & (u >= -v) & (u <= v) & (d <= self.max_step) & (d >= -self.max_step)
        return _leading(ok)

    def passed(self, u_last: float) -> None:
        """Commit a block that :meth:`passes` accepted: its last command is the output."""
        self.last = float(u_last)

    @property
    def active(self) -> bool:
        """Whether any limit is finite."""
        return math.isfinite(self.voltage_limit) or math.isfinite(self.slew_limit)


class MeasurementGuard:
    """Accept a measured angle only if finite, |y| <= ``angle_limit`` [rad], not stamped ahead
    of the receiving clock by more than ``future_ns``, and plausible: no faster than
    ``max_rate`` [rad/s] since the last valid sample, plus ``margin`` [rad] for noise and
    quantisation: |y - y_v| <= max_rate (t - t_v) + margin.

    t is the *receiving* clock's time of the sample (its arrival in wall-clock mode, the tick
    in lockstep), never the sample's own stamp: a stamp cannot widen the bound, and a sample
    stamped in the future is invalid (``stamp_ns`` of :meth:`check`), so a forged or broken
    stamp can neither be accepted nor make the real samples after it look implausible.

    An invalid sample is replaced by the last valid one, for at most ``hold_ticks`` consecutive
    ticks; after that :meth:`check` returns None (the caller trips a fault). The held value
    never becomes the reference of the rate bound: the next sample is judged against the last
    *valid* one over the receiving time since, as the plant could have moved. Counts what it
    saw.
    """

    def __init__(
        self,
        angle_limit: float,
        hold_ticks: int,
        max_rate: float = math.inf,
        margin: float = 0.0,
        future_ns: int = 0,
    ) -> None:
        self.angle_limit, self.hold_ticks = angle_limit, hold_ticks
        self.max_rate, self.margin = max_rate, margin
        self.future_ns = future_ns
        self.last_valid: float | None = None
        self.last_valid_ns = 0
        self.invalid_run = 0
        self.invalid_total = 0

    def reset(self) -> None:
        self.last_valid, self.invalid_run = None, 0

    def max_step(self, t_ns: int) -> float:
        """The largest plausible move from the last valid sample to one stamped ``t_ns``."""
        if math.isinf(self.max_rate):
            return math.inf  # (inf * 0 would be NaN)
        return self.max_rate * max(t_ns - self.last_valid_ns, 0) / 1e9 + self.margin

    def valid(self, y: float, t_ns: int, stamp_ns: int | None = None) -> bool:
        """Whether the sample ``y`` received at ``t_ns`` (stamped ``stamp_ns``, default
        ``t_ns``) passes; changes nothing."""
        if not (math.isfinite(y) and abs(y) <= self.angle_limit):
            return False
        if stamp_ns is not None and stamp_ns - t_ns > self.future_ns:
            return False
        return self.last_valid is None or abs(y - self.last_valid) <= self.max_step(t_ns)

    def passes(self, y: np.ndarray, t_ns: np.ndarray) -> int:
        """Block form of :meth:`check`: how many leading samples (stamped ``t_ns``, int64 ns)
        it would accept as they are, each against the one before (the first against the last
        valid sample), without changing any state; :meth:`accepted` then commits them."""
        ok = np.isfinite(y) & (np.abs(y) <= self.angle_limit)
        if self.last_valid is None:
            prev_y, prev_t, first = y[:-1], t_ns[:-1], 1  # the first sample has no rate bound
        else:
            prev_y = np.concatenate(([self.last_valid], y[:-1]))
            prev_t = np.concatenate(([self.last_valid_ns], t_ns[:-1]))
            first = 0
        if not math.isinf(self.max_rate) and y.size > first:
            dt = np.maximum(t_ns[first:] - prev_t, 0).astype(np.float64)
            bound = self.max_rate * dt / 1e9 + self.margin  # :meth:`max_step`, element-wise
            ok[first:] &= np.abs(y[first:] - prev_y) <= bound
        return _leading(ok)

    def accepted(self, y_last: float, t_last_ns: int) -> None:
        """Commit a block that :meth:`passes` accepted."""
        self.last_valid, self.last_valid_ns, self.invalid_run = float(y_last), int(t_last_ns), 0

    def check(self, y: float, t_ns: int, stamp_ns: int | None = None) -> float | None:
        """The value to use for the sample received at ``t_ns`` [ns, receiving clock] and
        stamped ``stamp_ns`` (default ``t_ns``), or None when no valid value may be used any
        more."""
        if self.valid(y, t_ns, stamp_ns):
            self.last_valid, self.last_valid_ns, self.invalid_run = y, t_ns, 0
            return y
        self.invalid_run += 1
        self.invalid_total += 1
        if self.last_valid is None or self.invalid_run > self.hold_ticks:
            return None
        return self.last_valid

    def describe(self, y: float, t_ns: int, stamp_ns: int | None = None) -> str:
        if not math.isfinite(y):
            kind = "not finite"
        elif abs(y) > self.angle_limit:
            kind = f"outside +-{self.angle_limit:g} rad"
        elif stamp_ns is not None and stamp_ns - t_ns > self.future_ns:
            kind = f"stamped {(stamp_ns - t_ns) / 1e6:.4g} ms ahead of its arrival"
        else:
            jump = abs(y - (self.last_valid or 0.0))
            kind = (
                f"{jump:.4g} rad from the last valid sample (plausible {self.max_step(t_ns):.4g})"
            )
        return (
            f"measured angle {y!r} {kind} for {self.invalid_run} ticks "
            f"(hold limit {self.hold_ticks})"
        )


@dataclass
class Fault:
    """A latched fault: what, and when (tick and run-clock time [ns])."""

    code: str
    message: str
    tick: int
    stamp_ns: int


class FaultLatch:
    """The first fault is kept, with its time, until :meth:`reset`; later ones are counted."""

    def __init__(self) -> None:
        self.fault: Fault | None = None
        self.trips = 0

    def __bool__(self) -> bool:
        return self.fault is not None

    def trip(self, code: str, message: str, tick: int, stamp_ns: int) -> bool:
        """Latch a fault; returns True if this call latched it (the first since reset)."""
        self.trips += 1
        if self.fault is None:
            self.fault = Fault(code, message, tick, stamp_ns)
            return True
        return False

    def reset(self) -> Fault | None:
        fault, self.fault = self.fault, None
        return fault


class SaturationWatch:
    """True once the raw command has been at or beyond ``limit`` for more than ``max_ticks``
    consecutive ticks (never when ``limit`` is infinite)."""

    def __init__(self, limit: float, max_ticks: int) -> None:
        self.limit, self.max_ticks = limit, max_ticks
        self.run = 0

    def reset(self) -> None:
        self.run = 0

    def passes(self, u: np.ndarray) -> int:
        """Block form: how many leading commands stay below the limit (each one resets the
        run, so none can trip)."""
        return u.size if math.isinf(self.limit) else _leading(np.abs(u) < self.limit)

    def __call__(self, u: float) -> bool:
        if math.isfinite(self.limit) and abs(u) >= self.limit:
            self.run += 1
        else:
            self.run = 0
        return self.run > self.max_ticks


#: The law's estimates are checked for divergence every this many ticks (u: every tick).
ESTIMATE_CHECK_EVERY = 10


class ControllerSafety:
    """The controller's per-tick supervision around a law (spec: never output a bad number).

    Each tick: the measurement guard, the law, a divergence check (non-finite output every tick;
    an estimate that was finite at the first tick turning non-finite, every
    ``ESTIMATE_CHECK_EVERY`` ticks), the saturation watch and the limiter. Any fault latches
    and the output is 0 V until :meth:`reset`. Section keys: ``safety.*`` of the controller
    (see the schema).
    """

    def __init__(self, section: Mapping[str, Any], period: float) -> None:
        self.period = period
        self.latch = FaultLatch()
        self.guard = MeasurementGuard(1.0, 0)
        self.limiter = CommandLimiter(math.inf, math.inf, period)
        self.saturation = SaturationWatch(math.inf, 0)
        self.defined: np.ndarray | None = None
        self.ticks = 0
        self.configure(section)

    def configure(self, section: Mapping[str, Any]) -> None:
        """Apply (validated) ``safety.*`` values; counters and the latch are kept."""
        self.guard.angle_limit = float(section["safety.angle_limit"])
        self.guard.hold_ticks = int(section["safety.hold_ticks"])
        self.guard.max_rate = float(section["safety.max_rate"])
        self.guard.margin = float(section["safety.rate_margin"])
        self.guard.future_ns = round(float(section.get("safety.stamp_tolerance", 0.0)) * 1e9)
        self.limiter.configure(
            float(section["safety.voltage_limit"]), float(section["safety.slew_limit"]), self.period
        )
        self.saturation.limit = float(section["safety.voltage_limit"])
        self.saturation.max_ticks = int(
            round(float(section["safety.saturation_time"]) / self.period)
        )

    def restart(self) -> None:
        """Forget every history (held sample, slew state, saturation run, estimate set); a
        latched fault stays."""
        self.guard.reset()
        self.limiter.reset()
        self.saturation.reset()
        self.defined = None

    def reset(self) -> Fault | None:
        """:meth:`restart` and clear the fault; returns the fault that was latched."""
        self.restart()
        return self.latch.reset()

    def trip(self, code: str, message: str, tick: int, stamp_ns: int) -> bool:
        return self.latch.trip(code, message, tick, stamp_ns)

    def step(
        self,
        tick: int,
        stamp_ns: int,
        y: float,
        law: Callable[[float], float],
        estimates: np.ndarray,
        send: bool = True,
        sample_ns: int | None = None,
        pump_follows: bool = True,
        received_ns: int | None = None,
    ) -> float:
        """The voltage to send this tick; ``law(y)`` is called only with a valid measurement.

        ``sample_ns``: the stamp of the sample ``y`` (default ``stamp_ns``, as in lockstep; in
        wall-clock mode the newest sample is older than the tick). ``received_ns``: when it
        arrived, on this node's clock (default: its stamp, the lockstep tick); the measurement
        guard judges the rate on this clock and refuses a stamp ahead of it beyond
        ``safety.stamp_tolerance`` (:class:`MeasurementGuard`). ``send=False``: a period
        whose output is not sent (the wall-clock catch-up re-runs the law over missed
        periods): every check runs, the limiter's state is left alone (it follows what the
        pump got). ``pump_follows=False``: the actuator side says it is disarmed, so a command
        pinned at the limit means nothing (a law winding up against a pump that does not
        move); the saturation watch is reset instead of tripping."""
        if self.latch:
            return 0.0
        sample = stamp_ns if sample_ns is None else sample_ns
        t_ns = sample if received_ns is None else received_ns
        y_use = self.guard.check(y, t_ns, sample)
        if y_use is None:
            self.trip("measurement", self.guard.describe(y, t_ns, sample), tick, stamp_ns)
            return 0.0
        u = law(y_use)
        if self.defined is None:  # the estimates this law has (the others stay NaN)
            self.defined = np.flatnonzero(np.isfinite(estimates))
        self.ticks += 1
        bad = None
        if not math.isfinite(u):
            bad = "u"
        elif self.ticks % ESTIMATE_CHECK_EVERY == 0 and not math.isfinite(
            estimates.take(self.defined).sum()  # NaN or inf anywhere (or overflow) -> not finite
        ):
            bad = "an estimate"
        if bad is not None:
            message = f"the law diverged: {bad} is not finite (u = {u!r})"
            self.trip("divergence", message, tick, stamp_ns)
            return 0.0
        if not pump_follows:
            self.saturation.reset()
        elif self.saturation(u):
            self.trip(
                "saturation",
                f"command pinned at the {self.saturation.limit:g} V limit for more than "
                f"{self.saturation.max_ticks * self.period:g} s (u = {u:.4g} V)",
                tick,
                stamp_ns,
            )
            return 0.0
        return self.limiter(u) if send else u

    def passes(self, y: np.ndarray, t_ns: np.ndarray, u: np.ndarray, estimates: np.ndarray) -> int:
        """Block form of :meth:`step` for a law that already ran (a simulator's compiled
        lockstep block, :meth:`ehs_control.driver.interface.ActuatorDriver.run_block`): how
        many leading ticks :meth:`step` would have passed through untouched, with the pump
        following, every sample valid as it is, the law's ``u`` sent unchanged, nothing
        tripped. ``estimates``: the read-out after each tick (rows). Stricter than the
        per-tick checks where that is simpler (every estimate finite and below 1e300 at every
        tick, so the sum the per-tick check takes, of a few dozen of them, is finite); a tick
        beyond the count then runs through
        :meth:`step` itself. Changes no state; :meth:`passed` commits."""
        if self.latch or self.defined is None or not u.size:
            return 0
        est = estimates[:, self.defined]
        sane = np.isfinite(u) & np.all(np.abs(est) < 1e300, axis=1)  # (NaN compares False)
        return min(
            _leading(sane),
            self.guard.passes(y, t_ns),
            self.saturation.passes(u),
            self.limiter.passes(u),
        )

    def passed(self, n: int, y_last: float, t_last_ns: int, u_last: float) -> None:
        """Commit ``n`` ticks that :meth:`passes` accepted (their last sample and command)."""
        self.ticks += n
        self.guard.accepted(y_last, t_last_ns)
        self.saturation.reset()
        self.limiter.passed(u_last)


def _leading(ok: np.ndarray) -> int:
    """How many leading entries of the boolean array ``ok`` are True."""
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if bad.size else int(ok.size)


class DriverSafety:
    """The actuator side's gate between the command it receives and the voltage it applies.

    Applied voltage is 0 V unless armed, not e-stopped, not blocked (a second command
    publisher), the driver reports no fault, the sensor is plausible, and a fresh, finite
    command is in force; then it is the command through the limiter. A non-finite command or a
    command timeout disarms (re-arming is required). The sensor check (:class:`MotionCheck`,
    fed by :meth:`observe`) latches a fault until :meth:`reset_sensor_fault`. Times are
    integer ns of the caller's clock. ``delay``: how late the driver's samples may be [s]
    (:attr:`ehs_control.driver.interface.ActuatorDriver.sample_delay`).
    """

    def __init__(self, section: Mapping[str, Any], period: float, delay: float = 0.0) -> None:
        self.period = period
        self.limiter = CommandLimiter(math.inf, math.inf, period)
        self.motion = MotionCheck(section, period, delay)
        #: a latched sensor fault (:meth:`observe`), None = plausible
        self.sensor_fault: str | None = None
        #: the voltage :meth:`output` gave last [V]
        self.applied = 0.0
        self.configure(section)
        self.armed = False
        self.estop = False
        self.blocked: str | None = None
        #: the driver's fault (``ActuatorDriver.fault``), None = healthy
        self.fault: str | None = None
        self.disarm_reason = "starting disarmed"
        self.u = 0.0
        self.command_ns: int | None = None
        self.armed_ns = 0
        #: the watchdog counts from here: arming, or the first tick if that comes later
        self.watch_ns = 0
        self.counters = {
            "nan_commands": 0,
            "timeouts": 0,
            "disarms": 0,
            "arms": 0,
            "sensor_faults": 0,
        }
        if section["safety.arm_on_start"]:
            self.arm(0)

    def configure(self, section: Mapping[str, Any]) -> None:
        self.limiter.configure(
            float(section["safety.voltage_limit"]), float(section["safety.slew_limit"]), self.period
        )
        self.timeout_ns = int(round(float(section["safety.command_timeout"]) * 1e9))
        self.motion.configure(section)

    def arm(self, now_ns: int) -> tuple[bool, str]:
        """Arm (the ~/arm service). Refused while e-stopped or blocked."""
        if self.estop:
            return False, "e-stop is engaged: release it first"
        if self.blocked:
            return False, f"refusing to arm: {self.blocked}"
        if self.fault:
            return False, f"refusing to arm: driver fault: {self.fault} (reset it: ~/reset)"
        if self.sensor_fault:
            why = self.sensor_fault
            return False, f"refusing to arm: sensor fault: {why} (reset it: ~/reset)"
        self.motion.reset()
        self.armed, self.armed_ns, self.command_ns = True, now_ns, None
        self.watch_ns = now_ns
        self.limiter.reset()
        self.counters["arms"] += 1
        self.disarm_reason = ""
        return True, "armed: following commands newer than now"

    def start(self, now_ns: int) -> None:
        """The driver's first tick: an arming before it is watched from now on."""
        self.watch_ns = max(self.watch_ns, now_ns)

    def disarm(self, reason: str) -> None:
        if self.armed:
            self.counters["disarms"] += 1
        self.armed, self.disarm_reason = False, reason
        self.limiter.reset()

    def set_estop(self, engaged: bool) -> None:
        self.estop = engaged
        if engaged:
            self.disarm("e-stop")

    def set_blocked(self, why: str | None) -> None:
        """A reason not to follow any command (None = resolved; re-arming is still needed)."""
        if why and not self.blocked:
            self.disarm(why)
        self.blocked = why

    def set_fault(self, why: str | None) -> None:
        """The driver's fault, polled every tick (None or '' = none; re-arming is needed
        after one)."""
        why = why or None
        if why and why != self.fault:
            self.disarm(f"driver fault: {why}")
        self.fault = why

    @property
    def follows(self) -> bool:
        """Armed, and nothing stops the pump from following commands."""
        return self.armed and not (self.estop or self.blocked or self.fault or self.sensor_fault)

    def command(self, u: float, now_ns: int) -> None:
        """A command arrived at ``now_ns``."""
        if not math.isfinite(u):
            self.counters["nan_commands"] += 1
            self.disarm(f"non-finite command {u!r}")
            return
        self.u, self.command_ns = u, now_ns

    def observe(self, y: float | None, t_ns: int) -> str | None:
        """The driver's sample of this tick (before :meth:`output`): the sensor check; an
        implausible one latches the sensor fault and disarms. Returns the fault if this call
        latched it."""
        if not self.follows:
            if self.motion.last_ns is not None:
                self.motion.reset()
            return None
        why = self.motion(y, t_ns, self.applied)
        if why is None:
            return None
        self.sensor_fault = why
        self.counters["sensor_faults"] += 1
        self.disarm(f"sensor fault: {why}")
        return why

    def reset_sensor_fault(self) -> str:
        """Clear a latched sensor fault (``~/reset``); re-arming is still needed."""
        why, self.sensor_fault = self.sensor_fault, None
        return f"cleared sensor fault: {why}" if why else ""

    def output(self, now_ns: int, check_age: bool = True) -> float:
        """The voltage to apply now [V]."""
        self.applied = self._output(now_ns, check_age)
        return self.applied

    def _output(self, now_ns: int, check_age: bool) -> float:
        if not self.follows:
            return 0.0
        if self.command_ns is None or self.command_ns < self.armed_ns:
            if check_age and now_ns - self.watch_ns > self.timeout_ns:
                self.timed_out("no command since arming")
            return 0.0
        if check_age and now_ns - self.command_ns > self.timeout_ns:
            self.timed_out(f"no command for {(now_ns - self.command_ns) / 1e6:.1f} ms")
            return 0.0
        return self.limiter(self.u)

    def passes(self, u: np.ndarray, y: np.ndarray, t_ns: np.ndarray) -> int:
        """Block form of :meth:`observe`, :meth:`command` then :meth:`output` (age
        unchecked, as in lockstep) for samples ``y`` at ``t_ns`` answered by ``u``: how many
        leading ticks would pass unchanged. Changes no state; :meth:`passed` commits."""
        if not self.follows:
            return 0
        return min(self.limiter.passes(u), self.motion.passes(y, t_ns, u, self.applied))

    def passed(self, u: np.ndarray, y: np.ndarray, t_ns: np.ndarray, now_ns: int) -> None:
        """Commit a block that :meth:`passes` accepted: its last command is in force."""
        self.motion.passed(y, t_ns, u, self.applied)
        self.u, self.command_ns = float(u[-1]), now_ns
        self.limiter.passed(float(u[-1]))
        self.applied = float(u[-1])

    def timed_out(self, why: str) -> None:
        self.counters["timeouts"] += 1
        self.disarm(f"command timeout: {why}")

    @property
    def state(self) -> str:
        if self.estop:
            return "estop"
        if self.fault or self.sensor_fault:
            return "fault"
        if self.blocked:
            return "blocked"
        return "armed" if self.armed else "disarmed"


#: The motion check's window has a point every this long [s] (cost: every sample only adds
#: to two integrals; a point is checked).
MOTION_POINT_S = 5e-4


class MotionCheck:
    """Sensor plausibility on the actuator side: the measured motion against the motion the
    applied voltage gives, over a sliding window (a frozen, mis-scaled or reversed encoder).

    Nominal model (spec section 1, paper eqs. 1-3): the pump's flow Dp kp u fills the actuator
    (A w) but for what leaks (Ct dP) and what compresses the oil, and the pressure carries the
    torques, A dP = J w' + b1 w + b2 tanh(kc w) + tau_ext. Over a window of length T ending
    now, with the measured displacement D = y(t) - y(t - T) and the commanded one
    C = g int u dt (g = ``speed_per_volt`` = Dp kp / A), the residual r = C - D is therefore

        r = c D + (Ct / A^2) int (b2 tanh(kc w) + tau_ext) dt + (inertia, compression),

    with c = Ct b1 / A^2 in [0, ``leak_ratio``] (no leakage up to the nominal leakage) and the
    integral bounded by ``hold_speed`` T (the speed leakage swallows under the largest torque,
    the actuator still). So a sane sensor keeps

        -E + c_max min(D, 0) - lag <= r <= E + c_max max(D, 0) + lag,   E = hold_speed T + slack,

    where ``lag`` = g int |u| dt over the sample's possible delay at both ends of the window.
    A frozen encoder (D = 0) leaves it once the mean |u| exceeds about hold_speed / g (143 V at
    the defaults), a scale too small or a reversed one sooner. Pure: the caller gives each
    sample's time and the voltage applied since the one before.
    """

    def __init__(self, section: Mapping[str, Any], period: float, delay: float = 0.0) -> None:
        self.period, self.delay = period, delay
        #: the window's points are every this many samples (one per ``MOTION_POINT_S``)
        self.stride = max(round(MOTION_POINT_S / period), 1)
        self.configure(section)

    def configure(self, section: Mapping[str, Any]) -> None:
        """Apply ``safety.motion.*``; the window starts again."""
        self.window = float(section["safety.motion.window"])
        self.g = float(section["safety.motion.speed_per_volt"])
        self.hold_speed = float(section["safety.motion.hold_speed"])
        self.leak_ratio = float(section["safety.motion.leak_ratio"])
        self.slack = float(section["safety.motion.slack"])
        self.on = self.window > 0.0
        self.g_ns = self.g * 1e-9  # [rad/V/ns]
        #: faster than this between points is a glitch, not motion [rad/ns]: twice the
        #: no-load speed at the voltage limit (a glitch is the controller's guard's to judge)
        self.glitch_ns = 2.0 * self.g_ns * float(section["safety.voltage_limit"])
        lag = float(section["safety.motion.lag"]) + self.delay
        step = self.stride * self.period
        self.n = max(round(self.window / step), 1)  # points per window
        self.n_lag = math.ceil(lag / step - 1e-9)  # points the lag spans (rounded up)
        self.size = self.n + self.n_lag + 1
        self.reset()

    def reset(self) -> None:
        """Forget the window (arming, a disarm: the pump did not follow meanwhile)."""
        self.t = [0] * self.size  # the points' sample times [ns]
        self.y = [0.0] * self.size  # measured angle [rad]
        self.c = [0.0] * self.size  # commanded displacement so far, g int u dt [rad]
        self.a = [0.0] * self.size  # g int |u| dt [rad]
        self.count = 0  # points taken
        self.samples = 0  # finite samples seen
        self.glitches = 0  # consecutive candidate points skipped as glitches
        self.last_ns: int | None = None
        self.c_now = self.a_now = 0.0

    @property
    def enabled(self) -> bool:
        return self.window > 0.0

    def __call__(self, y: float | None, t_ns: int, u: float) -> str | None:
        """The sample ``y`` [rad] at ``t_ns``, ``u`` [V] applied since the previous call:
        why the sensor is implausible, or None. Every ``stride``-th finite sample is a point
        of the window and is checked."""
        if not self.on:
            return None
        last, self.last_ns = self.last_ns, t_ns
        if last is not None:
            dt = (t_ns - last) * self.g_ns
            self.c_now += u * dt
            self.a_now += abs(u) * dt
        if y is None or not math.isfinite(y):
            return None  # (the controller's measurement guard judges it)
        self.samples += 1
        if self.samples % self.stride or self._glitch(y, t_ns):
            return None
        i = self.count % self.size
        self.t[i], self.y[i], self.c[i], self.a[i] = t_ns, y, self.c_now, self.a_now
        self.count += 1
        if self.count < self.size:
            return None
        s, e = self.size, self.count - 1
        j = (e - self.n) % s  # the window's start
        a = self.a
        lag = a[i] - a[(e - self.n_lag) % s] + a[j] - a[(j - self.n_lag) % s]
        d = y - self.y[j]
        r = self.c_now - self.c[j] - d
        bound = self.hold_speed * (t_ns - self.t[j]) * 1e-9 + self.slack + lag
        if -bound + self.leak_ratio * min(d, 0.0) <= r <= bound + self.leak_ratio * max(d, 0.0):
            return None
        ms = (t_ns - self.t[j]) / 1e6
        return (
            f"the angle moved {d:+.4f} rad in {ms:.0f} ms where the applied voltage moves it "
            f"{r + d:+.4f} rad (plausible within {bound:.4f} rad + {self.leak_ratio:g} of the "
            "motion): encoder frozen, mis-scaled or reversed?"
        )

    def _glitch(self, y: float, t_ns: int) -> bool:
        """A point that jumps from the last one faster than the pump can move the actuator is
        skipped (a glitch: the controller's measurement guard judges it); after a window's
        worth of them in a row the window starts again at the new level."""
        if not self.count:
            return False
        last = (self.count - 1) % self.size
        if abs(y - self.y[last]) <= self.glitch_ns * (t_ns - self.t[last]) + self.slack:
            self.glitches = 0
            return False
        self.glitches += 1
        if self.glitches < self.n:
            return True
        c_now, a_now, samples = self.c_now, self.a_now, self.samples
        self.reset()
        self.c_now, self.a_now, self.samples, self.last_ns = c_now, a_now, samples, t_ns
        return False

    def passes(self, y: np.ndarray, t_ns: np.ndarray, u: np.ndarray, u_before: float) -> int:
        """Block form of :meth:`__call__` (tick i: sample ``y[i]`` at ``t_ns[i]``, then ``u[i]``
        applied): how many leading samples it accepts, without changing any state;
        :meth:`passed` then commits them. A glitch ends the block before it (the per-tick
        form then skips it)."""
        if not self.enabled or not y.size:
            return int(y.size)
        where, t_all, y_all, c_all, a_all = self._points(y, t_ns, u, u_before)
        h = t_all.size - where.size  # the history's length
        if self.count and (self.glitches or where.size):
            # glitches: a jump from the point before faster than the pump moves the actuator
            jump = np.abs(np.diff(y_all[h - 1 :]))
            fast = jump > self.glitch_ns * np.diff(t_all[h - 1 :]) + self.slack
            if self.glitches or fast.any():
                return int(where[np.flatnonzero(fast)[0]]) if fast.any() else 0
        idx = np.arange(h, t_all.size)
        full = self.count + idx - h + 1 >= self.size  # the window is complete there
        k, j = idx[full], idx[full] - self.n
        lag = a_all[k] - a_all[k - self.n_lag] + a_all[j] - a_all[j - self.n_lag]
        d = y_all[k] - y_all[j]
        r = c_all[k] - c_all[j] - d
        bound = self.hold_speed * (t_all[k] - t_all[j]) * 1e-9 + self.slack + lag
        bad = (r < -bound + self.leak_ratio * np.minimum(d, 0.0)) | (
            r > bound + self.leak_ratio * np.maximum(d, 0.0)
        )
        if not bad.any():
            return int(y.size)
        return int(where[full][np.flatnonzero(bad)[0]])

    def passed(self, y: np.ndarray, t_ns: np.ndarray, u: np.ndarray, u_before: float) -> None:
        """Commit a block that :meth:`passes` accepted (the same arrays)."""
        if not self.enabled or not y.size:
            return
        c, a = self._integrals(t_ns, u, u_before)
        where, t_all, y_all, c_all, a_all = self._points(y, t_ns, u, u_before)
        for q in range(t_all.size - where.size, t_all.size):
            i = self.count % self.size
            self.t[i], self.y[i] = int(t_all[q]), float(y_all[q])
            self.c[i], self.a[i] = float(c_all[q]), float(a_all[q])
            self.count += 1
        self.samples += int(np.count_nonzero(np.isfinite(y)))
        self.last_ns = int(t_ns[-1])
        self.c_now, self.a_now = float(c[-1]), float(a[-1])
        # (u[-1] is applied after the last sample: the next call integrates it)

    def _integrals(
        self, t_ns: np.ndarray, u: np.ndarray, u_before: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """g int u dt and g int |u| dt at each of the block's samples."""
        prev_ns = self.last_ns if self.last_ns is not None else int(t_ns[0])
        dt = np.diff(t_ns, prepend=prev_ns) * 1e-9 * self.g
        u_prev = np.concatenate(([u_before], u[:-1]))
        return self.c_now + np.cumsum(u_prev * dt), self.a_now + np.cumsum(np.abs(u_prev) * dt)

    def _points(
        self, y: np.ndarray, t_ns: np.ndarray, u: np.ndarray, u_before: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The block's samples that are points (their indices), and the window's history
        (oldest first) followed by those points: times, angles, both integrals."""
        c, a = self._integrals(t_ns, u, u_before)
        finite = np.isfinite(y)
        where = np.flatnonzero(finite & ((self.samples + np.cumsum(finite)) % self.stride == 0))
        m = min(self.count, self.size)
        order = [(self.count - m + q) % self.size for q in range(m)]
        return (
            where,
            np.concatenate((np.array([self.t[q] for q in order], dtype=np.int64), t_ns[where])),
            np.concatenate(([self.y[q] for q in order], y[where])),
            np.concatenate(([self.c[q] for q in order], c[where])),
            np.concatenate(([self.a[q] for q in order], a[where])),
        )


#: A late wake-up: at most this many missed periods are caught up by the law (0.2 s at 10 kHz,
#: about 1-2 us each, compiled); older ones are skipped (counted by the callers).
MAX_CATCH_UP = 2000


def supervised_catch_up(
    safety: ControllerSafety,
    controller: Any,
    reference_at: Callable[[int], np.ndarray],
    k: int,
    missed: int,
    y_now: float,
    ns_now: int,
    u_held: float,
    max_steps: int = MAX_CATCH_UP,
    truth: np.ndarray | None = None,
    stamp_ns: int | None = None,
) -> int:
    """Run the law over the ``missed`` periods from tick ``k`` on (a late wake-up); returns the
    number of periods re-run.

    The observers integrate with a fixed step h; skipping periods would let their time run slow
    against the plant's. The missed periods are run by the compiled
    :meth:`ehs_control.core.laws.Controller.catch_up` (as in the offline engine): the law runs,
    but its observers advance with ``u_held``, the voltage the pump held, not the one the law
    would have sent, at angles interpolated between the last angle the law used (the measurement
    guard's last valid sample) and the newest sample ``y_now`` (received at ``ns_now``, on the
    receiving clock; ``stamp_ns``: its own stamp, checked against ``ns_now``). The newest sample
    is checked first (:meth:`MeasurementGuard.valid`: in range and within the rate bound over
    the whole elapsed time); the angles in between then are too, by construction. Without a
    previous angle (start, restart) the newest one is held; with an invalid newest sample
    nothing is run (the period that follows rejects it and holds). Up to ``max_steps`` periods
    are re-run: the last ones before the period that runs next, so the angle path stays
    continuous into it. The estimates are then checked for divergence (a fault latches as in
    :meth:`ControllerSafety.step`). ``truth``: the plant's true state now (simulation; C0 needs
    it, and uses it for every missed period, as the offline engine's catch-up does). Used by the
    controller node's wall-clock loop and by the in-process executive.
    """
    if safety.latch or missed <= 0:
        return 0
    guard = safety.guard
    if not (math.isfinite(y_now) and abs(y_now) <= guard.angle_limit):
        return 0
    if stamp_ns is not None and stamp_ns - ns_now > guard.future_ns:
        return 0
    y_prev = guard.last_valid
    if y_prev is None:
        y_prev = y_now  # nothing to interpolate from: hold the newest angle
    elif not guard.valid(y_now, ns_now, stamp_ns):
        return 0
    n = min(missed, max_steps)
    first = missed - n  # skipped periods: start the line where they end
    y_start = y_prev + first / (missed + 1) * (y_now - y_prev)
    refs = np.array([reference_at(j) for j in range(k + first, k + missed)])
    controller.catch_up(y_start, y_now, refs, u_held, truth)
    est = controller.estimates
    defined = safety.defined if safety.defined is not None else np.flatnonzero(np.isfinite(est))
    if not math.isfinite(est.take(defined).sum()):
        safety.trip(
            "divergence",
            f"the law diverged while catching up {n} missed periods: an estimate is not finite",
            k + missed - 1,
            ns_now,
        )
    return n
