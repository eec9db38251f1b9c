"""The canopen402 driver against the simulated CiA 402 drive on python-can's virtual bus.

No hardware and no ROS: the driver object and the drive (``ehs_sim.drivers.cia402_drive``) in
this process, as ``-p driver:=canopen402`` runs them. References: the CiA 402 transition
numbers the drive logs, the object dictionary as the drive holds it after the driver's SDO
configuration, the plant's true angle, and the offline engine (``ehs simulate``).
"""

from __future__ import annotations

import itertools
import math
import threading
import time

import numpy as np
import pytest

pytest.importorskip("canopen")

from ehs_control.core.errors import ConfigError  # noqa: E402
from ehs_control.core.laws import Controller  # noqa: E402
from ehs_control.core.params import load_config  # noqa: E402
from ehs_control.core.reference import TickSampler  # noqa: E402
from ehs_control.core.trajectories import trajectory_from_config  # noqa: E402
from ehs_control.driver import cia402  # noqa: E402
from ehs_control.driver.canopen402 import Canopen402Driver  # noqa: E402
from ehs_control.driver.interface import available_drivers  # noqa: E402
from ehs_control.executive.loop import ROW_FIELDS, Executive  # noqa: E402
from ehs_control.executive.ring import TickRing  # noqa: E402
from ehs_control.ros.contract import DRIVER_STATES  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402

COL = {name: i for i, name in enumerate(ROW_FIELDS)}
H_NS = 100_000
_CHANNELS = itertools.count()


#: The bus's wall-clock heartbeats with room for a loaded machine, for lockstep runs (the
#: lockstep loop holds the GIL; under a CPU hog beside the suite's other worker the drive's
#: heartbeat came 350 ms late once, a driver fault in a 20 s run)
LOADED_HEARTBEATS = ("canopen.heartbeat.consumer_time=2.0", "canopen.heartbeat.master_time=0.3")


def _config(*overrides: str):
    channel = f"test-{next(_CHANNELS)}-{time.monotonic_ns()}"  # a bus of this test's own
    base = [f"canopen.bus.channel={channel}", "run.duration=2.0", "plant.noise.enabled=false"]
    return load_config([], [*base, *overrides])


@pytest.fixture
def open_driver():
    """``open_driver(*overrides, lockstep=True)``: an opened driver with its simulated drive."""
    opened: list[Canopen402Driver] = []

    def _open(*overrides: str, lockstep: bool = True) -> Canopen402Driver:
        drv = Canopen402Driver(_config(*overrides).as_dict())
        drv.lockstep = lockstep
        drv.open()
        opened.append(drv)
        return drv

    yield _open
    for drv in opened:
        drv.close()


def _cycles(drv: Canopen402Driver, n: int, u: float = 0.0, k0: int | None = None) -> int:
    """Run ``n`` bus cycles (read, write on each of their ticks); returns the next tick."""
    k = drv.read_cycle * drv.cycle_ticks + drv.cycle_ticks if k0 is None else k0
    for _ in range(n * drv.cycle_ticks):
        drv.read(k, k * H_NS)
        drv.write(u, k, k * H_NS)
        k += 1
    drv.read(k, k * H_NS)  # the last cycle's answer
    return k


def _wall_cycles(drv: Canopen402Driver, seconds: float, u: float = 0.0) -> None:
    """Cycle on the wall clock (one cycle per ``canopen.cycle``) for ``seconds``."""
    k = drv.read_cycle * drv.cycle_ticks + drv.cycle_ticks
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        drv.read(k, k * H_NS)
        drv.write(u, k, k * H_NS)
        k += drv.cycle_ticks
        time.sleep(drv.cycle_ticks * 1e-4)


def _until(condition, seconds: float = 2.0) -> None:
    end = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.005)


def test_the_plugin_is_installed() -> None:
    assert "canopen402" in available_drivers()


def test_start_configures_the_drive_by_sdo_and_waits_switched_on(open_driver) -> None:
    drv = open_driver("canopen.cycle=0.001", "canopen.mode=profile_velocity")
    drive = drv.drive_sim
    store = drive.node.data_store
    u32 = lambda i, s=0: int.from_bytes(store[i][s], "little")  # noqa: E731
    assert u32(0x1006) == 1000  # the cycle [us]
    assert int.from_bytes(store[0x1017][0], "little") == 100  # heartbeat [ms]
    assert u32(0x1016, 1) == (127 << 16) | 350  # watch master 127, 3.5 x 100 ms
    assert drive.mode == 3  # profile velocity
    assert [u32(0x1600, i) for i in (1, 2)] == [0x60400010, 0x60FF0020]
    assert [u32(0x1A00, i) for i in (1, 2, 3)] == [0x60410010, 0x60640020, 0x603F0010]
    assert u32(0x1400, 1) == 0x205 and u32(0x1800, 1) == 0x185  # enabled, node 5
    _until(lambda: drive.node.nmt.state == "OPERATIONAL")  # the NMT start is on its way
    assert drv.state == drive.state == cia402.SWITCHED_ON
    assert drive.transitions == [2, 3]
    assert drv.cycle_ticks == 10


def test_arming_disarming_and_the_e_stop_follow_cia402(open_driver) -> None:
    drv = open_driver()
    drive = drv.drive_sim
    drv.enable()
    _cycles(drv, 2, 12.345)
    assert drive.state == cia402.ENABLED and drive.transitions[-1] == 4
    assert drive.u == pytest.approx(12.345, abs=1e-3)  # target velocity in mV units
    drv.disable()  # disarm: disable operation
    _cycles(drv, 2, 12.345)
    assert drive.state == cia402.SWITCHED_ON and drive.transitions[-1] == 5 and drive.u == 0.0
    drv.enable()
    _cycles(drv, 2, -3.0)
    assert drive.u == pytest.approx(-3.0, abs=1e-3)
    drv.estop(True)  # quick stop, then disable voltage
    drv.disable()  # the shells disarm too: it must not undo the quick stop
    _cycles(drv, 3, 50.0)
    assert drive.transitions[-2:] == [11, 12] and drive.state == cia402.DISABLED
    assert drive.u == 0.0
    drv.enable()  # still e-stopped: stays off
    _cycles(drv, 3, 50.0)
    assert drive.state == cia402.DISABLED
    drv.estop(False)
    drv.enable()
    _cycles(drv, 4, 5.0)
    assert drive.transitions[-3:] == [2, 3, 4] and drive.u == pytest.approx(5.0, abs=1e-3)


def test_the_angle_arrives_through_the_encoder_scale_and_offset(open_driver) -> None:
    drv = open_driver("canopen.counts_per_rad=1000.0", "canopen.angle_offset=0.25")
    drv.enable()
    for _ in range(5):
        _cycles(drv, 20, 30.0)
        phi = drv.drive_sim.sim.plant.x[0]  # the angle the drive sampled at its last SYNC
        y = drv.read(drv.read_cycle * drv.cycle_ticks, 0)
        assert y == pytest.approx(round((phi - 0.25) * 1000.0) / 1000.0 + 0.25, abs=1e-12)
        assert abs(y - phi) <= 0.5e-3 + 1e-12


def _executive(cfg, drv: Canopen402Driver):
    traj = trajectory_from_config(cfg["trajectory"])
    ctl = Controller(cfg["controller"], traj.peak_speed())
    ring = TickRing(ROW_FIELDS, 1 << 18)
    h = float(cfg["controller"]["period"])
    return Executive(drv, cfg["controller"], cfg["canopen"], TickSampler(traj, h, 0.0), ctl, ring)


def _run_executive(
    cfg, lockstep: bool = True, drive_setup=None, stop_when=lambda ex: False
) -> tuple[Executive, np.ndarray]:
    drv = Canopen402Driver(cfg.as_dict())
    drv.lockstep = lockstep
    drv.open()
    try:
        if drive_setup is not None:
            drive_setup(drv.drive_sim)
        ex = _executive(cfg, drv)
        chunks = []
        thread = threading.Thread(target=ex.run, args=(drv.n_ticks,))
        thread.start()
        while thread.is_alive():
            thread.join(0.2)
            chunks.append(ex.ring.take()[1])
            ex.stop = ex.stop or stop_when(ex)
        chunks.append(ex.ring.take()[1])
    finally:
        drv.close()
    return ex, np.concatenate(chunks)


def test_lockstep_with_one_cycle_per_period_is_the_offline_engine() -> None:
    """A cycle of one control period: the drive samples, holds and steps as ``ehs simulate``;
    what is left is the encoder's quantisation (1e-7 rad per count)."""
    cfg = _config(
        "run.duration=0.5", "controller.ros.clock_mode=sim", "canopen.safety.arm_on_start=true",
        "canopen.cycle=0.0001", "plant.noise.enabled=true", *LOADED_HEARTBEATS,
    )  # fmt: skip
    ex, rows = _run_executive(cfg)
    offline = simulate(cfg)
    assert not ex.stopped_early and rows.shape[0] == offline.t.size == 5001
    assert np.max(np.abs(rows[:, COL["y_meas"]] - offline.y_meas)) < 2e-7
    e_bus = rows[1000:, COL["y_meas"]] - rows[1000:, COL["yd"]]
    e_sim = offline.y_meas[1000:] - offline.ref[1000:, 0]
    assert np.sqrt(np.mean(e_bus**2)) == pytest.approx(np.sqrt(np.mean(e_sim**2)), rel=0.02)


def test_a_drive_fault_latches_the_controllers_fault_and_holds_zero_volts() -> None:
    cfg = _config(
        "run.duration=0.3", "controller.ros.clock_mode=sim", "canopen.safety.arm_on_start=true",
        *LOADED_HEARTBEATS,
    )  # fmt: skip
    ex, rows = _run_executive(
        cfg.replace(["plant.inject.drive_fault=over_current", "plant.inject.at=0.1"])
    )
    assert ex.stopped_early.startswith("driver fault: drive 5 in fault: error 0x2310")
    assert ex.csafety.latch.fault.code == "driver_fault"
    assert "0x2310" in ex.csafety.latch.fault.message
    assert ex.driver.fault and ex.dsafety.state == "fault"
    t = rows[:, COL["tick"]] * 1e-4
    assert np.any(rows[t < 0.1, COL["u_applied"]] != 0.0)
    last = rows[-1]  # lockstep: a simulation with a faulted drive ends
    assert last[COL["u_applied"]] == 0.0 and last[COL["faulted"]] == 1.0
    assert last[COL["state"]] == DRIVER_STATES.index("fault")
    assert 0.1 <= t[-1] <= 0.1 + 3 * 2e-4  # caught within the cycle that reported it
    ok, why = ex.dsafety.arm(0)
    assert not ok and "0x2310" in why


def test_fault_reset_clears_a_gone_fault_and_not_a_persisting_one(open_driver) -> None:
    drv = open_driver()
    drv.enable()
    _cycles(drv, 2, 10.0)
    drv.drive_sim.inject("over_current")
    _cycles(drv, 2, 10.0)
    assert "0x2310" in drv.fault and "Current" in drv.fault
    assert drv.drive_sim.u == 0.0
    assert drv.reset_fault().endswith("fault reset sent to the drive")
    _cycles(drv, 6, 10.0)
    assert "0x2310" in drv.fault  # still over-current: the drive stays in fault
    drv.drive_sim.inject("none")
    drv.reset_fault()
    _cycles(drv, 6, 10.0)
    assert drv.fault == "" and 15 in drv.drive_sim.transitions
    drv.disable()
    drv.enable()
    _cycles(drv, 4, 10.0)
    assert drv.drive_sim.state == cia402.ENABLED and drv.drive_sim.u == pytest.approx(10.0)


def test_a_lost_heartbeat_is_a_driver_fault(open_driver) -> None:
    # margins for a loaded machine: a heartbeat thread can wait for the GIL for a while
    drv = open_driver("canopen.heartbeat.producer_time=0.05", "canopen.heartbeat.consumer_time=0.5")
    _wall_cycles(drv, 1.0)
    assert drv.fault == ""  # heartbeats coming
    drv.drive_sim.inject("lost_heartbeat")
    _wall_cycles(drv, 1.5)
    assert drv.fault.startswith("no heartbeat from drive 5")


def test_bus_off_is_a_driver_fault_on_the_wall_clock_and_in_lockstep(open_driver) -> None:
    # (the heartbeat watch well beyond: a bus-off stops the heartbeat too, and at 0.35 s it
    # raced the TPDO watch's 0.3 s by the phase of the drive's last beat)
    drv = open_driver(
        "canopen.pdo_timeout=0.3", "canopen.heartbeat.consumer_time=2.0", lockstep=False
    )
    _wall_cycles(drv, 0.6)
    assert drv.fault == ""
    drv.drive_sim.inject("bus_off")
    _wall_cycles(drv, 1.0)
    assert "no TPDO from drive 5" in drv.fault
    drv = open_driver("canopen.lockstep_timeout=0.2")
    _cycles(drv, 3)
    drv.drive_sim.inject("bus_off")
    _cycles(drv, 2)
    assert drv.fault.startswith("no TPDO answered SYNC")


def test_a_frozen_position_while_driving_is_a_driver_fault(open_driver) -> None:
    drv = open_driver("canopen.frozen.timeout=0.05", "canopen.frozen.voltage=5.0")
    drv.enable()
    _cycles(drv, 500, 10.0)  # 0.1 s driven: moving, no fault
    assert drv.fault == ""
    drv.drive_sim.inject("frozen_position")
    _cycles(drv, 500, 10.0)
    assert drv.fault.startswith("position frozen")
    drv = open_driver("canopen.frozen.timeout=0.05", "canopen.frozen.voltage=5.0")
    drv.enable()
    drv.drive_sim.inject("frozen_position")
    _cycles(drv, 500, 1.0)  # below frozen.voltage: a resting actuator is no fault
    assert drv.fault == ""


def test_the_drive_stops_when_the_masters_heartbeat_stops(open_driver) -> None:
    drv = open_driver("canopen.heartbeat.master_time=0.1")  # the drive watches 350 ms
    drv.enable()
    _wall_cycles(drv, 0.6, 10.0)
    assert drv.drive_sim.state == cia402.ENABLED
    drv.heartbeat_task.stop()  # the master process "dies"
    _wall_cycles(drv, 1.2, 10.0)
    assert drv.drive_sim.state == cia402.FAULT and drv.drive_sim.error_code == 0x8130
    assert "0x8130" in drv.fault and drv.drive_sim.u == 0.0


def test_no_drive_on_the_bus_and_bad_settings_are_named() -> None:
    cfg = _config("canopen.bus.simulate=false", "canopen.boot_timeout=0.3")
    drv = Canopen402Driver(cfg.as_dict())
    with pytest.raises(ConfigError, match="drive 5 does not answer .* canopen.boot_timeout"):
        drv.open()
    with pytest.raises(ConfigError, match="canopen.cycle = 0.00015 s must be a whole multiple"):
        Canopen402Driver(_config("canopen.cycle=0.00015").as_dict())
    with pytest.raises(ConfigError, match="canopen.eds"):
        Canopen402Driver(_config("canopen.eds=/nonexistent.eds").as_dict()).open()
    with pytest.raises(ConfigError, match="canopen.bus.interface = 'nosuchbus'"):
        Canopen402Driver(_config("canopen.bus.interface=nosuchbus").as_dict()).open()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("period", "cycle", "duration"), [(1e-4, 2e-4, 20.0), (1e-3, 1e-3, 14.0)], ids=["10k", "1k"]
)
def test_c4_closed_loop_through_the_bus(period: float, cycle: float, duration: float) -> None:
    """The paper's low trajectory, C4 through the bus in lockstep, the sample held between
    cycles: at 10 kHz over a 5 kHz cycle, and at the 1 kHz a classic CAN bus carries (loop =
    cycle = plant step, the exact discretisation: issue 27) through the leakage and load
    switches; stable and as accurate as the same run on the sim driver."""
    cfg = _config(
        f"run.duration={duration}", "controller.ros.clock_mode=sim",
        "canopen.safety.arm_on_start=true", f"canopen.cycle={cycle}", f"canopen.period={period}",
        f"controller.period={period}", f"plant.period={period}", "plant.noise.enabled=true",
        *LOADED_HEARTBEATS,
    )  # fmt: skip
    ex, rows = _run_executive(cfg)
    offline = simulate(cfg)
    ticks = round(duration / period) + 1
    assert not ex.stopped_early and not ex.driver.fault and rows.shape[0] == ticks
    window = slice(round(1.0 / period), None)
    e_bus = rows[window, COL["y_meas"]] - rows[window, COL["yd"]]
    e_sim = offline.y_meas[window] - offline.ref[window, 0]
    rmse_bus, rmse_sim = (math.degrees(float(np.sqrt(np.mean(e**2)))) for e in (e_bus, e_sim))
    print(f"C4, low, {duration:g} s, h {period:g} s: RMSE {rmse_bus:.4f} deg through the bus, "
          f"{rmse_sim:.4f} deg sim driver")  # fmt: skip
    assert offline.stopped_early is None
    assert rmse_bus < 1.5 * rmse_sim
    assert np.max(np.abs(rows[:, COL["u_applied"]])) < 1000.0


def test_the_worked_real_drive_parameter_file_is_valid() -> None:
    """README's example for a real drive: valid, and consistent (periods, cycle, no simulation)."""
    from pathlib import Path

    from ehs_control.core.laws import resolve_discretisation

    path = Path(__file__).resolve().parents[2] / "config" / "canopen_drive.yaml"
    cfg = load_config([path])
    assert cfg["controller"]["driver"] == "canopen402"
    assert cfg["controller"]["law"] == "ofnbsmc"  # the paper's law at the bus's 1 kHz
    assert resolve_discretisation(cfg["controller"]) == "exact"
    assert cfg["canopen"]["period"] == cfg["controller"]["period"] == cfg["canopen"]["cycle"]
    drv = Canopen402Driver(cfg.as_dict())  # not opened: there is no can0 here
    assert drv.cycle_ticks == 1 and not drv.simulated and drv.n_ticks is None


def test_ehs_drive_sim_serves_on_loopback_and_stops_on_its_own() -> None:
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "ehs_sim.cli.main", "drive-sim", "--port", "0", "--quiet"]
    done = subprocess.run([*cmd, "--duration", "1"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "ws://127.0.0.1:" in done.stdout and "canopen.bus.interface:=remote" in done.stdout
    bad = subprocess.run([*cmd, "--inject", "meltdown"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "meltdown" in bad.stderr


def test_each_session_on_a_running_drive_starts_from_its_power_on_state() -> None:
    """A drive that outlives its masters (``ehs drive-sim``): the driver's NMT reset node at
    open gives each session the same fresh rig (drive state, plant, tick 0), and a second
    session's cycles equal the first's; with ``canopen.reset_on_open=false`` the plant goes on
    from where the last session left it."""
    from ehs_sim.drivers.cia402_drive import SimulatedCia402Drive

    cfg = _config("canopen.bus.simulate=false", "plant.noise.enabled=true")
    drive = SimulatedCia402Drive(cfg.as_dict()).start()
    try:

        def session(*overrides: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            """The plant at open, after 200 cycles at 20 V, after close (the disable's cycle)."""
            c = cfg.replace(list(overrides))  # key=value texts, as --set
            drv = Canopen402Driver(c.as_dict())
            drv.lockstep = True
            drv.open()
            try:
                start = drive.truth()
                drv.enable()
                _cycles(drv, 200, 20.0)
                end = drive.truth()
            finally:
                drv.close()
            return start, end, drive.truth()

        start1, end1, left1 = session()
        assert end1[0] > start1[0] + 0.01  # the plant moved
        start2, end2, left2 = session()
        assert drive.resets["node"] == 2
        np.testing.assert_array_equal(start2, start1)
        np.testing.assert_array_equal(end2, end1)  # the same cycles, bit for bit
        start3, end3, _ = session("canopen.reset_on_open=false")
        assert drive.resets["node"] == 2
        np.testing.assert_array_equal(start3, left2)  # taken as the last session left it
        assert end3[0] > left2[0] + 0.01
        # reset communication: the communication objects (0x1000-0x1FFF) as the EDS has them,
        # the rig as it is
        drv = Canopen402Driver(cfg.replace(["canopen.reset_on_open=false"]).as_dict())
        drv.open()
        assert 0x1006 in drive.node.data_store  # the cycle the driver wrote
        before = drive.truth()
        drv.node.nmt.state = "RESET COMMUNICATION"
        _until(
            lambda: drive.resets["communication"] == 1 and drive.node.nmt.state == "PRE-OPERATIONAL"
        )
        assert 0x1006 not in drive.node.data_store
        np.testing.assert_array_equal(drive.truth(), before)
        drv.close()
        # a fault scheduled for every power-on (ehs drive-sim --inject) comes back each session
        drive.inject_at("over_current", 0.005, every_power_on=True)
        for _ in range(2):
            drv = Canopen402Driver(cfg.as_dict())
            drv.lockstep = True
            drv.open()
            drv.enable()
            _cycles(drv, 40, 5.0)
            assert "0x2310" in drv.fault
            drv.close()
    finally:
        drive.stop()


def test_a_frozen_encoder_is_caught_from_the_motion_the_voltage_gives() -> None:
    """The encoder freezes at 0.5 s (C4, low trajectory, lockstep): the controller, seeing no
    motion, drives the pump harder; the actuator side's motion check latches a sensor fault
    within 50 ms, the actuator still well inside its range, and from that tick on the pump
    gets 0 V. (Before the check: up to 300 V for 286 ms, until the actuator left its range.)"""
    cfg = _config(
        "run.duration=0.8", "controller.ros.clock_mode=sim", "canopen.safety.arm_on_start=true",
        "plant.noise.enabled=true", "plant.inject.drive_fault=frozen_position",
        "plant.inject.at=0.5", *LOADED_HEARTBEATS,
    )  # fmt: skip
    ex, rows = _run_executive(cfg)
    t = rows[:, COL["tick"]] * 1e-4
    assert ex.stopped_early.startswith("sensor fault: the angle moved"), ex.stopped_early
    assert "frozen" in ex.csafety.latch.fault.message
    assert ex.csafety.latch.fault.code == "sensor_fault" and ex.dsafety.state == "fault"
    print(f"frozen at 0.5 s: sensor fault at {t[-1]:.4f} s; {ex.stopped_early}")
    assert 0.5 < t[-1] < 0.55  # within 50 ms of the freeze
    faulted = rows[:, COL["state"]] == DRIVER_STATES.index("fault")
    assert faulted.any() and np.all(rows[faulted, COL["u_applied"]] == 0.0)
    assert np.all(rows[t < 0.5, COL["state"]] == DRIVER_STATES.index("armed"))
    drive = ex.driver.drive_sim
    assert abs(drive.truth()[0]) < 0.8 and drive.error_code != 0xFF01  # the range: 1.2 rad


def test_absurd_scales_are_refused_at_start_with_the_parameter_named(open_driver) -> None:
    for bad in ("canopen.counts_per_rad=1e-9", "canopen.velocity_per_volt=1e12"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            _config(bad)
    # the 32-bit target velocity at the voltage limit
    with pytest.raises(ConfigError, match="velocity_per_volt = 3e.06 times .*voltage_limit"):
        Canopen402Driver(_config("canopen.velocity_per_volt=3e6").as_dict())
    # the drive's own max profile velocity (0x607F = 1e7 in the simulated drive's EDS)
    with pytest.raises(ConfigError, match="beyond the drive's max profile velocity 0x607F"):
        open_driver("canopen.velocity_per_volt=2e4")
    open_driver("canopen.velocity_per_volt=1e4")  # 1e7 at 1000 V: just fits


def _eds_without(tmp_path, *indices: int) -> str:
    """The simulated drive's EDS with the objects ``indices`` (and their sub-indices) cut."""
    import re

    from ehs_control.driver.canopen402 import default_eds

    text = default_eds().read_text()
    for index in indices:
        text = re.sub(rf"\n\[{index:04X}(sub\d+)?\]\n(?:[^\[\n][^\n]*\n)*", "\n", text)
    path = tmp_path / f"without-{'-'.join(f'{i:04X}' for i in indices)}.eds"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("index", [0x1006, 0x1017, 0x605A, 0x6085, 0x607F])
def test_an_optional_object_absent_is_skipped_with_its_reason(tmp_path, caplog, index: int) -> None:
    """The driver's EDS (a vendor's) lacks an optional object: skipped with the reason logged;
    the drive (the simulated one, with its full dictionary) is driven as before."""
    from ehs_sim.drivers.cia402_drive import SimulatedCia402Drive

    cfg = _config("canopen.bus.simulate=false")
    drive = SimulatedCia402Drive(cfg.as_dict()).start()
    drv = Canopen402Driver(cfg.replace([f"canopen.eds={_eds_without(tmp_path, index)}"]).as_dict())
    drv.lockstep = True
    try:
        with caplog.at_level("WARNING", logger="ehs_control.driver.canopen402"):
            drv.open()
        assert index not in drv.node.object_dictionary
        assert any(note.startswith(f"0x{index:04X} absent (") for note in drv.skipped)
        assert f"0x{index:04X} absent" in caplog.text
        assert index not in drive.node.data_store  # not written
        drv.enable()
        _cycles(drv, 5, 20.0)  # and it runs
        assert drv.fault == "" and drive.u == pytest.approx(20.0)
    finally:
        drv.close()
        drive.stop()


@pytest.mark.parametrize("index", [0x6064, 0x6040, 0x60FF, 0x1A00])
def test_a_mandatory_object_absent_fails_at_start_naming_it(tmp_path, index: int) -> None:
    eds = _eds_without(tmp_path, index)
    drv = Canopen402Driver(_config(f"canopen.eds={eds}").as_dict())
    with pytest.raises(ConfigError, match=f"lacks 0x{index:04X} \\("):
        drv.open()


def test_an_unreadable_eds_fails_at_start_naming_the_file(tmp_path) -> None:
    for name, data in (("binary.eds", bytes(range(256)) * 8), ("no-sections.eds", b"\x00[1000]\n")):
        path = tmp_path / name
        path.write_bytes(data)
        drv = Canopen402Driver(_config(f"canopen.eds={path}").as_dict())
        with pytest.raises(ConfigError, match=f"canopen.eds = '{path}': cannot read the EDS"):
            drv.open()


def test_the_e_stop_is_a_quick_stop_on_the_drives_ramp_then_disable_voltage(open_driver) -> None:
    """CiA 402 quick stop: 0x605A = 6 and 0x6085 written at start; on the e-stop the drive
    ramps the pump down at the deceleration (here 1e5 V/s: 20 V per 0.2 ms cycle) in *quick
    stop active*, and only once it reports the pump halted does the master disable voltage."""
    drv = open_driver("canopen.quick_stop.deceleration=1e5")
    drive = drv.drive_sim
    store = drive.node.data_store
    assert int.from_bytes(store[0x605A][0], "little", signed=True) == 6
    assert int.from_bytes(store[0x6085][0], "little") == round(1e5 * 1000)  # units/s
    drv.enable()
    _cycles(drv, 3, 300.0)
    assert drive.state == cia402.ENABLED and drive.u == pytest.approx(300.0)
    drv.estop(True)
    drv.disable()
    states, volts = [], []
    for _ in range(25):
        _cycles(drv, 1, 300.0)
        states.append(drive.state)
        volts.append(drive.u)
    ramp = [v for v, s in zip(volts, states, strict=True) if s == cia402.QUICK_STOP and v > 0]
    assert ramp == pytest.approx([300.0 - 20.0 * (i + 1) for i in range(len(ramp))])
    assert len(ramp) == 14  # 300 V down to 20 V, then 0 V (halted)
    halted = states.index(cia402.DISABLED)
    assert states[: len(ramp) + 1] == [cia402.QUICK_STOP] * (len(ramp) + 1)
    assert volts[len(ramp)] == 0.0 and halted <= len(ramp) + 3
    assert drive.transitions[-2:] == [11, 12] and set(volts[halted:]) == {0.0}


def test_a_quick_stop_that_never_halts_is_ended_by_its_timeout(open_driver) -> None:
    drv = open_driver("canopen.quick_stop.deceleration=1.0", "canopen.quick_stop.timeout=0.01")
    drive = drv.drive_sim
    drv.enable()
    _cycles(drv, 3, 300.0)
    drv.estop(True)
    seen = []
    for _ in range(80):
        _cycles(drv, 1, 300.0)
        seen.append((drive.state, drv.stamp_ns))  # (the stamp of the last cycle sent)
    states = [state for state, _ in seen]
    entered = seen[states.index(cia402.QUICK_STOP)][1]
    left = seen[states.index(cia402.DISABLED)][1]
    assert drive.u == 0.0 and drive.transitions[-2:] == [11, 12] and drive.u == 0.0
    assert 0.01 <= (left - entered) / 1e9 <= 0.01 + 0.001  # the timeout, within a few cycles


def test_a_target_velocity_written_by_sdo_is_honoured(open_driver) -> None:
    drv = open_driver()
    drive = drv.drive_sim
    drv.enable()
    _cycles(drv, 3, 0.0)
    assert drive.state == cia402.ENABLED
    drv.node.sdo[0x60FF].raw = 12345  # 12.345 V at 1000 units per volt
    assert drv.node.sdo[0x60FF].raw == 12345  # read back
    drv.tpdo_event.clear()
    drv.network.sync.transmit()  # a SYNC with no RPDO before it: the SDO's value is in force
    assert drv.tpdo_event.wait(5.0)
    assert drive.u == pytest.approx(12.345)
