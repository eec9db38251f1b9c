"""The ``canopen`` section of the canopen402 driver plugin (:mod:`ehs_control.driver.canopen402`,
a CiA 402 drive over CANopen) and of the simulated drive behind it (``ehs drive-sim``): the bus,
the drive's scales, the cycle, the heartbeats and the plausibility checks, then the actuator
side's safety settings every driver declares.

Registered on import (the driver module imports this one), and named in the entry-point group
``ehs_control.parameters`` so the schema has it before the driver is loaded: what a third-party
driver does for its own section (docs/drivers.md).
"""

from __future__ import annotations

import math

from ehs_control.core.params.registry import DRIVER_ORDER, register_section
from ehs_control.core.params.schema import Param
from ehs_control.core.safety_params import DRIVER_SAFETY

__all__ = ["CANOPEN_PARAMS", "SECTION"]

#: The section's name (the driver's node name).
SECTION = "canopen"

CANOPEN_PARAMS: list[Param] = [
    Param(
        "period",
        1.0e-4,
        "canopen402 node shell: the loop period (in the controller's process its period rules)",
        "s",
        0.0,
        0.1,
        True,
    ),
    Param(
        "cycle",
        2.0e-4,
        "bus cycle: SYNC + RPDO + TPDO every this long, a multiple of the loop period; the "
        "newest sample is held between. 0.2 ms (5 kHz) is the slowest C4 with the paper's "
        "gains holds; classic CAN at 1 Mbit/s needs 1 ms or more (see README)",
        "s",
        0.0,
        1.0,
        True,
    ),
    Param(
        "bus.interface",
        "virtual",
        "python-can interface: virtual (in-process, with the simulated drive), socketcan, "
        "pcan, kvaser, ixxat, remote (python-can-remote: ehs drive-sim's server), ...",
    ),
    Param("bus.channel", "ehs", "python-can channel (can0, PCAN_USBBUS1, ws://127.0.0.1:54701/)"),
    Param("bus.bitrate", 1000000, "CAN bit rate (ignored by virtual and remote)", "bit/s", 10000),
    Param(
        "bus.simulate",
        True,
        "the drive is the simulated one (bus.interface virtual: started in this process; "
        "remote: ehs drive-sim's), and a run lasts run.duration; false = a drive of its own "
        "on the bus (ignored on a hardware interface)",
    ),
    Param("node_id", 5, "the drive's CANopen node id", "", 1, 127),
    Param("master_id", 127, "the driver's own node id (heartbeat COB-ID 0x700 + id)", "", 1, 127),
    Param("eds", "", "the drive's EDS file; '' = the simulated drive's (config/ehs_drive.eds)"),
    Param(
        "mode",
        "cyclic_sync_velocity",
        "mode of operation (0x6060): cyclic_sync_velocity (9: target applied on SYNC) or "
        "profile_velocity (3)",
        choices=("cyclic_sync_velocity", "profile_velocity"),
    ),
    Param(
        "velocity_per_volt",
        1000.0,
        "target velocity (0x60FF) units per commanded volt: the pump's speed per volt in the "
        "drive's velocity unit (at least 0.1: a unit of 10 V or finer; times "
        "canopen.safety.voltage_limit it must fit the 32-bit target and the drive's 0x607F)",
        "1/V",
        0.1,
        float(2**31 - 1),
    ),
    Param(
        "counts_per_rad",
        1.0e7,
        "position actual value (0x6064) counts per radian of the actuator angle (at least 100:"
        " a count of 10 mrad or finer; at most (2^31 - 1) / pi, half a turn each way fits the "
        "32-bit value)",
        "1/rad",
        100.0,
        float((2**31 - 1) // math.pi),
    ),
    Param("angle_offset", 0.0, "angle = counts / counts_per_rad + angle_offset", "rad"),
    Param(
        "heartbeat.producer_time",
        0.1,
        "the drive's heartbeat period, written to 0x1017 at start",
        "s",
        0.001,
        65.0,
    ),
    Param(
        "heartbeat.consumer_time",
        0.35,
        "no heartbeat from the drive for this long -> driver fault (0 = not watched)",
        "s",
        0.0,
    ),
    Param(
        "heartbeat.master_time",
        0.1,
        "the driver's own heartbeat period; the drive is told (0x1016) to stop after 3.5 of "
        "them missed (0 = none)",
        "s",
        0.0,
        65.0,
    ),
    Param(
        "pdo_timeout",
        0.05,
        "no TPDO from the drive for this long while cycling -> driver fault (bus-off, lost "
        "drive); wall clock",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "lockstep_timeout",
        2.0,
        "lockstep: wait this long for the TPDO that answers a SYNC, then driver fault",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "frozen.timeout",
        0.5,
        "the position bit-identical this long while |u| >= frozen.voltage -> driver fault "
        "(a frozen encoder); 0 = not checked",
        "s",
        0.0,
    ),
    Param("frozen.voltage", 100.0, "see frozen.timeout", "V", 0.0),
    Param(
        "quick_stop.deceleration",
        1.0e4,
        "e-stop: the drive's quick-stop ramp (0x6085, written at start in velocity units/s), "
        "in commanded volts per second; the drive stays in quick stop active (0x605A = 6) "
        "until it reports the pump halted, then disable voltage",
        "V/s",
        0.0,
        None,
        True,
    ),
    Param(
        "quick_stop.timeout",
        0.5,
        "e-stop: disable voltage after this long in quick stop active even if the drive has "
        "not reported the pump halted",
        "s",
        0.0,
        None,
        True,
    ),
    Param("boot_timeout", 5.0, "at start: wait this long for the drive's SDO server", "s", 0.0),
    Param(
        "reset_on_open",
        True,
        "at start: NMT reset node, then wait (boot_timeout) for the drive's boot-up, so every "
        "session starts from the drive's power-on state (the simulated drive: its rig, plant "
        "included); false = take the drive as it is",
    ),
    Param(
        "ros.clock_mode",
        "wall",
        "canopen402 node shell: wall only (lockstep runs with the driver in the controller's "
        "process)",
        choices=("wall",),
    ),
    Param("ros.record", "", "canopen402 node shell: write its full-rate record here (.npz)"),
    Param(
        "ros.start_ns",
        0,
        "canopen402 node shell: system time [ns] of tick 0; 0 = the next period",
        "ns",
        0,
    ),
    Param(
        "ros.state_every",
        1,
        "canopen402 node shell: publish /ehs/driver/state every N ticks (0 = never)",
        "",
        0,
    ),
    *DRIVER_SAFETY,
]

register_section(SECTION, CANOPEN_PARAMS, order=DRIVER_ORDER)
