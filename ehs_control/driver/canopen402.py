"""The ``canopen402`` driver plugin: a CiA 402 servo drive over CANopen (``canopen`` on
``python-can``), the pump drive of a real EHPS.

Start (:meth:`Canopen402Driver.open`), by SDO in NMT pre-operational: check the device type
(0x1000: profile 402), the producer heartbeat (0x1017), the drive's consumer heartbeat of this
master (0x1016), the communication cycle (0x1006), the mode of operation (0x6060: cyclic
synchronous or profile velocity, checked against 0x6502), the PDO mapping (RPDO1: controlword,
target velocity; TPDO1: statusword, position actual value, error code; both synchronous), then
"shutdown" and "switch on" by SDO (the drive waits in *switched on*), NMT operational, and the
driver's own heartbeat.

Every bus cycle (``canopen.cycle``, a multiple of the loop period ``canopen.period``; the loop
calls :meth:`read` then :meth:`write` each period):

- :meth:`read` decodes the newest TPDO (in lockstep it first waits for the TPDO that answers
  the last SYNC): the angle ``counts / counts_per_rad + angle_offset`` [rad], held between
  cycles, and the drive's state (:func:`ehs_control.driver.cia402.state_of`);
- :meth:`write` sends RPDO1 (the controlword that moves the drive one step toward the wanted
  state, :func:`~ehs_control.driver.cia402.controlword_toward`, and the target velocity
  ``u * velocity_per_volt``, 0 unless armed) and then SYNC.

Arming = operation enabled; disarm = disable operation (switched on); e-stop = quick stop on
the drive's ramp (0x605A = 6, 0x6085 from ``quick_stop.deceleration``, both written at start
when the drive has them), held until the drive reports the pump halted (statusword bit 10) or
``quick_stop.timeout``, then disable voltage. Objects a drive's EDS lacks are skipped with a
logged reason (:data:`OPTIONAL_OBJECTS`), or refused at start (:data:`MANDATORY_OBJECTS`).

A drive in fault (its error code 0x603F and EMCY), a heartbeat missing longer than
``heartbeat.consumer_time``, no TPDO for ``pdo_timeout``, a position frozen while the pump is
driven, or a bus error is a driver fault (:attr:`fault`): the shells hold 0 V and
latch it until ``~/reset`` (which sends the drive's fault reset).

``bus.interface = virtual`` with ``bus.simulate`` starts the simulated drive (an
``ehs_control.bus_simulators`` plugin: ``ehs_sim``'s) on the in-process bus, so the whole chain
runs with no hardware; ``remote`` reaches ``ehs drive-sim`` in another process.
"""

from __future__ import annotations

import logging
import struct
import sys
import threading
import time
from collections.abc import Mapping
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError
from ehs_control.driver import canopen402_params, cia402
from ehs_control.driver.interface import ActuatorDriver

__all__ = [
    "MANDATORY_OBJECTS",
    "OPTIONAL_OBJECTS",
    "SIMULATOR_GROUP",
    "Canopen402Driver",
    "check_dictionary",
    "default_eds",
    "open_network",
    "pdo_struct",
    "read_dictionary",
]

log = logging.getLogger(__name__)

#: Entry-point group of simulated drives (``name = module:Class``, built with the driver's
#: sections, with ``start()`` and ``stop()``); the driver starts the one named ``canopen402``.
SIMULATOR_GROUP = "ehs_control.bus_simulators"
#: The RPDO and TPDO the driver maps (index of each entry, in order).
RPDO_MAP = (0x6040, 0x60FF)
TPDO_MAP = (0x6041, 0x6064, 0x603F)
#: struct codes of the CANopen integer types (canopen.objectdictionary data type numbers).
_STRUCT = {0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I"}
_INT32 = (-(2**31), 2**31 - 1)
#: How long the bus thread waits for a frame before it looks again (bounds a close) [s].
NOTIFIER_CYCLE_S = 0.1
#: Bus cycles after a fault reset before a drive still in fault is a fault again (the reset's
#: SYNC, the drive's answer, and one cycle of margin).
RESET_GRACE_CYCLES = 3
#: Objects the driver cannot work without (CiA 301 device type and PDO 1 communication and
#: mapping; CiA 402 device control, mode, position, target velocity, error code).
MANDATORY_OBJECTS = {
    0x1000: "device type",
    0x1400: "RPDO1 communication parameter",
    0x1600: "RPDO1 mapping",
    0x1800: "TPDO1 communication parameter",
    0x1A00: "TPDO1 mapping",
    0x603F: "error code",
    0x6040: "controlword",
    0x6041: "statusword",
    0x6060: "modes of operation",
    0x6064: "position actual value",
    0x60FF: "target velocity",
}
#: Objects the driver configures or checks when the drive has them, and what their absence
#: costs.
OPTIONAL_OBJECTS = {
    0x1006: "communication cycle period: the drive times its cycle by the SYNCs alone",
    0x1016: "consumer heartbeat time: the drive does not stop when this master's heartbeat stops",
    0x1017: "producer heartbeat time: the drive's heartbeat is not configured, nor watched",
    0x605A: "quick stop option code: the drive's own quick-stop reaction applies",
    0x6085: "quick stop deceleration: the drive's own quick-stop ramp applies",
    0x607F: "max profile velocity: the target's range is checked against 32 bits only",
    0x6502: "supported drive modes: canopen.mode is not checked before it is set",
}
#: Quick stop option code 6: slow down on the quick-stop ramp and stay in *quick stop active*.
QUICK_STOP_STAY = 6
#: Statusword bit 10, target reached: in *quick stop active* (option codes 5-8), the drive has
#: halted.
SW_TARGET_REACHED = 0x0400


def read_dictionary(eds: str, node_id: int) -> Any:
    """The object dictionary of the EDS/DCF file ``eds`` (``canopen.eds``), or ConfigError."""
    from canopen.objectdictionary import import_od

    try:
        return import_od(eds, node_id)
    except Exception as err:  # noqa: BLE001 - any parser failure is a bad file here
        raise ConfigError(
            f"canopen.eds = {eds!r}: cannot read the EDS: {type(err).__name__}: {err}"
        ) from err


def check_dictionary(od: Any, eds: str) -> list[str]:
    """ConfigError naming a missing mandatory object; returns what each missing optional
    object costs (logged at start)."""
    missing = [f"0x{i:04X} ({name})" for i, name in MANDATORY_OBJECTS.items() if i not in od]
    if missing:
        raise ConfigError(
            f"canopen.eds = {eds!r}: the drive's dictionary lacks {', '.join(missing)}, which "
            "the canopen402 driver needs"
        )
    return [f"0x{i:04X} absent ({why})" for i, why in OPTIONAL_OBJECTS.items() if i not in od]


def default_eds() -> Path:
    """The simulated drive's EDS, as installed (``share/ehs_stack/config``) or in a checkout."""
    installed = Path(sys.prefix) / "share" / "ehs_stack" / "config" / "ehs_drive.eds"
    if installed.is_file():
        return installed
    return Path(__file__).resolve().parents[2] / "config" / "ehs_drive.eds"


def open_network(cfg: Mapping[str, Any]) -> Any:
    """A connected :class:`canopen.Network` on the bus ``cfg`` (a ``canopen`` section) names."""
    import can
    import canopen

    interface, channel = cfg["bus.interface"], cfg["bus.channel"]
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if interface not in ("virtual", "remote"):
        kwargs["bitrate"] = int(cfg["bus.bitrate"])
    network = canopen.Network()
    network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    try:
        network.connect(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as err:
        raise ConfigError(
            f"canopen.bus.interface = {interface!r}, canopen.bus.channel = {channel!r}: "
            f"cannot open the bus: {err}"
        ) from err
    return network


def pdo_struct(pdo: Any) -> struct.Struct:
    """The payload layout of a mapped ``canopen`` PDO (whole-byte integer entries)."""
    try:
        return struct.Struct("<" + "".join(_STRUCT[var.od.data_type] for var in pdo))
    except KeyError as err:
        raise ConfigError(f"{pdo.name}: only integer objects can be mapped here") from err


def _simulator(name: str) -> Any:
    eps = {ep.name: ep for ep in entry_points(group=SIMULATOR_GROUP)}
    if name not in eps:
        raise ConfigError(
            "canopen.bus.simulate = true, but no simulated drive is installed (the ehs_sim "
            "package registers it); set canopen.bus.simulate:=false with a drive on the bus"
        )
    return eps[name].load()


def _max_target(c: Mapping[str, Any]) -> float:
    """``velocity_per_volt`` times the actuator side's voltage limit, checked to fit the
    32-bit target velocity (ConfigError naming both keys)."""
    limit = float(c["safety.voltage_limit"])
    target = float(c["velocity_per_volt"]) * limit
    if not target <= _INT32[1]:
        raise ConfigError(
            f"canopen.velocity_per_volt = {c['velocity_per_volt']:g} times "
            f"canopen.safety.voltage_limit = {limit:g} V is a target velocity of {target:g}, "
            f"beyond the 32-bit 0x60FF ({_INT32[1]}): lower either (a drive needs a finite "
            "voltage limit)"
        )
    return target


def _emcy_text(code: int) -> str:
    from canopen.emcy import EmcyError

    return EmcyError(code, 0, b"", 0.0).get_desc() or "no description"


class Canopen402Driver(ActuatorDriver):
    """A CiA 402 drive in velocity mode, on a CANopen bus; see the module docstring."""

    section = canopen402_params.SECTION
    #: the simulated drive's model (``bus.simulate``); a real drive ignores them
    extra_sections = ("plant", "run")
    lockstep_capable = True
    record_fields = ("statusword", "position_counts", "drive_error_code")

    def __init__(self, sections: Mapping[str, Mapping[str, Any]]) -> None:
        super().__init__(sections)
        c = self.cfg
        ratio = float(c["cycle"]) / self.period
        self.cycle_ticks = round(ratio)
        if self.cycle_ticks < 1 or abs(ratio - self.cycle_ticks) > 1e-6 * ratio:
            raise ConfigError(
                f"canopen.cycle = {c['cycle']:g} s must be a whole multiple of the loop period "
                f"{self.period:g} s"
            )
        self.counts_per_rad = float(c["counts_per_rad"])
        self.velocity_per_volt = float(c["velocity_per_volt"])
        self.angle_offset = float(c["angle_offset"])
        #: the largest target velocity the driver can send [drive units]
        self.max_target = _max_target(c)
        #: the drive is the simulated one: started here (virtual) or ``ehs drive-sim`` (remote)
        self.simulated = c["bus.interface"] in ("virtual", "remote") and bool(c["bus.simulate"])
        #: a simulated drive's settings (plant, run) describe the run, as the sim driver's
        self.simulator = self.simulated
        if self.simulated:  # a simulated run ends as the sim driver's does
            self.n_ticks = int(round(float(sections["run"]["duration"]) / self.period)) + 1
        self.network: Any = None
        self.node: Any = None
        self.drive_sim: Any = None
        self.heartbeat_task: Any = None
        self.target = cia402.SWITCHED_ON
        self.estopped = False
        self.reset_pending = False
        #: cycles after a fault reset in which the drive's old fault state is not a new fault
        self.reset_grace = 0
        self.state = cia402.NOT_READY
        self.statusword = 0
        self.counts = 0
        self.error_code = 0
        self.emcy = ""
        self.tpdo_lock = threading.Lock()
        self.tpdo_event = threading.Event()
        self.tpdo_raw = b""
        self.tpdo_count = 0
        self.tpdo_seen = 0
        self.heartbeat_ns = 0
        self.heartbeat_watched = True  # (not without 0x1017: the drive's beat is unknown)
        self.awaiting = False  # a SYNC is out and its TPDO not read yet
        self.unanswered_ns = 0
        self.u_sent = 0.0
        #: the stamp [ns] the drive was first seen in quick stop active (None: it is not)
        self.quick_stop_since: int | None = None
        self.stamp_ns = 0
        #: what the drive's dictionary lacks, and what that costs (logged at start)
        self.skipped: list[str] = []
        self.frozen_since: int | None = None
        self.frozen_counts = 0
        self.counters = {
            "bus_cycles": 0,
            "tpdo_received": 0,
            "tpdo_late": 0,  # wall clock: cycles whose SYNC was not answered by the next one
            "driver_faults": 0,
            "emcy": 0,
        }
        #: the bus cycle (tick // cycle_ticks) last read and written: a cycle is exchanged
        #: at the first tick the loop runs in it (a late loop skips ticks, not cycles)
        self.read_cycle = self.write_cycle = -1

    @property
    def sample_delay(self) -> float:  # type: ignore[override]
        """A sample is held over its bus cycle, and on the wall clock may come a cycle late."""
        return self.cycle_ticks * self.period * (1 if self.lockstep else 2)

    # -- start and stop ---------------------------------------------------------------------
    def open(self) -> None:
        import canopen

        c = self.cfg
        eds = c["eds"] or str(default_eds())
        od = read_dictionary(eds, int(c["node_id"]))
        self.skipped = check_dictionary(od, eds)
        for note in self.skipped:
            log.warning(f"drive {c['node_id']}: {note}")
        self.node = canopen.RemoteNode(int(c["node_id"]), od)
        self.network = open_network(c)
        try:
            if self.simulated and c["bus.interface"] == "virtual":
                self.drive_sim = _simulator("canopen402")(self.sections).start()
            self.network.add_node(self.node)
            self._configure(canopen)
        except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as err:
            self.close()
            raise ConfigError(f"drive {c['node_id']}: configuration by SDO failed: {err}") from err
        except ConfigError:
            self.close()
            raise

    def _configure(self, canopen: Any) -> None:
        c, node, sdo = self.cfg, self.node, self.node.sdo
        deadline = time.monotonic() + float(c["boot_timeout"])
        while True:  # the drive's SDO server answers once it has booted
            try:
                device_type = int(sdo[0x1000].raw)
                break
            except canopen.SdoCommunicationError:
                if time.monotonic() > deadline:
                    raise ConfigError(
                        f"drive {node.id} does not answer on {c['bus.interface']}:"
                        f"{c['bus.channel']} within canopen.boot_timeout = {c['boot_timeout']:g} s"
                    ) from None
        if device_type & 0xFFFF != 402:
            raise ConfigError(
                f"node {node.id} is not a CiA 402 drive (device type 0x{device_type:08X})"
            )
        if c["reset_on_open"]:  # a session starts from the drive's power-on state (CiA 302)
            booted = threading.Event()  # (set before the command: the answer can be quick)
            node.nmt.add_heartbeat_callback(lambda state: state == 0 and booted.set())
            node.nmt.state = "RESET"
            if not booted.wait(max(float(c["boot_timeout"]), 0.01)):
                raise ConfigError(
                    f"drive {node.id}: no boot-up within canopen.boot_timeout = "
                    f"{c['boot_timeout']:g} s after NMT reset node (canopen.reset_on_open)"
                )
        node.nmt.state = "PRE-OPERATIONAL"
        od = node.object_dictionary
        self.heartbeat_watched = 0x1017 in od
        if 0x1017 in od:
            sdo[0x1017].raw = round(float(c["heartbeat.producer_time"]) * 1000)
        master_ms = round(float(c["heartbeat.master_time"]) * 1000)
        if master_ms and 0x1016 in od:
            sdo[0x1016][1].raw = (int(c["master_id"]) << 16) | min(round(3.5 * master_ms), 65535)
        if 0x1006 in od:
            sdo[0x1006].raw = round(float(c["cycle"]) * 1e6)
        self._check_velocity_range(sdo)
        self._configure_quick_stop(sdo)
        mode = cia402.MODES[c["mode"]]
        if 0x6502 in node.object_dictionary:
            supported = int(sdo[0x6502].raw)
            if not supported >> (mode - 1) & 1:
                raise ConfigError(
                    f"canopen.mode = {c['mode']!r}: the drive does not support it "
                    f"(0x6502 = 0x{supported:08X})"
                )
        sdo[0x6060].raw = mode
        self.rpdo_cob, self.rpdo_struct = self._map(node.rpdo[1], RPDO_MAP)
        tpdo = node.tpdo[1]
        _, self.tpdo_struct = self._map(tpdo, TPDO_MAP)  # received through canopen's map
        tpdo.add_callback(self._on_tpdo)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        node.emcy.add_callback(self._on_emcy)
        self._decode_status(int(sdo[0x6041].raw), int(sdo[0x6064].raw), int(sdo[0x603F].raw))
        if self.state == cia402.FAULT:  # a fault from before: one reset, then see
            sdo[0x6040].raw = cia402.CW_DISABLE_VOLTAGE
            sdo[0x6040].raw = cia402.CW_FAULT_RESET
        for _ in range(2):  # shutdown, switch on: by SDO, the drive waits in switched on
            state = cia402.state_of(int(sdo[0x6041].raw))
            if state == cia402.SWITCHED_ON:
                break
            sdo[0x6040].raw = cia402.controlword_toward(state, cia402.SWITCHED_ON)
        self._decode_status(int(sdo[0x6041].raw), int(sdo[0x6064].raw), int(sdo[0x603F].raw))
        if self.state == cia402.FAULT:
            self._set_fault(self._drive_fault_text())
        now = time.monotonic_ns()
        self.heartbeat_ns = now
        if master_ms:
            self.heartbeat_task = self.network.send_periodic(
                0x700 + int(c["master_id"]), [0x05], master_ms / 1000.0
            )
        node.nmt.state = "OPERATIONAL"

    def _check_velocity_range(self, sdo: Any) -> None:
        """The target at the voltage limit within the drive's max profile velocity (0x607F)."""
        if 0x607F not in self.node.object_dictionary:
            return
        limit = int(sdo[0x607F].raw)
        if self.max_target > limit:
            raise ConfigError(
                f"canopen.velocity_per_volt = {self.velocity_per_volt:g} times "
                f"canopen.safety.voltage_limit = {self.cfg['safety.voltage_limit']:g} V is a "
                f"target velocity of {self.max_target:.0f}, beyond the drive's max profile "
                f"velocity 0x607F = {limit}: the drive would clamp it"
            )

    def _configure_quick_stop(self, sdo: Any) -> None:
        """Quick stop on the drive's ramp (0x6085, from ``quick_stop.deceleration``) and stay
        in *quick stop active* (0x605A = 6) until the master disables voltage."""
        od = self.node.object_dictionary
        if 0x6085 in od:
            rate = float(self.cfg["quick_stop.deceleration"]) * self.velocity_per_volt
            sdo[0x6085].raw = min(max(round(rate), 1), 2**32 - 1)
        if 0x605A in od:
            sdo[0x605A].raw = QUICK_STOP_STAY

    def _map(self, pdo: Any, indices: tuple[int, ...]) -> tuple[int, struct.Struct]:
        """Map ``indices`` into ``pdo`` (synchronous, transmission type 1) and save it by SDO;
        returns its COB-ID and the struct of its payload."""
        pdo.read(from_od=True)
        pdo.clear()
        for index in indices:
            pdo.add_variable(index)
        pdo.trans_type = 1
        pdo.enabled = True
        pdo.save()
        return int(pdo.cob_id), pdo_struct(pdo)

    def close(self) -> None:
        if self.network is None:
            return
        try:
            if self.node is not None and getattr(self, "rpdo_cob", None):
                self._send(cia402.CW_DISABLE_VOLTAGE, 0)  # the stage off, then out of cycling
                self.node.nmt.state = "PRE-OPERATIONAL"
        except Exception:  # noqa: BLE001, S110 - closing: the bus may be gone already
            pass
        if self.heartbeat_task is not None:
            self.heartbeat_task.stop()
        self.network.disconnect()
        self.network = None
        if self.drive_sim is not None:
            self.drive_sim.stop()

    # -- the bus's thread -----------------------------------------------------------------------
    def _on_tpdo(self, pdo: Any) -> None:
        with self.tpdo_lock:
            self.tpdo_raw = bytes(pdo.data)
            self.tpdo_count += 1
        self.tpdo_event.set()

    def _on_heartbeat(self, state: int) -> None:
        del state
        self.heartbeat_ns = time.monotonic_ns()

    def _on_emcy(self, err: Any) -> None:
        self.counters["emcy"] += 1
        if err.code:
            self.emcy = f"EMCY 0x{err.code:04X} ({err.get_desc() or 'no description'})"

    # -- the loop's calls -----------------------------------------------------------------------
    def read(self, k: int, stamp_ns: int) -> float | None:
        cycle = k // self.cycle_ticks
        if cycle != self.read_cycle:  # the first tick the loop runs in a new bus cycle
            self.read_cycle = cycle
            if self.lockstep and self.awaiting:
                if not self.tpdo_event.wait(float(self.cfg["lockstep_timeout"])):
                    self._set_fault(
                        f"no TPDO answered SYNC {self.counters['bus_cycles']} within "
                        f"canopen.lockstep_timeout (bus-off, or the drive is lost)"
                    )
                self.awaiting = False
            with self.tpdo_lock:
                raw, count = self.tpdo_raw, self.tpdo_count
            if count == self.tpdo_seen and self.awaiting and not self.lockstep:
                self.counters["tpdo_late"] += 1  # the last SYNC is unanswered: a held sample
            if count != self.tpdo_seen:
                self.awaiting = False
                self.counters["tpdo_received"] += count - self.tpdo_seen
                self.tpdo_seen = count
                fields = dict(zip(TPDO_MAP, self.tpdo_struct.unpack(raw), strict=True))
                self._decode_status(fields[0x6041], fields[0x6064], fields[0x603F])
            self._supervise(stamp_ns)
        return self.counts / self.counts_per_rad + self.angle_offset

    def write(self, u: float, k: int, stamp_ns: int) -> bool:
        cycle = k // self.cycle_ticks
        if cycle == self.write_cycle:
            return True  # the drive holds the cycle's target until the next SYNC
        self.write_cycle = cycle
        self.stamp_ns = stamp_ns
        cw = self._controlword()
        velocity = 0
        if self.target == cia402.ENABLED and not self.fault:
            velocity = min(max(round(u * self.velocity_per_volt), _INT32[0]), _INT32[1])
        self.u_sent = velocity / self.velocity_per_volt
        self._send(cw, velocity)
        return True

    def _send(self, controlword: int, velocity: int) -> None:
        import can

        values = {0x6040: controlword, 0x60FF: velocity}
        try:
            self.tpdo_event.clear()
            self.network.send_message(
                self.rpdo_cob, self.rpdo_struct.pack(*(values[i] for i in RPDO_MAP))
            )
            self.network.sync.transmit()
        except can.CanError as err:
            self._set_fault(f"bus error: {err}")
            return
        self.counters["bus_cycles"] += 1
        if not self.awaiting:  # the oldest SYNC not answered yet (the TPDO watchdog's start)
            self.unanswered_ns = time.monotonic_ns()
        self.awaiting = True

    def enable(self) -> None:
        if not self.estopped:
            self.target = cia402.ENABLED

    def disable(self) -> None:
        if not self.estopped:
            self.target = cia402.SWITCHED_ON

    def estop(self, engaged: bool) -> None:
        self.estopped = engaged
        self.target = cia402.QUICK_STOP if engaged else cia402.SWITCHED_ON

    def reset_fault(self) -> str:
        note = f"cleared: {self.fault}" if self.fault else "no driver fault"
        self.fault = ""
        self.frozen_since = None
        self.heartbeat_ns = self.unanswered_ns = time.monotonic_ns()  # watch afresh
        if self.state in (cia402.FAULT, cia402.FAULT_REACTION):
            self.reset_pending = True
            self.reset_grace = RESET_GRACE_CYCLES
            note += "; fault reset sent to the drive"
        return note

    # -- helpers --------------------------------------------------------------------------------
    def _controlword(self) -> int:
        if self.reset_pending and self.state == cia402.FAULT:
            self.reset_pending = False
            return cia402.CW_FAULT_RESET
        target = self.target
        if self.state != cia402.QUICK_STOP:
            self.quick_stop_since = None
        elif self.quick_stop_since is None:
            self.quick_stop_since = self.stamp_ns
        if (
            target == cia402.QUICK_STOP
            and self.state != cia402.ENABLED
            and not (self.state == cia402.QUICK_STOP and not self._quick_stop_done())
        ):
            target = cia402.DISABLED  # quick stop done (or not needed): disable voltage
        return cia402.controlword_toward(self.state, target)

    def _quick_stop_done(self) -> bool:
        """In *quick stop active*: the drive reports the pump halted (statusword bit 10), or
        ``quick_stop.timeout`` has passed since it entered the state."""
        if self.statusword & SW_TARGET_REACHED:
            return True
        since = self.quick_stop_since if self.quick_stop_since is not None else self.stamp_ns
        return self.stamp_ns - since >= float(self.cfg["quick_stop.timeout"]) * 1e9

    def _decode_status(self, statusword: int, counts: int, error_code: int) -> None:
        self.statusword, self.counts, self.error_code = statusword, counts, error_code
        self.state = cia402.state_of(statusword)

    def _drive_fault_text(self) -> str:
        code = self.error_code
        text = f"drive {self.node.id} in {self.state}: error 0x{code:04X} ({_emcy_text(code)})"
        return f"{text}; last {self.emcy}" if self.emcy else text

    def _supervise(self, stamp_ns: int) -> None:
        """Once a cycle: the drive's state, its heartbeat, the TPDO stream, a frozen angle."""
        c = self.cfg
        if self.reset_grace:
            self.reset_grace -= 1
        elif self.state in (cia402.FAULT, cia402.FAULT_REACTION):
            self._set_fault(self._drive_fault_text())
        now = time.monotonic_ns()
        consumer = float(c["heartbeat.consumer_time"]) if self.heartbeat_watched else 0.0
        if consumer and now - self.heartbeat_ns > consumer * 1e9:
            age = (now - self.heartbeat_ns) / 1e6
            self._set_fault(f"no heartbeat from drive {self.node.id} for {age:.0f} ms")
        if (
            not self.lockstep
            and self.awaiting
            and now - self.unanswered_ns > c["pdo_timeout"] * 1e9
        ):
            age = (now - self.unanswered_ns) / 1e6
            self._set_fault(
                f"no TPDO from drive {self.node.id} for {age:.0f} ms after a SYNC (bus-off, a "
                "cable, the drive lost)"
            )
        timeout = float(c["frozen.timeout"])
        driven = self.state == cia402.ENABLED and abs(self.u_sent) >= c["frozen.voltage"]
        if not timeout or not driven or self.counts != self.frozen_counts:
            self.frozen_since, self.frozen_counts = None, self.counts
        elif self.frozen_since is None:
            self.frozen_since = stamp_ns
        elif stamp_ns - self.frozen_since > timeout * 1e9:
            self._set_fault(
                f"position frozen at {self.counts} counts for {timeout:g} s while driving "
                f"{self.u_sent:.0f} V (encoder or its cable?)"
            )

    def _set_fault(self, why: str) -> None:
        if not self.fault:
            self.fault = why
            self.counters["driver_faults"] += 1

    def health(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        out["drive_state"] = self.state
        out["statusword"] = f"0x{self.statusword:04X}"
        out["drive_error_code"] = f"0x{self.error_code:04X}"
        out["last_emcy"] = self.emcy
        out["heartbeat_age_ms"] = round((time.monotonic_ns() - self.heartbeat_ns) / 1e6, 1)
        out["driver_fault"] = self.fault
        return out

    def record_extras(self, row: np.ndarray, k: int) -> None:
        del k
        row[:] = (self.statusword, self.counts, self.error_code)
