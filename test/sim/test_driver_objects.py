"""Every installed driver plugin passes the driver-object conformance suite (the calls the
in-process executive makes); the topic-shell suite is ``test/ros/test_driver_conformance.py``."""

from __future__ import annotations

import itertools

import pytest

from ehs_control.core.params import load_config
from ehs_control.driver.interface import available_drivers, driver_class
from ehs_control.driver.object_conformance import *  # noqa: F403 - the suite's tests and fixtures

_CHANNELS = itertools.count()


@pytest.fixture(params=available_drivers())
def driver_factory(request):
    """Each installed plugin, with the settings that let it run here (the simulated drive)."""
    name = request.param
    overrides = {"canopen402": [f"canopen.bus.channel=objects-{next(_CHANNELS)}"]}.get(name, [])
    cfg = load_config([], [*overrides, "run.duration=2.0"]).as_dict()
    return lambda: driver_class(name)(cfg)


def test_the_suite_fails_a_driver_that_breaks_the_contract() -> None:
    """A driver whose angle goes NaN, whose reset keeps its fault, and whose health is not
    plain data fails the suite's checks (the suite can fail)."""
    import math

    from ehs_control.driver import object_conformance as suite
    from ehs_sim.drivers.sim import SimDriver

    class Bad(SimDriver):
        def read(self, k, stamp_ns):
            return math.nan if k == 5000 else super().read(k, stamp_ns)

        def reset_fault(self):
            return "kept"

        def health(self):
            return {"t": object()}

    cfg = load_config([], ["run.duration=2.0"]).as_dict()
    drv = Bad(cfg)
    with pytest.raises(AssertionError):
        suite.test_reads_and_writes_for_a_while(drv)
    with pytest.raises(AssertionError):
        suite.test_reset_fault_clears_a_fault_it_can_clear(Bad(cfg))
    with pytest.raises(TypeError):
        suite.test_health_is_plain_data(Bad(cfg))
