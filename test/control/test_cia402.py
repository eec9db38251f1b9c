"""The CiA 402 power state machine against the profile's own tables (CiA 402-2, device control).

The reference is written out here from the standard, not computed: the statusword patterns of
each state, the controlword of each command, and the numbered transitions between states.
"""

from __future__ import annotations

import itertools

import pytest

from ehs_control.driver import cia402 as c

# (state, statusword as a drive reports it: bits 0-6, voltage enabled bit 4 where powered)
STATUSWORDS = [
    (c.NOT_READY, 0x0000),
    (c.DISABLED, 0x0040),
    (c.READY, 0x0021),
    (c.SWITCHED_ON, 0x0033),
    (c.ENABLED, 0x0037),
    (c.QUICK_STOP, 0x0017),
    (c.FAULT_REACTION, 0x001F),
    (c.FAULT, 0x0008),
]
# controlword commands (bits 0-3, 7): CiA 402-2 table "device control commands"
COMMANDS = {
    "shutdown": 0x0006,
    "switch_on": 0x0007,
    "disable_voltage": 0x0000,
    "quick_stop": 0x0002,
    "disable_operation": 0x0007,
    "enable_operation": 0x000F,
}
# transition number: (from, command, to)
TRANSITIONS = {
    2: (c.DISABLED, "shutdown", c.READY),
    3: (c.READY, "switch_on", c.SWITCHED_ON),
    4: (c.SWITCHED_ON, "enable_operation", c.ENABLED),
    5: (c.ENABLED, "disable_operation", c.SWITCHED_ON),
    6: (c.SWITCHED_ON, "shutdown", c.READY),
    7: (c.READY, "disable_voltage", c.DISABLED),
    8: (c.ENABLED, "shutdown", c.READY),
    9: (c.ENABLED, "disable_voltage", c.DISABLED),
    10: (c.SWITCHED_ON, "disable_voltage", c.DISABLED),
    11: (c.ENABLED, "quick_stop", c.QUICK_STOP),
    12: (c.QUICK_STOP, "disable_voltage", c.DISABLED),
    16: (c.QUICK_STOP, "enable_operation", c.ENABLED),
}


@pytest.mark.parametrize(("state", "statusword"), STATUSWORDS)
def test_statusword_decodes_to_its_state_whatever_the_other_bits(state: str, statusword: int):
    assert c.state_of(statusword) == state
    for noise in (0x0080, 0x0200, 0x0400, 0x0800, 0xFF80):  # warning, remote, target reached...
        assert c.state_of(statusword | noise) == state
    assert c.state_of(c.statusword_of(state)) == state


@pytest.mark.parametrize("number", sorted(TRANSITIONS))
def test_every_commanded_transition(number: int) -> None:
    start, command, end = TRANSITIONS[number]
    assert c.drive_transition(start, COMMANDS[command], 0) == (end, number)


def test_the_quick_stop_and_disable_voltage_commands_also_leave_ready_and_switched_on() -> None:
    # transitions 7 and 10 are "disable voltage" or "quick stop"
    assert c.drive_transition(c.READY, COMMANDS["quick_stop"], 0) == (c.DISABLED, 7)
    assert c.drive_transition(c.SWITCHED_ON, COMMANDS["quick_stop"], 0) == (c.DISABLED, 10)


def test_every_other_command_leaves_the_state_as_it_is() -> None:
    expected = {(s, COMMANDS[cmd]): (e, n) for n, (s, cmd, e) in TRANSITIONS.items()}
    expected[(c.READY, COMMANDS["quick_stop"])] = (c.DISABLED, 7)
    expected[(c.SWITCHED_ON, COMMANDS["quick_stop"])] = (c.DISABLED, 10)
    # "enable operation" in ready to switch on: 3 now, 4 at the next command (3 + 4)
    expected[(c.READY, COMMANDS["enable_operation"])] = (c.SWITCHED_ON, 3)
    states = (c.DISABLED, c.READY, c.SWITCHED_ON, c.ENABLED, c.QUICK_STOP)
    for state, cw in itertools.product(states, set(COMMANDS.values())):
        assert c.drive_transition(state, cw, 0) == expected.get((state, cw), (state, -1))


def test_fault_reset_is_the_rising_edge_of_bit_7() -> None:
    assert c.drive_transition(c.FAULT, 0x0080, 0x0000) == (c.DISABLED, 15)
    assert c.drive_transition(c.FAULT, 0x0080, 0x0080) == (c.FAULT, -1)  # held high: no edge
    assert c.drive_transition(c.FAULT, 0x000F, 0x0000) == (c.FAULT, -1)  # enable: ignored


def test_fault_reaction_and_not_ready_ignore_commands() -> None:
    for state, cw in itertools.product((c.FAULT_REACTION, c.NOT_READY), COMMANDS.values()):
        assert c.drive_transition(state, cw, 0) == (state, -1)


@pytest.mark.parametrize("target", [c.ENABLED, c.SWITCHED_ON, c.DISABLED])
@pytest.mark.parametrize("start", [c.DISABLED, c.READY, c.SWITCHED_ON, c.ENABLED, c.QUICK_STOP])
def test_the_master_reaches_every_target_from_every_state(start: str, target: str) -> None:
    """Master and drive together: at most 4 cycles (quick stop -> disabled -> ready -> ...)."""
    state, previous = start, 0
    for _ in range(4):
        cw = c.controlword_toward(state, target)
        state, _ = c.drive_transition(state, cw, previous)
        previous = cw
    assert state == target


def test_the_master_quick_stops_an_enabled_drive_and_never_enables_a_faulted_one() -> None:
    assert c.controlword_toward(c.ENABLED, c.QUICK_STOP) == COMMANDS["quick_stop"]
    assert c.controlword_toward(c.SWITCHED_ON, c.QUICK_STOP) == COMMANDS["disable_voltage"]
    for state in (c.FAULT, c.FAULT_REACTION, c.NOT_READY):
        assert c.controlword_toward(state, c.ENABLED) == COMMANDS["disable_voltage"]
