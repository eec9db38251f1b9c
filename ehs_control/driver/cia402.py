"""The CiA 402 drive profile: power state machine, controlword commands, statusword states.

Pure protocol knowledge (no bus), shared by the ``canopen402`` driver (the master: which
controlword moves a drive toward a wanted state, :func:`controlword_toward`) and the simulated
drive (the slave: how a controlword moves its state, :func:`drive_transition`). The bit
patterns and transition numbers are those of CiA 402-2 (IEC 61800-7-201), section
"device control": the state machine's figure and the controlword/statusword tables.

States are the profile's names (:data:`STATES`); transitions carry the profile's numbers
(0-16) so that a test or a log can name them.
"""

from __future__ import annotations

__all__ = [
    "CW_DISABLE_OPERATION",
    "CW_DISABLE_VOLTAGE",
    "CW_ENABLE_OPERATION",
    "CW_FAULT_RESET",
    "CW_QUICK_STOP",
    "CW_SHUTDOWN",
    "CW_SWITCH_ON",
    "DISABLED",
    "ENABLED",
    "FAULT",
    "FAULT_REACTION",
    "MODES",
    "NOT_READY",
    "QUICK_STOP",
    "READY",
    "STATES",
    "SWITCHED_ON",
    "command_of",
    "controlword_toward",
    "drive_transition",
    "state_of",
    "statusword_of",
]

NOT_READY = "not_ready_to_switch_on"
DISABLED = "switch_on_disabled"
READY = "ready_to_switch_on"
SWITCHED_ON = "switched_on"
ENABLED = "operation_enabled"
QUICK_STOP = "quick_stop_active"
FAULT_REACTION = "fault_reaction_active"
FAULT = "fault"
STATES = (NOT_READY, DISABLED, READY, SWITCHED_ON, ENABLED, QUICK_STOP, FAULT_REACTION, FAULT)

#: Modes of operation (object 0x6060) the driver uses: profile velocity, cyclic sync velocity.
MODES = {"profile_velocity": 3, "cyclic_sync_velocity": 9}

# Controlword (0x6040) commands; bits: 0 switch on, 1 enable voltage, 2 quick stop (active
# low), 3 enable operation, 7 fault reset (rising edge).
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_DISABLE_OPERATION = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080

# Statusword (0x6041): (mask, value) of each state, bits 0-3, 5 and 6.
_SW_PATTERNS = (
    (NOT_READY, 0x4F, 0x00),
    (DISABLED, 0x4F, 0x40),
    (READY, 0x6F, 0x21),
    (SWITCHED_ON, 0x6F, 0x23),
    (ENABLED, 0x6F, 0x27),
    (QUICK_STOP, 0x6F, 0x07),
    (FAULT_REACTION, 0x4F, 0x0F),
    (FAULT, 0x4F, 0x08),
)
#: Statusword bit 4: voltage enabled (the power stage has its DC bus); bit 9: remote.
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200


def state_of(statusword: int) -> str:
    """The drive's state from its statusword (unknown patterns read as not ready)."""
    for name, mask, value in _SW_PATTERNS:
        if statusword & mask == value:
            return name
    return NOT_READY


def statusword_of(state: str, remote: bool = True) -> int:
    """The statusword a drive in ``state`` reports (bit 4 set while the stage is powered)."""
    value = next(v for name, _, v in _SW_PATTERNS if name == state)
    if state in (SWITCHED_ON, ENABLED, QUICK_STOP, FAULT_REACTION):
        value |= SW_VOLTAGE_ENABLED
    return value | (SW_REMOTE if remote else 0)


def command_of(controlword: int) -> str:
    """The device-control command a controlword encodes (bit 7 aside): ``shutdown``,
    ``switch_on``, ``enable_operation``, ``disable_voltage``, ``quick_stop`` or ``none``.

    ``switch_on`` is also "disable operation" (the same bits, 0x07): which one it means
    depends on the state the drive is in."""
    cw = controlword & 0x0F
    if cw & 0x02 == 0:
        return "disable_voltage"  # xxxx xx0x
    if cw & 0x04 == 0:
        return "quick_stop"  # xxxx x01x
    if cw & 0x07 == 0x06:
        return "shutdown"  # xxxx x110
    if cw == 0x07:
        return "switch_on"
    if cw == 0x0F:
        return "enable_operation"
    return "none"


#: Slave side: (state, command) -> (new state, transition number).
_TRANSITIONS = {
    (DISABLED, "shutdown"): (READY, 2),
    (READY, "switch_on"): (SWITCHED_ON, 3),
    (READY, "enable_operation"): (SWITCHED_ON, 3),  # 3 now, 4 on the next cycle
    (SWITCHED_ON, "enable_operation"): (ENABLED, 4),
    (ENABLED, "switch_on"): (SWITCHED_ON, 5),  # disable operation
    (SWITCHED_ON, "shutdown"): (READY, 6),
    (READY, "disable_voltage"): (DISABLED, 7),
    (READY, "quick_stop"): (DISABLED, 7),
    (ENABLED, "shutdown"): (READY, 8),
    (ENABLED, "disable_voltage"): (DISABLED, 9),
    (SWITCHED_ON, "disable_voltage"): (DISABLED, 10),
    (SWITCHED_ON, "quick_stop"): (DISABLED, 10),
    (ENABLED, "quick_stop"): (QUICK_STOP, 11),
    (QUICK_STOP, "disable_voltage"): (DISABLED, 12),
    (QUICK_STOP, "enable_operation"): (ENABLED, 16),
}


def drive_transition(state: str, controlword: int, previous_controlword: int) -> tuple[str, int]:
    """A drive's next state after receiving ``controlword`` in ``state``, and the transition
    number (-1 = none). Fault reset (15) is the rising edge of bit 7 in ``fault``; the
    automatic transitions (0, 1: power-up; 13, 14: a fault) are the drive's own."""
    if state == FAULT:
        rising = controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET
        return (DISABLED, 15) if rising else (FAULT, -1)
    if state in (NOT_READY, FAULT_REACTION):
        return state, -1
    return _TRANSITIONS.get((state, command_of(controlword)), (state, -1))


def controlword_toward(state: str, target: str) -> int:
    """Master side: the controlword that moves a drive in ``state`` one transition toward
    ``target`` (``operation_enabled``, ``switched_on``, ``switch_on_disabled`` or
    ``quick_stop_active``), or holds it there. A drive in ``fault`` gets "disable voltage":
    resetting a fault is a separate, explicit request (:data:`CW_FAULT_RESET`)."""
    if state in (FAULT, FAULT_REACTION, NOT_READY):
        return CW_DISABLE_VOLTAGE
    if target == DISABLED:
        return CW_DISABLE_VOLTAGE
    if target == QUICK_STOP:
        # from operation enabled: quick stop (11); elsewhere the stage is off already
        return CW_QUICK_STOP if state in (ENABLED, QUICK_STOP) else CW_DISABLE_VOLTAGE
    if state == QUICK_STOP:
        return CW_DISABLE_VOLTAGE  # leave the quick stop through switch on disabled (12)
    if target == ENABLED:
        return {DISABLED: CW_SHUTDOWN, READY: CW_SWITCH_ON}.get(state, CW_ENABLE_OPERATION)
    if target == SWITCHED_ON:
        return CW_SHUTDOWN if state == DISABLED else CW_SWITCH_ON
    raise ValueError(f"unknown target state {target!r}")
