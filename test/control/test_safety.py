"""The pure safety logic: limits, measurement guard, fault latch, controller and driver gates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_control.core.params import defaults
from ehs_control.core.safety import (
    CommandLimiter,
    ControllerSafety,
    DriverSafety,
    MeasurementGuard,
    MotionCheck,
    SaturationWatch,
)

H = 1e-4
H_NS = 100_000
MS = 1_000_000


def test_limiter_clamps_and_slews_from_its_last_output() -> None:
    lim = CommandLimiter(10.0, 1e4, H)  # 1 V per period
    assert [lim(100.0) for _ in range(3)] == [1.0, 2.0, 3.0]
    out = [lim(100.0) for _ in range(20)]
    assert out[-1] == 10.0 and max(out) == 10.0
    assert lim(-100.0) == 9.0  # slews down, one volt per period
    for bad in (math.nan, math.inf, -math.inf):
        assert math.isfinite(lim(bad))
    off = CommandLimiter(math.inf, math.inf, H)
    assert off(305.4783) == 305.4783 and not off.active  # the paper's runs pass unchanged
    with pytest.raises(ValueError):
        CommandLimiter(0.0, 1.0, H)


def test_guard_holds_the_last_valid_sample_for_a_bounded_number_of_ticks() -> None:
    g = MeasurementGuard(1.2, 3)
    assert g.check(math.nan, 0) is None  # nothing valid yet: no value to hold
    assert g.check(0.5, 0) == 0.5
    assert [g.check(v, 0) for v in (math.nan, 2.0, -math.inf)] == [0.5, 0.5, 0.5]
    assert g.check(math.nan, 0) is None  # the fourth invalid tick in a row
    assert "not finite for 4 ticks" in g.describe(math.nan, 0)
    assert g.check(0.1, 0) == 0.1 and g.invalid_run == 0 and g.invalid_total == 5
    assert g.check(1.2, 0) == 1.2 and g.check(-1.2000001, 0) == 1.2


def test_guard_rejects_moves_faster_than_the_plant_can_make() -> None:
    us = 1000  # ns
    g = MeasurementGuard(1.2, 10, max_rate=50.0, margin=0.01)
    assert g.check(0.0, 0) == 0.0
    # 50 rad/s for 100 us is 5 mrad, plus the 10 mrad margin: 15 mrad is the bound
    assert g.check(0.0149, 100 * us) == 0.0149
    assert g.check(0.0149 + 0.0151, 200 * us) == 0.0149  # 15.1 mrad in 100 us: held
    assert "plausible 0.015" in g.describe(0.03, 200 * us)
    assert g.check(0.8, 300 * us) == 0.0149  # an in-range spoof is as invalid as 1e6 rad
    # the bound follows the samples' stamps: 0.1 rad is plausible 10 ms later
    assert g.check(0.1149, 10_100 * us) == 0.1149 and g.invalid_run == 0


def test_saturation_watch_counts_consecutive_ticks_at_the_limit() -> None:
    w = SaturationWatch(24.0, 2)
    assert [w(30.0), w(-24.0), w(25.0)] == [False, False, True]
    assert not w(23.9) and not SaturationWatch(math.inf, 0)(1e9)


def _controller_safety(**over: float) -> ControllerSafety:
    section = dict(defaults()["controller"])
    section.update({f"safety.{k}": v for k, v in over.items()})
    return ControllerSafety(section, H)


def test_controller_safety_latches_the_first_fault_and_outputs_zero_until_reset() -> None:
    s = _controller_safety(hold_ticks=2)
    est = np.array([0.0, np.nan, 1.0])
    calls: list[float] = []

    def law(y: float) -> float:
        calls.append(y)
        return 5.0

    assert s.step(0, 0, 0.1, law, est) == 5.0
    assert s.step(1, 1, math.nan, law, est) == 5.0 and calls[-1] == 0.1  # held
    assert s.step(2, 2, math.nan, law, est) == 5.0
    assert s.step(3, 3, math.nan, law, est) == 0.0  # hold exhausted: fault
    assert s.latch.fault.code == "measurement" and s.latch.fault.tick == 3
    n = len(calls)
    assert s.step(4, 4, 0.1, law, est) == 0.0 and len(calls) == n  # latched: law not called
    assert s.reset().code == "measurement" and not s.latch
    assert s.step(5, 5, 0.1, law, est) == 5.0
    assert all(math.isfinite(y) for y in calls)  # the law never saw a bad sample


def test_controller_safety_catches_divergence_and_pinned_commands() -> None:
    s = _controller_safety()
    est = np.array([0.0, np.nan, 1.0])
    assert s.step(0, 0, 0.0, lambda y: 1.0, est) == 1.0
    est[2] = np.inf  # an estimate that was finite at the first tick: caught within 10 ticks
    outs = [s.step(k, 0, 0.0, lambda y: 1.0, est) for k in range(1, 11)]
    assert outs[-1] == 0.0 and outs.count(1.0) <= 9 and s.latch.fault.code == "divergence"
    s.reset()
    assert s.step(0, 0, 0.0, lambda y: math.nan, est) == 0.0 and "u = nan" in s.latch.fault.message
    s = _controller_safety(voltage_limit=24.0, saturation_time=3 * H)
    outs = [s.step(k, k, 0.0, lambda y: 300.0, np.zeros(2)) for k in range(5)]
    assert outs == [24.0, 24.0, 24.0, 0.0, 0.0] and s.latch.fault.code == "saturation"
    # while the pump does not follow (driver disarmed) a law winding up is no fault ...
    s = _controller_safety(voltage_limit=24.0, saturation_time=3 * H)
    est = np.zeros(2)
    outs = [s.step(k, k, 0.0, lambda y: 300.0, est, pump_follows=False) for k in range(10)]
    assert outs == [24.0] * 10 and not s.latch
    # ... and the watch starts afresh when it follows again
    outs = [s.step(k, k, 0.0, lambda y: 300.0, est) for k in range(10, 14)]
    assert outs == [24.0, 24.0, 24.0, 0.0] and s.latch.fault.code == "saturation"


def _driver(**over) -> DriverSafety:
    section = dict(defaults()["plant"])
    section.update({f"safety.{k}": v for k, v in over.items()})
    return DriverSafety(section, H)


def test_driver_starts_disarmed_and_follows_only_fresh_commands_once_armed() -> None:
    d = _driver(command_timeout=0.01)
    d.command(5.0, 0)
    assert d.output(1) == 0.0 and d.state == "disarmed"
    assert d.arm(2 * MS) == (True, "armed: following commands newer than now")
    assert d.output(3 * MS) == 0.0  # the command from before arming is not followed
    d.command(5.0, 4 * MS)
    assert d.output(5 * MS) == 5.0
    assert d.output(15 * MS) == 0.0 and not d.armed and "command timeout" in d.disarm_reason
    d.command(5.0, 16 * MS)
    assert d.output(16 * MS) == 0.0  # stays safe until re-armed


def test_driver_nan_estop_and_second_publisher() -> None:
    d = _driver(voltage_limit=24.0)
    d.arm(0)
    d.command(100.0, 1)
    assert d.output(2) == 24.0
    d.command(math.nan, 3)
    assert d.output(4) == 0.0 and not d.armed and d.counters["nan_commands"] == 1
    d.arm(5)
    d.set_estop(True)
    assert d.output(6) == 0.0 and d.arm(7)[0] is False and d.state == "estop"
    d.set_estop(False)
    assert d.arm(8)[0]
    d.set_blocked("2 publishers on /ehs/pump_voltage")
    assert not d.armed and d.arm(9) == (False, "refusing to arm: 2 publishers on /ehs/pump_voltage")
    d.set_blocked(None)
    assert d.state == "disarmed" and d.arm(10)[0]
    assert _driver(arm_on_start=True).armed


# -- block forms (compiled lockstep blocks): each against its own per-tick form ---------------
def _scalar_controller_run(s: ControllerSafety, y, t, u, est) -> int:
    """Ticks the per-tick :meth:`ControllerSafety.step` passes untouched (reference count)."""
    work = np.zeros(est.shape[1])
    for i in range(len(u)):
        seen: list[float] = []
        work[:] = est[i]

        def law(y_ok: float, i: int = i, seen: list[float] = seen) -> float:
            seen.append(y_ok)
            return float(u[i])

        out = s.step(i, int(t[i]), float(y[i]), law, work)
        if s.latch or seen != [y[i]] or out != u[i]:
            return i
    return len(u)


@pytest.mark.parametrize("seed", range(40))
def test_block_forms_pass_exactly_what_the_per_tick_forms_pass_untouched(seed: int) -> None:
    """Random command and sample sequences with rare violations of every kind (jump, NaN,
    out of range, over the voltage limit, a slew, a non-finite estimate): the block form's
    count is the first tick the per-tick path would touch (or earlier only for an estimate,
    where the block form is stricter by design), and committing leaves the per-tick state."""
    rng = np.random.default_rng(seed)
    n = 300
    y = np.cumsum(rng.normal(0.0, 1e-4, n))
    u = np.cumsum(rng.normal(0.0, 2.0, n))
    est = rng.normal(size=(n, 3))
    est[:, 1] = np.nan  # an estimate this law does not have
    kinds = ["none", "jump", "nan_y", "range", "volts", "slew", "nan_u", "est"]
    kind = kinds[seed % len(kinds)]
    at = int(rng.integers(1, n))
    if kind == "jump":
        y[at:] += 0.05
    elif kind == "nan_y":
        y[at] = np.nan
    elif kind == "range":
        y[at] = 2.0
    elif kind == "volts":
        u[at] = 400.0
    elif kind == "slew":
        u[at:] += 150.0
    elif kind == "nan_u":
        u[at] = np.inf
    elif kind == "est":
        est[at, 2] = np.inf
    t = np.arange(n, dtype=np.int64) * 100_000 + 100_000
    block = _controller_safety(voltage_limit=300.0, slew_limit=1e6, max_rate=50.0)
    tick = _controller_safety(voltage_limit=300.0, slew_limit=1e6, max_rate=50.0)
    for s in (block, tick):  # a first tick through the per-tick path (as the executive does)
        assert s.step(0, 0, 0.0, lambda y_ok: 0.0, np.array([0.0, np.nan, 0.0])) == 0.0
    expected = _scalar_controller_run(tick, y, t, u, est)
    got = block.passes(y, t, u, est)
    if kind == "est":
        assert got == at <= expected  # stricter: stops at the non-finite estimate itself
    else:
        assert got == expected
        assert (got < n) == (kind != "none")
    if got:  # commit, then the per-tick state of a fresh run of the same ticks
        ref = _controller_safety(voltage_limit=300.0, slew_limit=1e6, max_rate=50.0)
        ref.step(0, 0, 0.0, lambda y_ok: 0.0, np.array([0.0, np.nan, 0.0]))
        assert _scalar_controller_run(ref, y[:got], t[:got], u[:got], est[:got]) == got
        block.passed(got, y[got - 1], t[got - 1], u[got - 1])
        assert block.guard.last_valid == ref.guard.last_valid
        assert block.guard.last_valid_ns == ref.guard.last_valid_ns
        assert block.limiter.last == ref.limiter.last and block.ticks == ref.ticks
        assert block.saturation.run == ref.saturation.run == 0


def test_the_driver_block_form_passes_only_while_it_follows_and_limits_nothing() -> None:
    d = _driver(voltage_limit=24.0, slew_limit=1e5)  # 10 V per period
    y7, t7 = np.zeros(7), np.arange(7, dtype=np.int64) * H_NS  # (the motion window: 200 ticks)
    slewed = np.array([1.0, 5.0, 16.0, 20.0, 23.0, 30.0, 0.0])  # 5 -> 16: over 10 V
    limited = np.array([1.0, 5.0, 12.0, 20.0, 23.0, 30.0, 0.0])  # 30 V: over the limit
    assert d.passes(slewed, y7, t7) == 0  # disarmed: nothing reaches the pump unchanged
    d.arm(0)
    for u, expected in ((slewed, 2), (limited, 5)):
        ref = _driver(voltage_limit=24.0, slew_limit=1e5)
        ref.arm(0)
        outs = []
        for k, v in enumerate(u):
            ref.command(float(v), k)
            outs.append(ref.output(k, check_age=False))
        assert d.passes(u, y7, t7) == expected
        assert outs[:expected] == u[:expected].tolist() and outs[expected] != u[expected]
    d.passed(u[:5], y7[:5], t7[:5], 4)
    assert d.limiter.last == 23.0 and d.u == 23.0 and d.command_ns == 4
    d.set_estop(True)
    assert d.passes(u, y7, t7) == 0


# -- the actuator side's sensor plausibility (MotionCheck) ------------------------------------
G = defaults()["plant"]["safety.motion.speed_per_volt"]


def _feed(check: MotionCheck, u: np.ndarray, y: np.ndarray) -> int | None:
    """Tick i: sample y[i], then u[i] applied; the first tick the check objects to (None)."""
    for i in range(u.size):
        if check(float(y[i]), i * H_NS, float(u[i - 1]) if i else 0.0):
            return i
    return None


def _kinematic(u: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """An independent reference: the no-load actuator, y = scale g int u dt (no leak)."""
    return scale * G * np.concatenate(([0.0], np.cumsum(u[:-1]) * H))


def test_the_motion_check_passes_a_sane_sensor_and_catches_frozen_scaled_and_reversed_ones() -> (
    None
):
    section = defaults()["plant"]
    u = 300.0 * np.sin(np.arange(5000) * H * 2 * np.pi * 3)  # 300 V at 3 Hz
    assert _feed(MotionCheck(section, H), u, _kinematic(u)) is None
    # a sensor that shows a leaky, slower actuator is still plausible (leak_ratio 1.25)
    assert _feed(MotionCheck(section, H), u, _kinematic(u, 1 / 2.2)) is None
    step = np.full(2000, 250.0)  # 250 V held: 6.6 rad/s without load
    check = MotionCheck(section, H)
    n = check.stride * check.size - 1  # the first full window: 20 ms (points every 0.5 ms)
    assert check.size == 41 and check.stride == 5
    assert _feed(check, step, np.zeros(2000)) == n
    for scale in (1 / 10, 10.0, -1.0):  # mis-scaled either way, reversed
        assert _feed(MotionCheck(section, H), step, _kinematic(step, scale)) == n
    # within the band a still actuator is possible (leakage holding the load: 143 V here)
    assert _feed(MotionCheck(section, H), np.full(2000, 120.0), np.zeros(2000)) is None
    # off
    assert _feed(MotionCheck(section | {"safety.motion.window": 0.0}, H), step, 0 * step) is None


def test_the_motion_checks_block_form_passes_exactly_what_the_per_tick_form_passes() -> None:
    section = defaults()["plant"]
    rng = np.random.default_rng(3)
    for trial in range(6):
        u = rng.uniform(-400, 400, 3000) * (trial % 3)
        y = _kinematic(u, rng.choice([1.0, 0.5, 0.0, 3.0]))
        t = np.arange(u.size, dtype=np.int64) * H_NS
        first = _feed(MotionCheck(section, H), u, y)
        block = MotionCheck(section, H)
        k, u_before = 0, 0.0
        for size in (150, 7, 1000, 2000):  # committed in pieces, as the executive does
            n = block.passes(y[k : k + size], t[k : k + size], u[k : k + size], u_before)
            if n < min(size, u.size - k):
                assert first == k + n
                break
            block.passed(y[k : k + n], t[k : k + n], u[k : k + n], u_before)
            k, u_before = k + n, float(u[k + n - 1])
        else:
            assert first is None


def test_an_implausible_sensor_latches_a_fault_that_disarms_until_reset() -> None:
    d = _driver()
    d.arm(0)
    k = 0
    while d.sensor_fault is None:
        d.observe(0.0, k * H_NS)  # frozen
        d.command(300.0, k * H_NS)
        assert d.output(k * H_NS, check_age=False) in (300.0, 0.0)
        k += 1
        assert k < 1000
    assert k == 205 and d.state == "fault" and not d.follows  # the first full window
    assert d.output(k * H_NS, check_age=False) == 0.0
    ok, why = d.arm(k * H_NS)
    assert not ok and "sensor fault" in why and "frozen" in why
    assert d.reset_sensor_fault().startswith("cleared sensor fault")
    assert d.arm(k * H_NS)[0] and d.state == "armed"


def test_a_glitch_is_left_to_the_controllers_guard_and_a_lasting_step_trips() -> None:
    """A sample faster than the pump can move the actuator (here 2 g 1000 V) is the
    controller's measurement guard's to judge (held, then its fault): the motion check skips
    it. A step that stays is implausible once the time since the last point makes it a
    possible speed (here 0.3 rad after 5 ms), and trips; a frozen sensor still trips."""
    section = defaults()["plant"]
    u = np.full(3000, 50.0)  # 50 V: within the band, so only a glitch could trip it
    y = _kinematic(u)
    for start, ticks, value in ((1000, 5, 0.5), (1000, 50, 12.0)):  # jump, out of range
        bad = y.copy()
        bad[start : start + ticks] += value
        assert _feed(MotionCheck(section, H), u, bad) is None
    stepped = y + np.where(np.arange(y.size) >= 1000, 0.3, 0.0)  # a step that stays
    assert 1000 < _feed(MotionCheck(section, H), u, stepped) < 1100
    t = np.arange(u.size, dtype=np.int64) * H_NS
    bad = y.copy()
    bad[1000:1005] += 0.5
    assert MotionCheck(section, H).passes(bad, t, u, 0.0) == 1004  # the block stops before it
    assert _feed(MotionCheck(section, H), np.full(3000, 250.0), np.zeros(3000)) is not None
