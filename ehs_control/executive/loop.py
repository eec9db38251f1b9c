"""The real-time loop: read -> law -> write every period, a driver object and a law in one thread.

Per tick k (stamp t_k): ``y = driver.read(k)``; the controller's supervision and law
(:class:`ehs_control.core.safety.ControllerSafety` around :class:`ehs_control.core.laws.Controller`,
the very objects the controller node and the offline engine use) give the command; the actuator
side's gate (:class:`ehs_control.core.safety.DriverSafety`: armed, e-stop, limits) gives the
voltage; ``driver.write(u)``; the tick's row goes into the ring. Nothing in the period calls rcl
or takes a lock a non-real-time thread can hold; requests from outside (arm, disarm, e-stop,
reset) are queued and applied at the start of a period.

Clock modes (``ros.clock_mode`` of the controller section):

- ``sim`` (lockstep): no waiting at all; time is ``k h``. The sequence of reads, law steps and
  writes is the offline engine's, so a run through the ``sim`` driver is bit-identical to
  ``ehs simulate`` with the same settings. Time holds while disarmed. With a driver that runs
  blocks of ticks compiled (``block_capable``, as ``sim`` does) and ``executive.block_ticks``
  > 1, steady stretches run as such blocks (:meth:`Executive.run_block`): the driver runs the
  law and the plant in its compiled loop, the safety layers' block forms check every tick of
  it, and only the ticks they would have passed untouched are kept (the driver and the law are
  rolled back to the first tick where any layer would act, which then runs through
  :meth:`Executive.period_step`). Same rows, same result, several times faster.
- ``wall``: absolute deadlines on the monotonic clock, stamps on the system clock. The loop
  sleeps to ``executive.spin_us`` before the deadline and spins the rest. A late wake-up that
  passed m deadlines: the pump held its voltage over the m missed periods
  (``driver.hold``), and the law catches up over them before this period's step
  (:meth:`Executive.period_step`), so its observers integrate over the real elapsed time.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ehs_control.core.laws import ESTIMATE_NAMES, N_ESTIMATES, N_TRUTH, Controller
from ehs_control.core.reference import TickSampler
from ehs_control.core.safety import (
    MAX_CATCH_UP,
    ControllerSafety,
    DriverSafety,
    supervised_catch_up,
)
from ehs_control.driver.interface import ActuatorDriver, BlockRecord
from ehs_control.executive.ring import TickRing
from ehs_control.ros.contract import DRIVER_STATES

__all__ = ["ROW_FIELDS", "Executive"]

#: Columns of a ring row (the stamp is kept beside it, as int64 ns).
ROW_FIELDS = (
    "tick", "ran", "sampled", "y_meas", "u_cmd", "u_applied", "state", "faulted",
    "yd", "yd_dot", "yd_ddot", "yd_dddot", *ESTIMATE_NAMES,
    "phi", "w", "p1", "p2", "ct", "tau_load",
)  # fmt: skip
_I = {name: i for i, name in enumerate(ROW_FIELDS)}
_REF = slice(_I["yd"], _I["yd"] + 4)
_EST = slice(_I["y_filt"], _I["y_filt"] + len(ESTIMATE_NAMES))
_TRUTH = slice(_I["phi"], _I["phi"] + N_TRUTH)
_HEAD = _I["yd"]  # the scalar columns before the reference
assert ROW_FIELDS[:_HEAD] == (
    "tick", "ran", "sampled", "y_meas", "u_cmd", "u_applied", "state", "faulted"
)  # fmt: skip
#: a driver state's code in the row (its index in ``DRIVER_STATES``)
_STATE = {name: float(i) for i, name in enumerate(DRIVER_STATES)}
#: Longest run whose reference is tabulated before the loop (160 MB, 500 s at 10 kHz).
MAX_TABLE_TICKS = 5_000_000
#: Wall clock without a reference start ahead: tick 0 this far from now [ns], time to compute
#: the reference table before it (30 ms for 20 s at 10 kHz here)
START_LEAD_NS = 100_000_000
#: Lockstep blocks: after a block cut short, this many ticks (doubling while blocks keep
#: being cut short, up to ``_COOLDOWN_MAX``) run through the per-tick path before the next.
_COOLDOWN_MIN, _COOLDOWN_MAX = 64, 8192

#: What the loop counts (read by the non-real-time side), in its order.
COUNTERS = (
    "ticks",
    "missed_deadlines",
    "catch_up_steps",
    "skipped_periods",
    "no_sample_ticks",
    "faulted_ticks",
    "law_restarts_on_arming",
    "ring_overflows",
    "ring_waits",
    "trajectories_followed",
    "refused_trajectories",  # counted by the node, which checks them
    "longest_late",  # wall clock: the most periods one late wake-up passed
    "block_ticks",  # lockstep ticks run in compiled blocks (run_block)
    "blocks_cut_short",  # blocks a safety layer or the driver stopped early
)


class Executive:
    """A driver and a law in one loop; see the module docstring.

    Parameters
    ----------
    driver : ActuatorDriver
        Opened by the caller.
    controller_cfg, driver_cfg : mapping
        Validated ``controller`` section and the driver's section (its ``safety.*``).
    sampler : TickSampler
        The reference at each tick.
    controller : Controller
        The law (built for the reference).
    ring : TickRing
        Receives one ``ROW_FIELDS`` row per tick.
    """

    def __init__(
        self,
        driver: ActuatorDriver,
        controller_cfg: Mapping[str, Any],
        driver_cfg: Mapping[str, Any],
        sampler: TickSampler,
        controller: Controller,
        ring: TickRing,
    ) -> None:
        self.driver = driver
        self.mode = str(controller_cfg["ros.clock_mode"])
        self.period = float(controller_cfg["period"])
        self.h_ns = round(self.period * 1e9)
        if abs(float(driver_cfg["period"]) - self.period) > 1e-15:
            raise ValueError(
                f"the driver's period ({driver_cfg['period']:g} s) must equal controller.period "
                f"({self.period:g} s) in one loop"
            )
        self.spin_ns = int(float(controller_cfg["executive.spin_us"]) * 1e3)
        self.csafety = ControllerSafety(controller_cfg, self.period)
        self.dsafety = DriverSafety(driver_cfg, self.period, driver.sample_delay)
        self.sampler = sampler
        #: the reference row of tick k: a table computed before the loop when the run's length
        #: is known (computing a block inside a period cost 2-4 ms, a burst of misses every
        #: 0.4 s), else the sampler's blocks
        self.reference_at: Callable[[int], np.ndarray] = sampler.at_tick
        #: the table behind ``reference_at`` (None: the sampler's blocks)
        self.reference_table: np.ndarray | None = None
        #: a joint trajectory's table waiting for its start tick: (first tick, table)
        self.pending_table: tuple[int, np.ndarray] | None = None
        self.ctl = controller
        self.ring = ring
        self.row = np.full(len(ROW_FIELDS), np.nan)
        #: the driver's true state of the tick (simulation): the row's own truth columns, so
        #: the driver writes them in place (NaN without a truth)
        self.truth = self.row[_TRUTH]
        self.has_truth = False
        self.requests: deque[tuple[Any, Callable[[Any], None] | None]] = deque()
        self.stop = False
        self.stopped_early = ""
        self.k = 0
        self.epoch_ns = 0  # stamp of tick 0 [ns]
        #: wall clock: the system time [ns] tick 0 should be at (0 = as soon as possible)
        self.start_ns = 0
        #: called with the wall-clock epoch once it is fixed (the reference's time base)
        self.epoch_hook: Callable[[int], None] | None = None
        self.u_held = 0.0
        self.armed_before = False
        #: whether the driver's power stage is on (``enable``/``disable`` on every change)
        self.powered = False
        #: figures read by the non-real-time side (plain ints/floats: no lock needed)
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._set_up_blocks(int(controller_cfg["executive.block_ticks"]))
        self.wake_ns = np.zeros(1 << 16, dtype=np.int64)  # wake-up latency after the deadline
        self.work_ns = np.zeros(1 << 16, dtype=np.int64)  # read -> write of a period
        self.n_timed = 0
        self.t_start = 0.0
        self.t_end = 0.0

    def _set_up_blocks(self, blocks: int) -> None:
        """Lockstep with a block-capable driver: ``blocks`` ticks per compiled block (0 or 1:
        every tick through :meth:`period_step`), and the block's preallocated rows."""
        self.block_ticks = (
            blocks if blocks > 1 and self.mode == "sim" and self.driver.block_capable else 0
        )
        self._block_rec = BlockRecord.empty(self.block_ticks, N_ESTIMATES, N_TRUTH)
        self._block_rows = np.full((self.block_ticks, len(ROW_FIELDS)), np.nan)
        self._block_k = np.arange(self.block_ticks, dtype=np.int64)
        self._cooldown, self._cooldown_next = 0, _COOLDOWN_MIN

    # -- requests from the non-real-time side ----------------------------------------------
    def request(self, what: Any, done: Callable[[Any], None] | None = None) -> None:
        """Queue ``arm``, ``disarm``, ``estop_on``, ``estop_off``, ``reset`` or
        ``("reference", first_tick, table, generation)`` (a reference table that takes over at
        ``first_tick``, :meth:`_pend_reference`); ``done(result)`` is called from the loop
        once applied."""
        self.requests.append((what, done))

    def _apply_requests(self, now_ns: int) -> None:
        while self.requests:
            what, done = self.requests.popleft()
            result: Any = None
            if what == "arm":
                result = self.dsafety.arm(now_ns)
            elif what == "disarm":
                self.dsafety.disarm("disarmed by ~/disarm")
                result = (True, "disarmed")
            elif what in ("estop_on", "estop_off"):
                self.dsafety.set_estop(what == "estop_on")
                self.driver.estop(what == "estop_on")
            elif what == "reset":
                fault = self.csafety.reset()
                self.ctl.reset()
                notes = (self.dsafety.reset_sensor_fault(), self.driver.reset_fault())
                result = (fault, "; ".join(n for n in notes if n and n != "no driver fault"))
            elif isinstance(what, tuple) and what[0] == "reference":
                result = self._pend_reference(*what[1:])
            if done is not None:
                done(result)

    def _pend_reference(self, first: int, table: np.ndarray, generation: int) -> tuple[bool, str]:
        """A joint trajectory's table (valid from row ``first`` on, and the
        ``MAX_CATCH_UP`` rows before it) to take over at tick ``first``, replacing one not yet
        begun. Refused once ``first`` has passed, or if the reference it was planned from
        (``generation`` = ``trajectories_followed`` then) is no longer the one in force."""
        if generation != self.counters["trajectories_followed"]:
            return False, "the reference in force changed while it was planned"
        if first < self.k:  # tick ``k`` runs after this
            return False, f"tick {first} has passed (now {self.k})"
        self.pending_table = (first, table)
        return True, f"from tick {first}"

    def _swap_reference(self, k: int) -> None:
        """Before tick ``k``: the pending table takes over once its start tick is reached."""
        first, table = self.pending_table
        if k >= first:
            self.reference_table, self.reference_at = table, table.__getitem__
            self.pending_table = None  # after the swap: the node reads them in this order
            self.counters["trajectories_followed"] += 1

    @property
    def pump_follows(self) -> bool:
        return self.dsafety.follows

    # -- one period -----------------------------------------------------------------------
    def period_step(self, k: int, stamp: int, now_ns: int, missed: int = 0) -> bool:
        """Read, law, gate, write, ring row of tick ``k``; False once the run must stop.

        ``missed``: periods the loop slept through just before this one (wall clock; the
        pump held ``u_held`` over them). With this period's sample in hand, the law first
        catches up over them (:func:`~ehs_control.core.safety.supervised_catch_up`:
        interpolated angles, the observers' input as ``controller.catch_up.observer_input``
        says, at most ``MAX_CATCH_UP``), so it integrates over the real elapsed time."""
        dsafety, csafety, drv, row = self.dsafety, self.csafety, self.driver, self.row
        follows = dsafety.follows
        if follows and not self.armed_before and self.counters["ticks"]:
            # re-armed after running disarmed: the law restarts from this sample (bumpless)
            self.ctl.reset()
            csafety.restart()
            self.counters["law_restarts_on_arming"] += 1
        self.armed_before = follows
        y = drv.read(k, stamp)
        if drv.fault != (dsafety.fault or ""):  # a drive fault: 0 V, no arming, latched
            dsafety.set_fault(drv.fault)
            if drv.fault:
                csafety.trip("driver_fault", drv.fault, k, stamp)
                if self.mode == "sim":  # lockstep: a simulation with a faulted drive ends
                    self.stopped_early = f"driver fault: {drv.fault}"
            follows = dsafety.follows
        implausible = dsafety.observe(y, stamp)  # the sensor against the motion commanded
        if implausible:
            csafety.trip("sensor_fault", implausible, k, stamp)
            if self.mode == "sim":
                self.stopped_early = f"sensor fault: {implausible}"
            follows = False
        ref = self.reference_at(k)
        truth = self.truth  # (the row's truth columns)
        if self.has_truth:
            drv.truth(k, truth)
        if y is None:
            self.counters["no_sample_ticks"] += 1
            u_cmd = self.u_held  # no sample: the command in force stays
            sampled, y_row = 0.0, math.nan
        else:
            ctl = self.ctl
            if missed and follows:
                self.counters["catch_up_steps"] += supervised_catch_up(
                    csafety, ctl, self.reference_at, k - missed, missed, y, stamp,
                    self.u_held, MAX_CATCH_UP, truth if self.has_truth else None,
                )  # fmt: skip
                self.counters["skipped_periods"] += max(missed - MAX_CATCH_UP, 0)
            t = k * self.period
            u_cmd = csafety.step(
                k, stamp, y, lambda y_ok: ctl.step(t, y_ok, ref, truth), ctl.estimates,
                pump_follows=follows,
            )  # fmt: skip
            sampled, y_row = 1.0, y
        faulted = csafety.latch.fault is not None
        if faulted:
            self.counters["faulted_ticks"] += 1
        dsafety.command(u_cmd, now_ns)
        u = dsafety.output(now_ns, check_age=False)
        follows = dsafety.follows
        if follows != self.powered:  # armed, disarmed, e-stop, watchdog: the stage
            self.powered = follows  # follows, as the topic shell's sync_power does
            if follows:
                drv.enable()
            else:
                drv.disable()
        # tick, ran, sampled, y_meas, u_cmd, u_applied, state, faulted (ROW_FIELDS[:8])
        row[:_HEAD] = (k, 1.0, sampled, y_row, u_cmd, u, _STATE[dsafety.state], faulted)
        row[_REF] = ref
        row[_EST] = self.ctl.estimates
        ok = drv.write(u, k, stamp)
        self.u_held = u
        self.counters["ticks"] += 1
        if not self.ring.push(stamp, row):
            self.counters["ring_overflows"] += 1
        return ok and not self.stopped_early

    def block_length(self, k: int, limit: int) -> int:
        """Lockstep: how many ticks from ``k`` (at most ``limit``) may run as one compiled
        block: 0 unless the loop is in a steady state (armed and following since an earlier
        tick, powered, no fault, no request waiting, the reference tabulated), and never more
        than the ring has room for."""
        if (
            not self.block_ticks
            or self._cooldown > 0
            or self.requests
            or not (self.powered and self.armed_before and self.pump_follows and self.has_truth)
            or self.csafety.latch
            or self.driver.fault
            or self.reference_table is None
        ):
            return 0
        room = self.ring.capacity - len(self.ring)
        if self.pending_table is not None:  # a block ends before a new reference's start
            limit = min(limit, self.pending_table[0] - k)
        n = min(self.block_ticks, limit, room, len(self.reference_table) - k)
        return n if n > 1 else 0

    def run_block(self, k: int, n: int) -> int:
        """Ticks ``k .. k + n - 1`` as one compiled block of the driver
        (:meth:`~ehs_control.driver.interface.ActuatorDriver.run_block`); returns how many were
        kept. The controller's and the driver's safety layers check the block's readings, law
        outputs and estimates with their block forms (``passes``); the block is kept up to the
        first tick where any of them would have acted (or the driver reports an irregular
        tick). Beyond that the driver and the law are restored and re-run up to it, so what is
        kept is what :meth:`period_step` gives tick by tick; the next tick is left to it."""
        drv, ctl, rec = self.driver, self.ctl, self._block_rec
        assert self.reference_table is not None
        refs = self.reference_table[k : k + n]
        saved = drv.save_state(), ctl.xs.copy(), ctl.estimates.copy()
        good = drv.run_block(ctl, refs, k, rec)
        stamps = (k + self._block_k[:good]) * self.h_ns
        y, u = rec.y[:good], rec.u[:good]
        ok = min(
            good,
            self.csafety.passes(y, stamps, u, rec.est[:good]),
            self.dsafety.passes(u, y, stamps),
        )
        if ok < n:  # cut short: back to tick k, then the kept ticks again
            self.counters["blocks_cut_short"] += 1
            self._cooldown, self._cooldown_next = (
                self._cooldown_next,
                min(2 * self._cooldown_next, _COOLDOWN_MAX),
            )
            drv.restore_state(saved[0])
            ctl.xs[:], ctl.estimates[:] = saved[1], saved[2]
            if ok and drv.run_block(ctl, refs[:ok], k, rec) != ok:
                raise RuntimeError(f"driver {type(drv).__name__}: a re-run block differs")
        else:
            self._cooldown_next = _COOLDOWN_MIN
        if not ok:
            return 0
        last = ok - 1
        self.csafety.passed(ok, float(y[last]), int(stamps[last]), float(u[last]))
        self.dsafety.passed(u[:ok], y[:ok], stamps[:ok], time.time_ns())
        rows = self._block_rows[:ok]
        rows[:, _I["tick"]] = k + self._block_k[:ok]
        rows[:, _I["ran"]] = rows[:, _I["sampled"]] = 1.0
        rows[:, _I["y_meas"]] = y[:ok]
        rows[:, _I["u_cmd"]] = rows[:, _I["u_applied"]] = u[:ok]
        rows[:, _I["state"]] = DRIVER_STATES.index(self.dsafety.state)
        rows[:, _I["faulted"]] = 0.0
        rows[:, _REF] = refs[:ok]
        rows[:, _EST] = rec.est[:ok]
        rows[:, _TRUTH] = rec.truth[:ok]
        if not self.ring.push_block(stamps[:ok], rows):
            self.counters["ring_overflows"] += ok
        self.u_held = float(u[last])
        self.counters["ticks"] += ok
        self.counters["block_ticks"] += ok
        return ok

    def hold_period(self, k: int, stamp: int) -> bool:
        """A period the loop did not run (it woke late, or an injected miss): the pump held
        ``u_held`` (``driver.hold``); its row says so (``ran`` = 0: no sample, no command, no
        controller read-out; the applied voltage and, in simulation, the truth), so the log
        still has every tick, each with the reference in force at it: a pending table takes
        over at its start tick even when the loop sleeps through it (the wall clock's late
        wake-up, as the lockstep loop's injected miss). False once the run must stop."""
        if self.pending_table is not None:
            self._swap_reference(k)
        row = self.row
        row[:] = math.nan
        if self.has_truth:
            self.driver.truth(k, self.truth)  # (the row's truth columns)
        row[_I["tick"]], row[_I["ran"]], row[_I["sampled"]] = k, 0.0, 0.0
        row[_I["u_applied"]] = self.u_held
        row[_I["state"]] = DRIVER_STATES.index(self.dsafety.state)
        row[_I["faulted"]] = bool(self.csafety.latch)
        row[_REF] = self.reference_at(k)
        self.counters["missed_deadlines"] += 1
        if not self.ring.push(stamp, row):
            self.counters["ring_overflows"] += 1
        if self.driver.hold(k, stamp, self.u_held):
            return True
        self.stopped_early = self.stopped_early or self.driver.stopped_early or "the driver stopped"
        return False

    def tabulate_reference(self, n_ticks: int | None) -> None:
        """Compute the whole reference before the loop (runs up to ``MAX_TABLE_TICKS``)."""
        if n_ticks is not None and n_ticks <= MAX_TABLE_TICKS:
            self.reference_table = self.sampler.table(n_ticks)
            self.reference_at = self.reference_table.__getitem__

    # -- loops ----------------------------------------------------------------------------
    def run(self, n_ticks: int | None, missed: np.ndarray | None = None) -> None:
        """The loop of the clock mode; ``missed`` (lockstep): ticks to skip as a late loop
        would (:func:`ehs_control.core.misses.miss_schedule`, the offline engine's injection)."""
        try:
            self.has_truth = self.driver.truth(0, self.truth)
            if self.mode == "sim":
                self.run_lockstep(n_ticks, missed)
            else:
                self.run_wall(n_ticks)
        except Exception as err:  # noqa: BLE001 - a driver or law error stops the loop safely
            self.stopped_early = f"loop error at tick {self.k}: {type(err).__name__}: {err}"
        finally:
            self.dsafety.disarm(self.stopped_early or "the run ended")
            try:
                self.driver.disable()  # the pump at 0 V whatever happened
            except Exception as err:  # noqa: BLE001
                self.stopped_early = self.stopped_early or f"driver.disable failed: {err}"

    def _hold_while_disarmed(self) -> bool:
        """Lockstep: time holds until armed; False if stopped meanwhile."""
        while not self.pump_follows:
            if self.stop:
                return False
            time.sleep(0.001)
            self._apply_requests(time.time_ns())
        return True

    def run_lockstep(self, n_ticks: int | None, missed: np.ndarray | None = None) -> None:
        """Simulated time: tick after tick, no waiting (except for a full ring). A tick in
        ``missed`` is slept through (:meth:`hold_period`), and the next tick that runs catches
        up, as in wall-clock mode."""
        h = self.h_ns
        ring = self.ring
        self.tabulate_reference(n_ticks)
        self.t_start = time.perf_counter()
        skip = [] if missed is None else missed.tolist()
        # the next tick to miss from each tick on (a block ends before it)
        misses = np.flatnonzero(missed) if missed is not None else np.zeros(0, dtype=np.int64)
        end = n_ticks if n_ticks is not None else MAX_TABLE_TICKS
        late = 0
        k = 0
        try:
            while (n_ticks is None or k < n_ticks) and not self.stop:
                self.k = k  # the tick about to run (read by the node's thread)
                if self.requests:
                    self._apply_requests(time.time_ns())
                if self.pending_table is not None:
                    self._swap_reference(k)
                if not self.pump_follows and not self._hold_while_disarmed():
                    break
                while not ring.has_room():  # the recorder is behind: lockstep can wait
                    self.counters["ring_waits"] += 1
                    time.sleep(0.0005)
                    if self.stop:
                        return
                if self.block_ticks and not late:
                    i = int(np.searchsorted(misses, k))
                    upto = int(misses[i]) if i < misses.size else end
                    n = self.block_length(k, upto - k)
                    if n:
                        k += self.run_block(k, n)
                        if k >= end:
                            break
                        self.k = k
                        continue
                    self._cooldown = max(self._cooldown - 1, 0)
                if k < len(skip) and skip[k]:
                    if not self.hold_period(k, k * h):
                        break
                    late += 1
                    k += 1
                    continue
                if not self.period_step(k, k * h, time.time_ns(), late):
                    self.stopped_early = (
                        self.stopped_early or self.driver.stopped_early or "the driver stopped"
                    )
                    break
                late = 0
                k += 1
        finally:
            self.k = k
            self.t_end = time.perf_counter()

    def run_wall(self, n_ticks: int | None) -> None:
        """Absolute deadlines: sleep, then spin the last ``executive.spin_us``. Tick 0 is at
        :attr:`start_ns` (system time) if that is still ahead (the reference's start: both
        begin together, as the topic stack's plant and trajectory do), else ``START_LEAD_NS``
        from now on the period grid (time to compute the reference table first). The periods
        that pass while the table is computed are missed ones (counted; the pump holds 0 V):
        ``ready_before_tick0_ms`` says how long before tick 0 the loop was ready."""
        h, spin = self.h_ns, self.spin_ns
        now_wall = time.time_ns()
        if self.start_ns > now_wall + 2 * h:  # with the reference's start
            self.epoch_ns = self.start_ns
        else:  # stamps on the system clock's period grid, time to tabulate before tick 0
            self.epoch_ns = ((now_wall + START_LEAD_NS) // h + 1) * h
        if self.epoch_hook is not None:
            self.epoch_hook(self.epoch_ns)
        self.tabulate_reference(n_ticks)
        now_wall, now_mono = time.time_ns(), time.monotonic_ns()
        #: how long before tick 0 the loop was ready [ms] (< 0: it began late by that much)
        self.counters["ready_before_tick0_ms"] = (self.epoch_ns - now_wall) / 1e6
        mono0 = now_mono + (self.epoch_ns - now_wall)
        while mono0 - time.monotonic_ns() > 20_000_000:  # until tick 0: requests are answered
            time.sleep(0.01)  # (an arm before the start is applied now, its caller told)
            if self.requests:
                self._apply_requests(time.time_ns())
            if self.stop:
                return
        self.dsafety.start(self.epoch_ns)
        wake, work, size = self.wake_ns, self.work_ns, self.wake_ns.size
        sleep, mono = time.sleep, time.monotonic_ns
        self.t_start = time.perf_counter()
        k = 0
        try:
            while (n_ticks is None or k < n_ticks) and not self.stop:
                deadline = mono0 + k * h
                left = deadline - mono() - spin
                if left > 0:
                    sleep(left / 1e9)
                now = mono()
                while now < deadline:
                    now = mono()
                late = (now - deadline) // h
                if late > 0:  # deadlines passed while asleep: the pump held u meanwhile
                    if n_ticks is not None:
                        late = min(late, n_ticks - 1 - k)
                    if late > self.counters["longest_late"]:
                        self.counters["longest_late"] = late
                    for j in range(k, k + late):
                        if not self.hold_period(j, self.epoch_ns + j * h):
                            return
                    k += late
                    deadline += late * h
                stamp = self.epoch_ns + k * h
                self.k = k  # the tick about to run (read by the node's thread)
                if self.requests:
                    self._apply_requests(stamp)
                if self.pending_table is not None:
                    self._swap_reference(k)
                i = self.n_timed % size
                wake[i] = now - deadline
                if not self.period_step(k, stamp, stamp, max(late, 0)):
                    self.stopped_early = (
                        self.stopped_early or self.driver.stopped_early or "the driver stopped"
                    )
                    k += 1
                    break
                work[i] = mono() - now
                self.n_timed += 1
                k += 1
        finally:
            self.k = k
            self.t_end = time.perf_counter()

    # -- figures --------------------------------------------------------------------------
    def timing_us(self) -> dict[str, float | None]:
        """Wake-up latency and work per period [us]: p50, p99, max over the last 65,536."""
        n = min(self.n_timed, self.wake_ns.size)
        out: dict[str, float | None] = {}
        for name, arr in (("wake", self.wake_ns), ("work", self.work_ns)):
            data = arr[:n]
            if n == 0:
                out.update({f"{name}_p50_us": None, f"{name}_p99_us": None, f"{name}_max_us": None})
                continue
            p50, p99 = np.percentile(data, [50, 99])
            out[f"{name}_p50_us"] = float(p50) / 1e3
            out[f"{name}_p99_us"] = float(p99) / 1e3
            out[f"{name}_max_us"] = float(data.max()) / 1e3
        return out

    def status(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        out.update(self.dsafety.counters)
        out["state"] = self.dsafety.state
        out["fault"] = self.csafety.latch.fault.code if self.csafety.latch else ""
        out["invalid_samples"] = self.csafety.guard.invalid_total
        elapsed = (self.t_end or time.perf_counter()) - self.t_start if self.t_start else 0.0
        out["ticks_per_s"] = self.counters["ticks"] / elapsed if elapsed > 0 else 0.0
        ticks = self.counters["ticks"] + self.counters["missed_deadlines"]
        out["on_time_fraction"] = self.counters["ticks"] / ticks if ticks else None
        out.update(self.timing_us())
        return out
