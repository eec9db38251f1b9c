"""The canopen402 driver under ROS: its topic shell passes the driver conformance suite, and
``ehs up --driver canopen402`` runs the whole chain (simulated drive in ``ehs drive-sim``, the
bus over python-can-remote, the driver and the controller in one process, the log)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("canopen")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_control.driver.conformance import *  # noqa: E402, F403 - the suite's tests and fixtures
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.stack.launch import up

ROOT = Path(__file__).resolve().parents[2]
PUMP_DRIVER = Path(sys.prefix) / "lib" / "ehs_control" / "pump_driver"
#: heartbeats with room for a loaded machine (two Python processes and their bus threads)
MARGINS = ["canopen.heartbeat.consumer_time=2.0", "canopen.heartbeat.master_time=0.3"]


@pytest.fixture
def driver_command() -> list[str]:
    """The conformance suite's driver: canopen402 with its simulated drive in the process."""
    args = ["-p", "driver:=canopen402", "-p", "run.duration:=600.0", "-p", "cycle:=0.001"]
    # the bus watchdogs with room for a loaded machine (the simulated drive is a thread here)
    args += ["-p", "pdo_timeout:=1.0", "-p", "heartbeat.consumer_time:=2.0"]
    args += ["-p", "heartbeat.master_time:=0.3"]
    return [str(PUMP_DRIVER), "--ros-args", *args]


@pytest.fixture
def driver_node() -> str:
    return "canopen"


def test_ehs_up_through_the_bus_is_the_offline_engine_at_one_cycle_per_period(
    ros_env, tmp_path: Path
) -> None:
    """Lockstep, a cycle of one control period: ``ehs simulate``'s run, to the encoder's
    resolution (1e-7 rad per count), although every sample and command crossed a CAN bus
    between two processes."""
    overrides = ["controller.law=ofnbsmc", "run.duration=1.0", "canopen.cycle=0.0001", *MARGINS]
    cfg = load_config([ROOT / "config" / "ehs.yaml"], overrides)
    res = up(cfg, tmp_path, mode="sim", driver="canopen402", plots=False)
    assert res.result.stopped_early is None, res.result.stopped_early
    assert res.nodes["driver"] == "canopen402"
    offline = simulate(cfg)
    assert res.result.y_meas.size == offline.y_meas.size == 10001
    assert np.max(np.abs(res.result.y_meas - offline.y_meas)) < 2e-7
    assert (tmp_path / "logs" / "drive-sim.log").exists()
    ctl = res.nodes["controller"]
    assert ctl["bus_cycles"] == 10001 and ctl["driver_faults"] == 0


def test_a_drive_fault_ends_a_lockstep_run_with_its_code(ros_env, tmp_path: Path) -> None:
    overrides = ["run.duration=1.0", "plant.inject.drive_fault=over_current", "plant.inject.at=0.3"]
    overrides += MARGINS
    cfg = load_config([ROOT / "config" / "ehs.yaml"], overrides)
    res = up(cfg, tmp_path, mode="sim", driver="canopen402", plots=False)
    assert "driver fault" in res.result.stopped_early and "0x2310" in res.result.stopped_early
    assert 0.3 <= res.result.t[-1] < 0.31


def test_the_pump_driver_node_names_its_plugins_and_parameters(ros_env) -> None:
    done = subprocess.run([str(PUMP_DRIVER)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "canopen402" in done.stderr
    assert "Traceback" not in done.stderr
    done = subprocess.run(
        [str(PUMP_DRIVER), "--help", "--ros-args", "-p", "driver:=canopen402"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0 and "velocity_per_volt" in done.stdout
    done = subprocess.run(
        [str(PUMP_DRIVER), "--ros-args", "-p", "driver:=canopen402", "-p", "node_id:=300"],
        capture_output=True, text=True, timeout=60, env=ros_env,
    )  # fmt: skip
    assert done.returncode == 2 and "node_id" in done.stderr and "Traceback" not in done.stderr


def test_a_bad_eds_stops_the_node_with_the_reason_not_a_traceback(ros_env, tmp_path) -> None:
    """A binary EDS, or one without the position actual value 0x6064 (README: issue found
    from outside): exit 2 naming the file or the object."""
    from ehs_control.driver.canopen402 import default_eds

    binary = tmp_path / "binary.eds"
    binary.write_bytes(bytes(range(256)) * 4)
    text = default_eds().read_text()
    cut = text.index("[6064]")
    lacking = tmp_path / "no-6064.eds"
    lacking.write_text(text[:cut] + text[text.index("[606C]") :])
    for eds, why in ((binary, "cannot read the EDS"), (lacking, "lacks 0x6064")):
        done = subprocess.run(
            [str(PUMP_DRIVER), "--ros-args", "-p", "driver:=canopen402", "-p", f"eds:={eds}"],
            capture_output=True, text=True, timeout=120, env=ros_env,
        )  # fmt: skip
        assert done.returncode == 2, done.stderr[-2000:]
        assert why in done.stderr and "Traceback" not in done.stderr


@pytest.mark.realtime  # the drive is simulated at one cycle per SYNC of the wall clock
def test_a_drive_fault_in_the_topic_shell_holds_zero_volts_in_state_fault(driver) -> None:
    """Over-current in the drive at 1 s (its simulated time: one cycle per SYNC, about the wall
    clock): the shell's state goes to ``fault``, 0 V, arming is refused with the drive's code;
    ~/reset answers, and while the cause persists the fault stays."""
    from ehs_control.driver.conformance import WAIT_S, U, _now
    from ehs_control.ros.contract import DRIVER_STATES

    _, probe = driver(**{"plant.inject.drive_fault": "over_current", "plant.inject.at": 1.0})
    probe.send(U)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    fault = DRIVER_STATES.index("fault")
    seen = probe.wait_for(lambda s: s[3] == fault, _now(), WAIT_S)
    assert seen is not None and seen[2] == 0.0
    ok, message = probe.call("arm")
    assert not ok and "0x2310" in message
    ok, message = probe.call("reset")
    assert ok and "fault reset sent to the drive" in message
    time.sleep(0.5)
    assert probe.wait_for(lambda s: s[3] == fault, _now(), WAIT_S)  # the over-current persists
    assert not probe.call("arm")[0]
