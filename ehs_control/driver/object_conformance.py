"""Conformance suite for driver *objects* (pytest): what the in-process executive relies on.

:mod:`ehs_control.driver.conformance` checks a driver through its topic shell, over DDS; this
suite checks the object itself, as ``-p driver:=NAME`` hosts it in the controller's process: the
calls of :class:`~ehs_control.driver.interface.ActuatorDriver` with their types, the power
calls in any order, the e-stop, the fault contract (``fault`` is text, ``reset_fault`` says
what it did), a ``health()`` that diagnostics can carry, and a ``close()`` that can be called
twice. A driver package runs it by providing ``driver_factory``::

    from ehs_control.driver.object_conformance import *  # noqa: F401,F403

    @pytest.fixture
    def driver_factory():
        def make():
            return MyDriver(load_config([], ["my_section.port=/dev/ttyX"]).as_dict())
        return make

No test asserts what reaches the pump (hardware cannot tell); the topic suite does that.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator

import pytest

from ehs_control.core.params import SCHEMA
from ehs_control.driver.interface import ActuatorDriver

__all__ = [
    "opened",
    "test_close_twice_is_safe",
    "test_declares_its_parameter_section",
    "test_health_is_plain_data",
    "test_power_calls_in_any_order",
    "test_reads_and_writes_for_a_while",
    "test_reset_fault_clears_a_fault_it_can_clear",
]

#: Ticks each test runs (a second of a 10 kHz loop).
TICKS = 10_000


@pytest.fixture
def opened(driver_factory: Callable[[], ActuatorDriver]) -> Iterator[ActuatorDriver]:
    """A driver built by ``driver_factory`` and opened; closed after the test."""
    drv = driver_factory()
    drv.lockstep = drv.lockstep_capable
    drv.open()
    try:
        yield drv
    finally:
        drv.close()


def _run(drv: ActuatorDriver, k0: int, n: int, u: float) -> int:
    period_ns = round(drv.period * 1e9)
    for k in range(k0, k0 + n):
        y = drv.read(k, k * period_ns)
        assert y is None or (isinstance(y, float) and math.isfinite(y)), y
        assert drv.write(u, k, k * period_ns) in (True, False)
    return k0 + n


def test_declares_its_parameter_section(driver_factory) -> None:
    drv = driver_factory()
    assert drv.section in SCHEMA and "period" in SCHEMA[drv.section]
    assert all(s in SCHEMA for s in drv.extra_sections)
    assert {"safety.voltage_limit", "safety.command_timeout"} <= set(SCHEMA[drv.section])
    assert drv.period > 0 and (drv.n_ticks is None or drv.n_ticks > 0)


def test_reads_and_writes_for_a_while(opened: ActuatorDriver) -> None:
    k = _run(opened, 0, TICKS // 2, 0.0)
    opened.enable()
    _run(opened, k, TICKS // 2, 1.0)
    opened.disable()
    assert isinstance(opened.fault, str) and opened.fault == "", opened.fault


def test_power_calls_in_any_order(opened: ActuatorDriver) -> None:
    k = 0
    for call in ("disable", "enable", "enable", "estop_on", "enable", "disable", "estop_off",
                 "enable", "disable", "disable"):  # fmt: skip
        if call.startswith("estop"):
            opened.estop(call == "estop_on")
        else:
            getattr(opened, call)()
        k = _run(opened, k, 100, 0.5)
    assert opened.fault == "", opened.fault


def test_reset_fault_clears_a_fault_it_can_clear(opened: ActuatorDriver) -> None:
    assert isinstance(opened.reset_fault(), str)  # no fault: says so
    opened.fault = "injected by the conformance suite"
    note = opened.reset_fault()
    assert isinstance(note, str) and note
    _run(opened, 0, 100, 0.0)
    assert opened.fault == "", opened.fault


def test_health_is_plain_data(opened: ActuatorDriver) -> None:
    _run(opened, 0, 100, 0.0)
    health = opened.health()
    assert isinstance(health, dict)
    json.dumps(health)  # diagnostics and logs carry it as text


def test_close_twice_is_safe(driver_factory) -> None:
    drv = driver_factory()
    drv.lockstep = drv.lockstep_capable
    drv.open()
    _run(drv, 0, 100, 0.0)
    drv.close()
    drv.close()
