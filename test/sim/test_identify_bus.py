"""``ehs identify`` on a log recorded through the CANopen driver: the bus's sample-and-hold
timing (:class:`ehs_sim.identify.data.BusTiming`) found in the log and modelled.

The log is the in-process executive's (lockstep) on the ``canopen402`` driver and the simulated
CiA 402 drive on the virtual bus, 10 kHz loop over a 5 kHz bus cycle, written as the executive's
streamer writes it. The reference is the drive's plant (``plant.*``), mapped to the groups the
angle identifies; the fit never sees it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("canopen")
pytest.importorskip("mcap")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_control.driver.canopen402 import Canopen402Driver  # noqa: E402
from ehs_sim.drivers.lockstep_log import run_lockstep_log  # noqa: E402
from ehs_sim.identify.data import BusTiming, apply_timing, bus_timing, load_record  # noqa: E402
from ehs_sim.identify.model import group_values  # noqa: E402
from ehs_sim.identify.run import identify  # noqa: E402

FREE = ("leak_coefficient", "viscous_friction", "coulomb_friction")
#: the plant behind the drive: leakage x2, friction x1.5 (J, beta as configured); a 2 s chirp
PLANT = (
    "plant.leak_coefficient=8.534e-12", "plant.viscous_friction=15.0",
    "plant.coulomb_friction=15.0", "plant.scenario.leak_start=0.0",
    "plant.scenario.load_start=1e9", "trajectory.kind=chirp", "trajectory.chirp.f0=1.0",
    "trajectory.chirp.f1=4.0", "trajectory.chirp.duration=2.0", "trajectory.chirp.taper=0.2",
    "trajectory.chirp.amplitude=0.15", "run.duration=2.0",
)  # fmt: skip


def _record_through_the_bus(path: Path, *settings: str):
    """C4 through canopen402 in lockstep, written as the executive's streamer writes it."""
    cfg = load_config([], [
        f"canopen.bus.channel=ident-{time.monotonic_ns()}", "controller.ros.clock_mode=sim",
        "canopen.safety.arm_on_start=true", "canopen.safety.motion.window=0", *PLANT, *settings,
        # the bus's wall-clock heartbeats with room for a loaded machine (as test_canopen402)
        "canopen.heartbeat.consumer_time=2.0", "canopen.heartbeat.master_time=0.3",
    ])  # fmt: skip
    drv = Canopen402Driver(cfg.as_dict())
    ex, _ = run_lockstep_log(cfg, drv, "canopen", path, drv.n_ticks)
    assert not ex.stopped_early
    return cfg


def test_the_bus_cycle_is_found_from_held_samples_and_its_hold_applied() -> None:
    rng = np.random.default_rng(3)
    fresh = rng.normal(size=60)
    y = np.repeat(fresh, 3)[1:]  # a cycle of 3 ticks whose first tick is tick 2 (mod 3)
    y[40] = np.nan  # a gap does not hide it
    u = np.arange(y.size, dtype=float)
    timing = bus_timing(y)
    assert timing == BusTiming(3, 2)
    yy, uu = apply_timing(y, u, timing)
    k = np.arange(y.size)
    first = k - (k - 2) % 3
    assert np.isnan(yy[k != first]).all() and np.isnan(uu[:2]).all()
    np.testing.assert_array_equal(yy[k == first], y[k == first])
    np.testing.assert_array_equal(uu[2:], first[2:].astype(float))
    late = apply_timing(y, u, BusTiming(3, 2, delay=1))[1]
    np.testing.assert_array_equal(late[5:], first[5:] - 3.0)
    assert bus_timing(rng.normal(size=200)) == BusTiming()  # a fresh sample every tick


def test_a_log_through_the_canopen_driver_identifies_as_an_offline_one(tmp_path: Path) -> None:
    """10 kHz loop over a 5 kHz bus: half the samples held, the voltage of every second tick
    never applied; with the bus timing found and modelled, the groups come within 1 % (the
    issue's target: 5 %) and the residual is the measurement noise (sigma 3.2 urad)."""
    path = tmp_path / "can.mcap"
    cfg = _record_through_the_bus(path)
    record = load_record(path)
    assert record.timing == BusTiming(2, 0)
    ident = identify([path], free=FREE, fit_seconds=1.0)
    truth = group_values({k: float(v) for k, v in cfg["plant"].items() if isinstance(v, float)})
    got = group_values(ident.estimate)
    errors = {g: got[g] / truth[g] - 1.0 for g in ("leak_time", "viscous_per_inertia",
                                                    "coulomb_per_inertia")}  # fmt: skip
    assert all(abs(e) < 0.01 for e in errors.values()), errors
    assert ident.result.rms < 5e-6
    assert ident.nrmse and min(ident.nrmse) > 99.0
