"""A simulated CiA 402 pump drive: the EHPS plant behind a CANopen object dictionary.

The slave the ``canopen402`` driver talks to when there is no hardware: a ``canopen``
:class:`~canopen.LocalNode` built from ``config/ehs_drive.eds``, on a python-can bus (the
in-process ``virtual`` bus, or any other one: ``ehs drive-sim`` serves it to other processes
over python-can-remote). Behind the dictionary runs :class:`ehs_sim.drivers.sim.SimDriver`, the
plant, noise and measurement faults of every other simulated run.

What it does, as a CiA 402 velocity-mode drive would:

- **NMT**: boots pre-operational; PDOs are exchanged only when operational. Reset node
  powers the rig on again (the drive and the simulated plant back to their initial state,
  tick 0, every object as the EDS has it; a real actuator would stay where it is, which a
  simulation has no use for), reset communication restores the communication objects
  (0x1000-0x1FFF); both boot again
  (boot-up message, pre-operational). The ``canopen402`` driver resets the node when it
  opens (``canopen.reset_on_open``), so each session on a running ``ehs drive-sim`` starts
  fresh. Producer
  heartbeat (0x1017) as the master configures it; consumer heartbeat (0x1016): the master's
  heartbeat missing longer than configured is a fault (0x8130), checked every 10 ms.
- **Device control**: the power state machine of :mod:`ehs_control.driver.cia402` on the
  controlword of each RPDO, applied at the next SYNC (synchronous RPDO). Quick stop ramps the
  pump's voltage to 0 at the quick stop deceleration (0x6085, velocity units/s); the quick
  stop option code (0x605A) says what then: 0 the stage off at once, 1-4 switch on disabled
  once halted, 5-8 stay in *quick stop active* with statusword bit 10 (target reached) set
  once halted, until the master disables voltage.
- **Target velocity** (0x60FF) by RPDO or by SDO, applied at the next SYNC.
- **On SYNC**: apply the controlword, hold the voltage ``target velocity / velocity_per_volt``
  over one communication cycle (0x1006) while the plant advances (0 V unless operation
  enabled), then sample the angle into the position actual value (counts, the driver's
  scale) and send the TPDO. So the sample answering SYNC n is the angle at the start of cycle
  n + 1, and with a cycle of one control period a lockstep run equals ``ehs simulate``.
- **Faults** (:meth:`inject` now; :meth:`inject_at`, or ``plant.inject.drive_fault`` at
  ``plant.inject.at``, on simulated time): ``over_current`` (fault 0x2310 + EMCY),
  ``lost_heartbeat`` (the heartbeat stops, the drive runs on), ``frozen_position`` (the
  position stops changing), ``bus_off`` (the drive leaves the bus: nothing sent, nothing
  heard), ``none`` to clear; a plant that leaves its range is fault 0xFF01. A fault stops the
  pump (0 V) until the master's fault reset.

Time advances with the SYNCs: one cycle per SYNC, however late it comes, as the pump of a
drive whose velocity loop runs on SYNC does. Parameters: the ``canopen`` section (node id,
scales, EDS) and the ``plant`` and ``run`` sections (the model; noise for ``run.duration``).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Mapping
from typing import Any

import canopen
import numpy as np

from ehs_control.core.errors import ConfigError
from ehs_control.driver import cia402
from ehs_control.driver.canopen402 import default_eds, open_network, pdo_struct
from ehs_sim.drivers.sim import SimDriver

__all__ = ["DRIVE_FAULTS", "EMCY_CODES", "SimulatedCia402Drive"]

#: Faults :meth:`SimulatedCia402Drive.inject` knows.
DRIVE_FAULTS = ("none", "over_current", "lost_heartbeat", "frozen_position", "bus_off")
#: EMCY / 0x603F codes (CiA 301, CiA 402) and the error register (0x1001) bits they set.
EMCY_CODES = {
    "over_current": (0x2310, 0x03, "continuous over-current"),
    "master_heartbeat": (0x8130, 0x11, "heartbeat of the master lost"),
    "plant_range": (0xFF01, 0x81, "simulated actuator left its range"),
}
SYNC_COB_ID = 0x80
#: How often the consumer-heartbeat watchdog looks [s].
WATCH_S = 0.01


class SimulatedCia402Drive:
    """The simulated drive on ``network`` (or on a bus it opens from ``canopen.bus.*``)."""

    def __init__(
        self,
        sections: Mapping[str, Mapping[str, Any]],
        network: canopen.Network | None = None,
    ) -> None:
        c = sections["canopen"]
        self.cfg = c
        self.sections = sections
        self.counts_per_rad = float(c["counts_per_rad"])
        self.velocity_per_volt = float(c["velocity_per_volt"])
        self.angle_offset = float(c["angle_offset"])
        self.own_network = network is None
        self.network = open_network(c) if network is None else network
        self.node = canopen.LocalNode(int(c["node_id"]), c["eds"] or str(default_eds()))
        self.network.add_node(self.node)
        self.lock = threading.RLock()  # the bus thread and inject() from a test or the CLI
        self.master_id = 0
        self.rpdo_cob: int | None = None  # the RPDO's COB-ID while subscribed
        self.resets = {"node": 0, "communication": 0}  # NMT resets served
        #: faults scheduled again at every power-on (:meth:`inject_at` ``every_power_on``)
        self.standing: list[tuple[str, float]] = []
        self._power_on()
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.network.subscribe(0, self._on_nmt)
        self.network.subscribe(SYNC_COB_ID, self._on_sync)
        self.stop_event = threading.Event()
        self.watchdog = threading.Thread(target=self._watch, name="drive-sim-watch", daemon=True)

    def _power_on(self) -> None:
        """The application's power-on state (also NMT reset node): a fresh rig, the plant at
        its initial state and tick 0, the power stage disabled, no error, no fault injected
        (``plant.inject.drive_fault`` scheduled again)."""
        sections = self.sections
        if getattr(self, "syncs", 1):  # (a rig that never ran is fresh already)
            self.sim = SimDriver({"plant": sections["plant"], "run": sections["run"]})
        self.plant_period = self.sim.plant.period
        self.state = cia402.DISABLED  # transitions 0 and 1 happen at power-up
        self.controlword = 0
        self.applied_controlword = 0
        self.target_velocity = 0
        self.mode = 0
        self.error_code = 0
        self.error_register = 0
        self.tick = 0  # the plant's tick
        self.syncs = 0
        self.fault_kind = "none"
        self.frozen_counts: int | None = None
        self.transitions: list[int] = []  # every transition, numbered as in CiA 402
        self.scheduled: tuple[str, float] | None = None  # (fault, simulated time [s])
        plant = sections["plant"]
        if plant["inject.drive_fault"] != "none" and math.isfinite(plant["inject.at"]):
            self.inject_at(plant["inject.drive_fault"], float(plant["inject.at"]))
        for kind, t in self.standing:
            self.inject_at(kind, t)
        self.u = 0.0
        self.position_counts = self._counts(self.sim.read(0, 0))
        self.node.data_store.clear()  # every object as the EDS has it
        self._reset_communication()

    def _reset_communication(self) -> None:
        """The communication objects (0x1000-0x1FFF: PDO maps, cycle, heartbeats) back to the
        EDS's values; the RPDO no longer heard."""
        for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
            del self.node.data_store[index]
        self.node.nmt.stop_heartbeat()
        if self.rpdo_cob is not None:
            self.network.unsubscribe(self.rpdo_cob, self._on_rpdo)
            self.rpdo_cob = None
        if self.master_id:
            self.network.unsubscribe(0x700 + self.master_id, self._on_master_heartbeat)
            self.master_id = 0
        self.master_heartbeat_s: float | None = None
        self.master_timeout_s = 0.0

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> SimulatedCia402Drive:
        """Boot: pre-operational, boot-up message, the watchdog running."""
        self.node.nmt.state = "PRE-OPERATIONAL"
        self.network.send_message(0x700 + self.node.id, [0x00])  # boot-up
        self.watchdog.start()
        return self

    def stop(self) -> None:
        self.stop_event.set()
        self.node.nmt.stop_heartbeat()
        if self.watchdog.is_alive():
            self.watchdog.join(1.0)
        if self.own_network:
            self.network.disconnect()

    # -- fault injection ----------------------------------------------------------------------
    def inject(self, kind: str) -> None:
        """Start the fault ``kind`` (:data:`DRIVE_FAULTS`); ``none`` ends the injected ones
        (a latched drive fault still needs the master's reset)."""
        if kind not in DRIVE_FAULTS:
            raise ConfigError(f"unknown drive fault {kind!r} (known: {', '.join(DRIVE_FAULTS)})")
        with self.lock:
            self.fault_kind = kind
            if kind == "over_current":
                self._fault("over_current")
            elif kind == "frozen_position":
                self.frozen_counts = self.position_counts
            elif kind in ("lost_heartbeat", "bus_off"):
                self.node.nmt.stop_heartbeat()
            else:
                self.frozen_counts = None
                period_ms = int(self.node.sdo["Producer heartbeat time"].raw)
                if period_ms:
                    self.node.nmt.start_heartbeat(period_ms)

    def inject_at(self, kind: str, t: float, every_power_on: bool = False) -> None:
        """Inject ``kind`` once the drive's simulated time reaches ``t`` [s] (checked per SYNC:
        deterministic in lockstep); ``every_power_on``: again after each NMT reset node (each
        session of ``ehs drive-sim --inject``), as ``plant.inject.drive_fault`` is."""
        if kind not in DRIVE_FAULTS:
            raise ConfigError(f"unknown drive fault {kind!r} (known: {', '.join(DRIVE_FAULTS)})")
        self.scheduled = (kind, t)
        if every_power_on:
            self.standing.append((kind, t))

    @property
    def off_bus(self) -> bool:
        return self.fault_kind == "bus_off"

    # -- the bus ----------------------------------------------------------------------------
    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        del can_id, timestamp
        if self.off_bus or len(data) < 2 or data[1] not in (0, self.node.id):
            return
        if data[0] == 0x01:  # start: load the PDO configuration the master wrote
            self.node.rpdo.read()
            self.node.tpdo.read()
            rpdo, tpdo = self.node.rpdo[1], self.node.tpdo[1]
            self.network.unsubscribe(rpdo.cob_id)  # decoded here, by the layout read
            self.rpdo_layout = ([v.index for v in rpdo], pdo_struct(rpdo))
            self.tpdo_layout = ([v.index for v in tpdo], pdo_struct(tpdo), tpdo.cob_id)
            self.network.subscribe(rpdo.cob_id, self._on_rpdo)
            self.rpdo_cob = rpdo.cob_id
        elif data[0] in (0x81, 0x82):  # reset node / communication: boot again
            with self.lock:
                if data[0] == 0x81:
                    self.resets["node"] += 1
                    self._power_on()
                else:
                    self.resets["communication"] += 1
                    self._reset_communication()
                self.node.nmt.state = "PRE-OPERATIONAL"
                self.network.send_message(0x700 + self.node.id, [0x00])  # boot-up

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        del can_id, timestamp
        indices, layout = self.rpdo_layout
        if self.off_bus or len(data) != layout.size:
            return
        with self.lock:
            for index, value in zip(indices, layout.unpack(data), strict=True):
                if index == 0x6040:
                    self.controlword = value
                elif index == 0x60FF:
                    self.target_velocity = value

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        del can_id, data, timestamp
        if self.off_bus or self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            self.syncs += 1
            self._apply_controlword()
            enabled = self.state == cia402.ENABLED
            if self.state != cia402.QUICK_STOP:
                self.u = self.target_velocity / self.velocity_per_volt if enabled else 0.0
            self.sim.powered = enabled or self.state == cia402.QUICK_STOP
            steps = max(1, round(self._cycle_s() / self.plant_period))
            ramp = self._quick_stop_ramp()
            for _ in range(steps):
                if ramp is not None:
                    self.u = math.copysign(max(abs(self.u) - ramp, 0.0), self.u)
                if not self.sim.write(self.u, self.tick, 0):
                    self._fault("plant_range", self.sim.stopped_early)
                    self.sim.plant.reset()
                    break
                self.tick += 1
            if self.scheduled is not None and self.sim.plant.time >= self.scheduled[1] - 1e-12:
                kind, self.scheduled = self.scheduled[0], None
                self.inject(kind)
            self._quick_stop_end()
            y = self.sim.read(self.tick, 0)
            counts = self._counts(y) if y is not None and math.isfinite(y) else 0
            self.position_counts = counts if self.frozen_counts is None else self.frozen_counts
            self._send_tpdo()

    def _apply_controlword(self) -> None:
        cw, previous = self.controlword, self.applied_controlword
        self.applied_controlword = cw
        state, number = cia402.drive_transition(self.state, cw, previous)
        if number < 0:
            return
        if number == 15:  # fault reset: clears the error if its cause is gone
            if self.fault_kind == "over_current":
                return  # the over-current persists until the injection ends
            self.error_code = self.error_register = 0
            self.node.emcy.reset()
        self.transitions.append(number)
        self.state = state

    def _quick_stop_ramp(self) -> float | None:
        """In *quick stop active*: the voltage the ramp takes off per plant step [V] (None:
        not in quick stop); option code 0 stops the stage at once."""
        if self.state != cia402.QUICK_STOP:
            return None
        if self._od_int(0x605A, "<h") == 0:
            return math.inf
        return self._od_int(0x6085, "<I") / self.velocity_per_volt * self.plant_period

    def _quick_stop_end(self) -> None:
        """Halted in *quick stop active*: option codes 0-4 go on to switch on disabled (the
        drive's own transition 12); 5-8 stay (the statusword says halted)."""
        if self.state == cia402.QUICK_STOP and self.u == 0.0:
            if self._od_int(0x605A, "<h") <= 4:
                self.transitions.append(12)
                self.state = cia402.DISABLED

    def statusword(self) -> int:
        """0x6041: the state's bits; bit 10 (target reached) once halted in quick stop."""
        sw = cia402.statusword_of(self.state)
        if self.state == cia402.QUICK_STOP and self.u == 0.0:
            sw |= 0x0400
        return sw

    def _send_tpdo(self) -> None:
        indices, layout, cob_id = self.tpdo_layout
        values = {
            0x6041: self.statusword(),
            0x6064: self.position_counts,
            0x603F: self.error_code,
            0x606C: int(self.u * self.velocity_per_volt),
        }
        self.network.send_message(cob_id, layout.pack(*(values.get(i, 0) for i in indices)))

    def _fault(self, kind: str, detail: str = "") -> None:
        """Transitions 13 and 14: fault reaction (0 V), then fault; EMCY out."""
        code, register, _ = EMCY_CODES[kind]
        if self.state != cia402.FAULT:
            self.transitions += [13, 14]
        self.state = cia402.FAULT
        self.error_code, self.error_register = code, register
        self.u = 0.0
        if not self.off_bus:
            self.node.emcy.send(code, register, detail.encode()[:5])

    def _watch(self) -> None:
        """Consumer heartbeat: the master's heartbeat late -> fault (stage off)."""
        while not self.stop_event.wait(WATCH_S):
            if not self._master_lost():
                continue
            with self.lock:  # (again under the lock: a reset may have come in between)
                if self._master_lost():
                    if self.state != cia402.FAULT:
                        self._fault("master_heartbeat")
                    self.master_heartbeat_s = None  # one fault per loss

    def _master_lost(self) -> bool:
        last, timeout = self.master_heartbeat_s, self.master_timeout_s
        return (
            bool(timeout)
            and last is not None
            and not self.off_bus
            and (time.monotonic() - last > timeout)
        )

    def _on_master_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        del can_id, data, timestamp
        self.master_heartbeat_s = time.monotonic()

    # -- the object dictionary ------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        del subindex, od
        return {
            0x6041: self.statusword,
            0x6064: lambda: self.position_counts,
            0x603F: lambda: self.error_code,
            0x1001: lambda: self.error_register,
            0x6061: lambda: self.mode,
            0x6040: lambda: self.controlword,
            0x60FF: lambda: self.target_velocity,
            0x606C: lambda: int(self.u * self.velocity_per_volt),
        }.get(index, lambda: None)()

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6060:
            (mode,) = struct.unpack("<b", data)
            if mode not in cia402.MODES.values():
                raise canopen.SdoAbortedError(0x06090030)  # value range exceeded
            self.mode = mode
        elif index == 0x1006 and struct.unpack("<I", data)[0] == 0:
            raise canopen.SdoAbortedError(0x06090032)  # value too low: the drive needs a cycle
        elif index == 0x1016 and subindex == 1:
            (value,) = struct.unpack("<I", data)
            master, ms = (value >> 16) & 0x7F, value & 0xFFFF
            if self.master_id:
                self.network.unsubscribe(0x700 + self.master_id, self._on_master_heartbeat)
            self.master_id, self.master_timeout_s = master, ms / 1000.0
            self.master_heartbeat_s = None
            if master and ms:
                self.network.subscribe(0x700 + master, self._on_master_heartbeat)
        elif index == 0x60FF:  # by SDO: applied at the next SYNC, as an RPDO's value
            with self.lock:
                (self.target_velocity,) = struct.unpack("<i", data)
        elif index == 0x6040:  # by SDO: applied at once
            with self.lock:
                (self.controlword,) = struct.unpack("<H", data)
                self._apply_controlword()

    # -- helpers ------------------------------------------------------------------------------
    def _od_int(self, index: int, fmt: str) -> int:
        """An integer object as the master wrote it, else the EDS's default (a dictionary
        without it: CiA 402's defaults, option code 2 and no ramp limit)."""
        if index not in self.node.object_dictionary:
            return {0x605A: 2, 0x6085: 2**32 - 1}.get(index, 0)
        raw = self.node.data_store.get(index, {}).get(0)
        if raw:
            return int(struct.unpack(fmt, raw)[0])
        return int(self.node.object_dictionary[index].default or 0)

    def _cycle_s(self) -> float:
        """The communication cycle period (0x1006) [s]; one plant period until written."""
        raw = self.node.data_store.get(0x1006, {}).get(0)
        cycle_us = struct.unpack("<I", raw)[0] if raw else 0
        return cycle_us / 1e6 if cycle_us else self.plant_period

    def _counts(self, angle: float) -> int:
        counts = round((angle - self.angle_offset) * self.counts_per_rad)
        return min(max(counts, -(2**31)), 2**31 - 1)

    def truth(self) -> np.ndarray:
        """The plant's state now: [phi, w, P1, P2]."""
        return self.sim.plant.x.copy()
