"""The in-process executive without ROS: the loop, the ring, the driver plugins (issue 12).

References are independent of the executive: the offline engine (``ehs simulate``'s compiled
loop, its own implementation of the tick order) and the schedule of its missed-period
injection.
"""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.errors import ConfigError
from ehs_control.core.laws import Controller
from ehs_control.core.misses import miss_schedule
from ehs_control.core.params import LAW_NAMES, load_config
from ehs_control.core.reference import TickSampler
from ehs_control.core.trajectories import trajectory_from_config
from ehs_control.driver.interface import ActuatorDriver, available_drivers, driver_class
from ehs_control.executive.loop import ROW_FIELDS, Executive
from ehs_control.executive.ring import TickRing
from ehs_control.ros.contract import DRIVER_STATES
from ehs_sim.core.engine import simulate
from ehs_sim.drivers.sim import SimDriver

COL = {name: i for i, name in enumerate(ROW_FIELDS)}


def _cfg(*overrides: str):
    base = ["run.duration=0.5", "controller.ros.clock_mode=sim", "plant.safety.arm_on_start=true"]
    return load_config([], [*base, *overrides])


def _executive(cfg, driver: ActuatorDriver | None = None) -> tuple[Executive, TickRing]:
    driver = driver or SimDriver({s: cfg[s] for s in ("plant", "run")})
    traj = trajectory_from_config(cfg["trajectory"])
    ctl = Controller(cfg["controller"], traj.peak_speed())
    ring = TickRing(ROW_FIELDS, 1 << 16)
    h = float(cfg["controller"]["period"])
    ex = Executive(driver, cfg["controller"], cfg["plant"], TickSampler(traj, h, 0.0), ctl, ring)
    return ex, ring


def _run(cfg, missed: np.ndarray | None = None) -> tuple[Executive, np.ndarray]:
    ex, ring = _executive(cfg)
    ex.run(ex.driver.n_ticks, missed)
    return ex, ring.take()[1]


@pytest.mark.parametrize("law", LAW_NAMES)
def test_in_process_lockstep_is_the_offline_engine_bit_for_bit(law: str) -> None:
    cfg = _cfg(f"controller.law={law}")
    ex, rows = _run(cfg)
    offline = simulate(cfg)
    assert not ex.stopped_early and rows.shape[0] == offline.t.size == 5001
    np.testing.assert_array_equal(rows[:, COL["tick"]], np.arange(5001))
    np.testing.assert_array_equal(rows[:, COL["y_meas"]], offline.y_meas)
    np.testing.assert_array_equal(rows[:, COL["u_applied"]], offline.u)
    np.testing.assert_array_equal(rows[:, COL["phi"] : COL["phi"] + 4], offline.x)


@pytest.mark.parametrize("law", ["ofnbsmc", "pid", "model-bsc"])
def test_injected_misses_are_the_engines_and_every_tick_has_a_row(law: str) -> None:
    cfg = _cfg(f"controller.law={law}", "run.miss_rate=0.05", "run.miss_burst=3")
    r = cfg["run"]
    missed = miss_schedule(5001, r["miss_rate"], r["miss_burst"], r["miss_seed"])
    ex, rows = _run(cfg, missed)
    offline = simulate(cfg)
    np.testing.assert_array_equal(offline.missed, missed)
    assert rows.shape[0] == 5001  # held periods have their row too (ran = 0)
    np.testing.assert_array_equal(rows[:, COL["ran"]] == 0, missed)
    np.testing.assert_array_equal(rows[:, COL["u_applied"]], offline.u)
    np.testing.assert_array_equal(rows[:, COL["phi"]], offline.x[:, 0])
    assert ex.counters["missed_deadlines"] == missed.sum() > 100
    assert ex.counters["catch_up_steps"] == missed.sum()


def test_a_nan_angle_from_the_driver_faults_and_puts_0_v_on_the_pump() -> None:
    cfg = _cfg("plant.inject.kind=nan", "plant.inject.at=0.2", "plant.inject.ticks=50")
    ex, rows = _run(cfg)
    hold = int(cfg["controller"]["safety.hold_ticks"])  # the guard holds the last valid sample
    assert ex.status()["fault"] == "measurement"
    k = int(np.flatnonzero(rows[:, COL["faulted"]])[0])
    assert 2000 <= k <= 2000 + hold + 1  # the NaN arrives at tick 2000
    assert np.all(rows[k:, COL["u_applied"]] == 0.0) and np.all(rows[k:, COL["faulted"]] == 1.0)
    assert np.all(np.isfinite(rows[:, COL["u_applied"]]))  # nothing non-finite reached the pump


class _Broken(SimDriver):
    """The sim driver whose sensor raises at tick 1500; records whether it was powered off."""

    disabled = False

    def read(self, k: int, stamp_ns: int) -> float | None:
        if k == 1500:
            raise OSError("sensor bus timeout")
        return super().read(k, stamp_ns)

    def disable(self) -> None:
        self.disabled = True


def test_a_driver_exception_stops_the_loop_with_the_pump_off() -> None:
    cfg = _cfg()
    driver = _Broken({s: cfg[s] for s in ("plant", "run")})
    ex, ring = _executive(cfg, driver)
    ex.run(driver.n_ticks)
    assert "OSError: sensor bus timeout" in ex.stopped_early and "tick 1500" in ex.stopped_early
    assert driver.disabled and not ex.dsafety.armed
    assert ring.take()[1].shape[0] == 1500  # every tick before the error is in the ring


def test_an_e_stop_while_running_puts_0_v_on_the_pump_at_once() -> None:
    cfg = _cfg("controller.executive.block_ticks=0")  # tick by tick: a request at tick 2000
    ex, ring = _executive(cfg)
    step = ex.period_step

    def e_stop_at_2000(k: int, *args: int) -> bool:
        if k == 2000:
            ex.request("estop_on")
            ex._apply_requests(0)
        return step(k, *args)

    ex.period_step = e_stop_at_2000
    ex._hold_while_disarmed = lambda: False  # lockstep would hold time until re-armed
    ex.run(ex.driver.n_ticks)
    rows = ring.take()[1]
    assert rows.shape[0] == 2001  # tick 2000 ran, with 0 V; then time holds (stopped here)
    assert rows[1999, COL["u_applied"]] != 0.0 and rows[2000, COL["u_applied"]] == 0.0
    assert ex.dsafety.state == "estop"


def test_the_ring_counts_an_overflow_and_never_blocks() -> None:
    ring = TickRing(("a", "b"), 4)
    for i in range(6):
        ring.push(i, np.array([i, -i], dtype=float))
    assert ring.overflows == 2 and len(ring) == 4
    stamps, rows = ring.take()
    np.testing.assert_array_equal(stamps, [0, 1, 2, 3])
    np.testing.assert_array_equal(rows[:, 1], [0, -1, -2, -3])
    assert ring.push(9, np.array([9.0, 9.0])) and ring.take(limit=8)[0].tolist() == [9]


def test_a_shared_ring_is_read_by_name_from_another_mapping() -> None:
    ring = TickRing(("a",), 8, shared=True)
    try:
        other = TickRing.attach(ring.name, ("a",), 8)
        ring.push(5, np.array([2.5]))
        stamps, rows = other.take()
        assert stamps.tolist() == [5] and rows[0, 0] == 2.5 and len(ring) == 0
        ring.finish()
        assert other.done
        other.close()
    finally:
        ring.close()


PLUGIN = '''
from ehs_sim.drivers.sim import SimDriver


class QuietDriver(SimDriver):
    """A third party's driver: the simulator, reading 0 rad."""

    def read(self, k, stamp_ns):
        return 0.0


class NotADriver:
    pass
'''


def test_a_driver_plugin_registered_by_entry_point_is_found_and_loaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A distribution (here a bare .dist-info on sys.path) registers two drivers."""
    (tmp_path / "thirdparty_drivers.py").write_text(textwrap.dedent(PLUGIN))
    info = tmp_path / "thirdparty_drivers-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: thirdparty-drivers\nVersion: 1.0\n"
    )
    (info / "entry_points.txt").write_text(
        "[ehs_control.drivers]\nquiet = thirdparty_drivers:QuietDriver\n"
        "broken = thirdparty_drivers:NotADriver\nmissing = thirdparty_drivers:Nope\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert {"sim", "quiet", "broken"} <= set(available_drivers())
    cls = driver_class("quiet")
    assert cls.__name__ == "QuietDriver" and issubclass(cls, ActuatorDriver)
    cfg = _cfg()
    driver = cls({s: cfg[s] for s in ("plant", "run")})
    assert driver.read(0, 0) == 0.0
    with pytest.raises(ConfigError, match="is not an ActuatorDriver"):
        driver_class("broken")
    with pytest.raises(ConfigError, match="cannot be loaded"):
        driver_class("missing")
    with pytest.raises(ConfigError, match="not an installed driver plugin.*sim"):
        driver_class("canopen-nonexistent")
    sys.modules.pop("thirdparty_drivers", None)


def test_the_sim_driver_object_keeps_the_interface_contract() -> None:
    """What every driver object owes its shells, checked on ``sim`` directly (no DDS)."""
    cls = driver_class("sim")
    assert cls is SimDriver and cls.section == "plant" and cls.lockstep_capable
    cfg = _cfg()
    driver = cls({s: cfg[s] for s in (cls.section, *cls.extra_sections)})
    driver.open()
    assert driver.period == cfg["plant"]["period"] and driver.n_ticks == 5001
    y0 = driver.read(0, 0)
    assert isinstance(y0, float) and math.isfinite(y0)
    driver.enable()
    for k in range(100):  # 0 V held: the actuator stays where it is (friction holds it)
        assert driver.write(0.0, k, k * 100_000) is True
    assert abs(driver.read(100, 10_000_000) - y0) < 1e-3
    assert driver.hold(100, 10_000_000, 0.0) is True
    truth = np.zeros(6)
    assert driver.truth(101, truth) and np.all(np.isfinite(truth))
    extras = np.zeros(len(cls.record_fields))
    driver.record_extras(extras, 101)
    assert np.all(np.isfinite(extras))
    driver.disable()
    driver.close()
    assert isinstance(driver.health(), dict)


@pytest.mark.parametrize("blocks", [0, 1000])
def test_a_new_reference_table_takes_over_at_its_tick_and_not_after(blocks: int) -> None:
    """``("reference", first, table, generation)``: taken while tick ``first`` is ahead (the
    loop's tick is current in ``ex.k`` while it runs) and swapped in at that very tick (a
    compiled block ends before it), its rows before ``first - MAX_CATCH_UP`` never read;
    refused once ``first`` has passed or when planned from a reference no longer in force."""
    from ehs_control.core.safety import MAX_CATCH_UP

    cfg = _cfg(f"controller.executive.block_ticks={blocks}")
    ex, ring = _executive(cfg)
    step, block = ex.period_step, ex.run_block
    replies: list = []
    seen_k: list[int] = []

    def request_once() -> None:
        seen_k.append(ex.k)
        if not replies and ex.k >= 1000:
            table = ex.reference_table.copy()
            table[: 2500 - MAX_CATCH_UP] = np.nan  # what the planner's worker leaves unwritten
            table[2500:, 0] += 0.01  # a visible change of y_d from tick 2500 on
            ex.request(("reference", 2500, table, 0), replies.append)
            ex.request(("reference", ex.k - 1, table, 0), replies.append)  # already passed
            ex.request(("reference", 2600, table, 1), replies.append)  # planned from another
            replies.append((None, "requested"))

    ex.period_step = lambda *args: request_once() or step(*args)
    ex.run_block = lambda *args: request_once() or block(*args)
    ex.run(ex.driver.n_ticks)
    rows = ring.take()[1]
    if not blocks:
        assert seen_k[:1200] == list(range(1200))  # ex.k is the running tick
    assert [r[0] for r in replies] == [None, True, False, False], replies
    traj = trajectory_from_config(cfg["trajectory"])
    yd = traj.sample(np.arange(rows.shape[0]) * 1e-4)[:, 0]
    np.testing.assert_array_equal(rows[:2500, COL["yd"]], yd[:2500])
    np.testing.assert_allclose(rows[2500:, COL["yd"]], yd[2500:] + 0.01, atol=1e-15)
    assert ex.counters["trajectories_followed"] == 1


def test_a_wall_clock_loop_that_sleeps_through_a_new_references_start_logs_it_from_there() -> None:
    """Wall clock, a period that overruns so the loop wakes late past the start tick of a
    pending reference table: the ring's rows of the held periods carry the reference in force at
    each (the old before ``first``, the new from ``first`` on), as the lockstep loop's rows of an
    injected miss do, and the new one is followed from ``first``, not from the wake-up (before,
    the rows of the gap from ``first`` on carried the old one)."""
    import time

    from ehs_control.core.safety import MAX_CATCH_UP

    cfg = _cfg("controller.ros.clock_mode=wall", "run.duration=0.5")
    ex, ring = _executive(cfg)
    step = ex.period_step
    replies: list = []
    first = 0

    def stall_before_first(k: int, *args: object) -> bool:
        nonlocal first
        if k >= MAX_CATCH_UP and not first:  # (a loaded machine may miss that very tick)
            first = k + 600  # applied by the loop at its next tick, well before ``first``
            table = ex.reference_table.copy()
            table[: first - MAX_CATCH_UP] = np.nan  # what the planner's worker leaves unwritten
            table[first:, 0] += 0.01  # a visible change of y_d from tick ``first`` on
            ex.request(("reference", first, table, 0), replies.append)
        ok = step(k, *args)
        if ex.pending_table is not None and k >= first - 100:
            time.sleep(0.04)  # 400 periods: the loop wakes after ``first``
        return ok

    ex.period_step = stall_before_first
    ex.run(ex.driver.n_ticks)
    rows = ring.take()[1]
    assert replies and replies[0][0] is True, (replies, first, ex.counters)
    k = rows[:, COL["tick"]].astype(np.int64)
    np.testing.assert_array_equal(k, np.arange(k.size))  # a row for every tick, held or run
    held = rows[first - 1 : first + 2, COL["ran"]]
    assert (held == 0).all(), f"the premise: ticks around {first} were slept through: {held}"
    yd = trajectory_from_config(cfg["trajectory"]).sample(k * 1e-4)[:, 0]
    np.testing.assert_array_equal(rows[:first, COL["yd"]], yd[:first])
    np.testing.assert_allclose(rows[first:, COL["yd"]], yd[first:] + 0.01, atol=1e-15)
    assert ex.counters["trajectories_followed"] == 1


def _ring_rows(cfg, missed: np.ndarray | None = None) -> tuple[Executive, np.ndarray]:
    ex, ring = _executive(cfg)
    ex.run(ex.driver.n_ticks, missed)
    return ex, ring.take()[1]


@pytest.mark.parametrize(
    "case",
    [
        ("controller.law=ofnbsmc", "plant.noise.enabled=true", "plant.noise.power=1e-13"),
        # the controller's slew limit and the driver's voltage limit act now and then
        ("controller.law=ofnbsmc", "controller.safety.slew_limit=2e5"),
        ("controller.law=pid", "plant.safety.voltage_limit=30"),
        # a command pinned at the limit trips the saturation fault
        (
            "controller.law=pid",
            "controller.safety.voltage_limit=20",
            "controller.safety.saturation_time=0.01",
        ),
        (
            "controller.law=ofnbsmc",
            "plant.inject.kind=jump",
            "plant.inject.at=0.2",
            "plant.inject.ticks=5",
        ),
        ("controller.law=dual-eso-bsmc", "run.miss_rate=0.02", "run.miss_burst=4"),
    ],
    ids=["noise", "slew", "driver-limit", "saturation", "jump", "misses"],
)
def test_compiled_blocks_give_the_rows_of_the_tick_by_tick_loop(case: tuple[str, ...]) -> None:
    """Lockstep blocks against ``executive.block_ticks=0``: the same rows bit for bit and the
    same counters, also where a safety layer acts (the block is cut there)."""
    cfg = _cfg(*case)
    r = cfg["run"]
    missed = None
    if r["miss_rate"] > 0:
        missed = miss_schedule(5001, r["miss_rate"], r["miss_burst"], r["miss_seed"])
    ex_b, rows_b = _ring_rows(cfg.replace({"controller.executive.block_ticks": 700}), missed)
    ex_t, rows_t = _ring_rows(cfg.replace({"controller.executive.block_ticks": 0}), missed)
    np.testing.assert_array_equal(rows_b, rows_t)  # (NaN where NaN)
    assert ex_b.stopped_early == ex_t.stopped_early
    assert ex_b.status()["fault"] == ex_t.status()["fault"]
    assert ex_t.counters["block_ticks"] == 0 and ex_b.counters["block_ticks"] > 0
    for name in ("ticks", "missed_deadlines", "catch_up_steps", "faulted_ticks"):
        assert ex_b.counters[name] == ex_t.counters[name], name
    assert ex_b.csafety.guard.invalid_total == ex_t.csafety.guard.invalid_total
    if case[-1].startswith(("controller.safety.slew", "plant.safety.voltage", "plant.inject")):
        assert ex_b.counters["blocks_cut_short"] > 0  # the cut itself was exercised


def test_a_driver_that_changes_a_tick_runs_tick_by_tick() -> None:
    """Blocks run the engine's loop on the sim driver's own plant and noise, so any subclass
    (its own ``read``, ``fault``, or a plant of its own) runs tick by tick, and so does the wall
    clock."""
    cfg = _cfg()
    sections = {s: cfg[s] for s in ("plant", "run")}
    assert SimDriver(sections).block_capable

    class Faulty(SimDriver):
        @property
        def fault(self) -> str:  # type: ignore[override]
            return ""

    from ehs_sim.core.plant import Plant

    class OwnPlant(Plant):
        pass

    own = SimDriver(sections)
    own.plant = OwnPlant(cfg["plant"])
    for driver in (_Broken(sections), Faulty(sections), own):
        assert not driver.block_capable
    ex, _ = _executive(cfg, Faulty(sections))
    assert ex.block_ticks == 0
    wall = _cfg("controller.ros.clock_mode=wall")
    ex, _ = _executive(wall)
    assert ex.block_ticks == 0  # (a trajectory's lead would otherwise grow by a block)


def test_an_arm_before_the_wall_clocks_tick_0_is_answered_at_once() -> None:
    """Requests are applied while the loop waits for tick 0 (the reference's start), so an
    operator's arm is answered then, not seconds later at tick 0."""
    import threading
    import time

    cfg = _cfg("controller.ros.clock_mode=wall", "plant.safety.arm_on_start=false",
               "run.duration=0.01")  # fmt: skip
    ex, _ = _executive(cfg)
    ex.start_ns = time.time_ns() + 3_000_000_000
    loop = threading.Thread(target=ex.run, args=(ex.driver.n_ticks,))
    loop.start()
    answered: list[tuple[int, object]] = []
    done = threading.Event()
    time.sleep(0.2)
    ex.request("arm", lambda result: (answered.append((time.time_ns(), result)), done.set()))
    assert done.wait(10.0), "the arm was never answered"
    assert answered[0][1][0] is True, answered
    assert answered[0][0] < ex.start_ns  # before tick 0, not at it
    loop.join(20.0)
    assert not loop.is_alive() and ex.counters["ticks"] > 0 and ex.epoch_ns == ex.start_ns


def test_every_row_has_the_drivers_truth_and_state_ran_or_held() -> None:
    """The truth columns (written by the driver in place), leakage and load included, and the
    state code, on the periods that ran and on the held ones, against the plant's scenario."""
    cfg = _cfg("run.miss_rate=0.05", "run.miss_burst=3", "plant.scenario.leak_start=0.2",
               "plant.scenario.load_start=0.3")  # fmt: skip
    r = cfg["run"]
    missed = miss_schedule(5001, r["miss_rate"], r["miss_burst"], r["miss_seed"])
    ex, rows = _run(cfg, missed)
    offline = simulate(cfg)
    ct, tau = ex.driver.plant.scenario.at_ticks(np.arange(5001))
    assert ct[-1] > 0 and tau[-1] != 0 and ct[0] == tau[0] == 0  # the premise: both switch
    np.testing.assert_array_equal(rows[:, COL["ct"]], ct)
    np.testing.assert_array_equal(rows[:, COL["tau_load"]], tau)
    np.testing.assert_array_equal(rows[:, COL["phi"] : COL["phi"] + 4], offline.x)
    assert (rows[:, COL["state"]] == DRIVER_STATES.index("armed")).all()
    held = rows[:, COL["ran"]] == 0
    assert held.sum() > 100 and np.isnan(rows[held, COL["y_meas"]]).all()
    assert np.isnan(rows[held, COL["u_cmd"]]).all() and np.isfinite(rows[held, COL["phi"]]).all()


def test_the_ring_keeps_order_and_its_counts_over_many_wraps() -> None:
    ring = TickRing(("a",), 8, shared=True)
    try:
        reader = TickRing.attach(ring.name, ("a",), 8)
        got = []
        for i in range(100):
            assert ring.push(10 * i, np.array([float(i)]))
            if i % 5 == 4:
                stamps, rows = reader.take()
                assert stamps.tolist() == (10 * rows[:, 0]).astype(int).tolist()
                got += rows[:, 0].tolist()
        assert got == list(range(100)) and len(ring) == 0
        assert int(reader.ctl[0]) == int(ring.ctl[1]) == 100  # head and tail, seen by both
        for i in range(9):
            ring.push(i, np.array([0.0]))
        assert ring.overflows == reader.overflows == 1 and len(reader) == 8
        reader.close()
    finally:
        ring.close()
