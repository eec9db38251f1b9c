"""The hardware interface of a pump driver, and the driver plugins.

A driver is an object, not a node (ros2_control's hardware interface): it opens the hardware,
reads the angle, writes the voltage, powers the stage on and off and reports its health. The
same object runs in either shell:

- the topic shell (:class:`ehs_control.driver.node.ActuatorDriverNode`, e.g. ``ros2 run ehs_sim
  plant``): the driver's own process on the topic contract, the design card's three-process
  shape;
- the in-process executive (:mod:`ehs_control.executive`, ``ros2 run ehs_control ofnbsmc
  --ros-args -p driver:=sim``): the driver in the controller's process, one real-time loop
  read -> law -> write with no middleware inside the period.

The safety decisions (:class:`ehs_control.core.safety.DriverSafety`: arming, e-stop, command
watchdog, voltage and slew limits) stay on the driver side in both shells, configured from the
``safety.*`` keys of the driver's parameter section (:attr:`ActuatorDriver.section`).

Drivers are plugins, found by entry point (group :data:`DRIVER_GROUP`, the Python counterpart of
pluginlib): a distribution registers ``name = package.module:DriverClass`` and the shells load it
by ``name`` (:func:`load_driver`). ``ehs_sim`` registers ``sim``, the simulated EHPS.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError

__all__ = [
    "DRIVER_GROUP",
    "ActuatorDriver",
    "BlockRecord",
    "available_drivers",
    "driver_class",
    "load_driver",
]

#: The entry-point group of driver plugins.
DRIVER_GROUP = "ehs_control.drivers"


class ActuatorDriver:
    """Base of every pump driver; subclasses implement the hardware calls.

    Times: ``k`` is the driver's tick (0, 1, ...), ``stamp_ns`` the tick's time on the run's
    clock (system time in wall-clock mode, ``k h`` in lockstep). A driver is used from one
    thread at a time (the real-time loop): it needs no locks.
    """

    #: The schema section of the driver's parameters (``period``, ``safety.*`` of the actuator
    #: side, and its own keys); the shells declare it as ROS parameters.
    section: str = ""
    #: Further schema sections it reads (the simulator needs ``run.duration``).
    extra_sections: tuple[str, ...] = ()
    #: A simulator that can advance time per period on demand (lockstep).
    lockstep_capable = False
    #: Set by the shell before :meth:`open`: the run is in lockstep (time advances per
    #: answered period, not with the wall clock).
    lockstep = False
    #: A simulation (its settings describe the run: logged as ``/ehs/sim/config``, with truth).
    simulator = False
    #: Columns the driver adds to the actuator side's record (``record_extras``).
    record_fields: tuple[str, ...] = ()
    #: The run length in ticks if the driver ends the run (a simulation), else None.
    n_ticks: int | None = None
    #: Why the driver stopped the run ('' = it did not).
    stopped_early = ""
    #: How late a sample :meth:`read` returns may be [s] (a bus cycle's held sample): the
    #: actuator side's sensor check allows for it (:class:`ehs_control.core.safety.MotionCheck`).
    sample_delay = 0.0
    #: A fault the hardware reports ('' = none): the shells then hold the pump at 0 V, refuse
    #: to arm (driver state ``fault``) and, in the controller's process, latch the
    #: controller's fault ``driver_fault``, until :meth:`reset_fault` clears it. Read every
    #: tick; set it from :meth:`read` or :meth:`write`.
    fault = ""

    def __init__(self, sections: Mapping[str, Mapping[str, Any]]) -> None:
        """``sections``: validated parameter sections, at least :attr:`section` and
        :attr:`extra_sections`."""
        self.sections = sections
        self.cfg = sections[self.section]
        self.period = float(self.cfg["period"])

    # -- the hardware calls ---------------------------------------------------------------
    def open(self) -> None:
        """Connect to the hardware (the stage stays powered off)."""

    def close(self) -> None:
        """Release the hardware; the pump must be at 0 V afterwards."""

    def read(self, k: int, stamp_ns: int) -> float | None:
        """The measured angle [rad] at tick ``k`` (None: no sample this tick)."""
        raise NotImplementedError

    def write(self, u: float, k: int, stamp_ns: int) -> bool:
        """Hold the pump at ``u`` [V] until the next tick; False = cannot go on (stop)."""
        raise NotImplementedError

    def hold(self, k: int, stamp_ns: int, u: float) -> bool:
        """A period the loop missed: the pump kept ``u`` [V] (hardware holds its last
        output by itself; a simulator steps the period). False = cannot go on."""
        del k, stamp_ns, u
        return True

    def enable(self) -> None:
        """Power stage on (called when armed)."""

    def disable(self) -> None:
        """Power stage off, pump at 0 V (disarm, e-stop, shutdown)."""

    def estop(self, engaged: bool) -> None:
        """The e-stop was engaged or released (a drive with a quick stop uses it; the shells
        call :meth:`disable` as well)."""
        del engaged

    def reset_fault(self) -> str:
        """Clear :attr:`fault` (a drive: send its fault reset); returns what was done. A fault
        whose cause persists comes back at the next tick."""
        fault, self.fault = self.fault, ""
        return f"cleared: {fault}" if fault else "no driver fault"

    def health(self) -> dict[str, Any]:
        """Extra diagnostic values (temperatures, bus errors, ...)."""
        return {}

    # -- optional, for simulators -----------------------------------------------------------
    def truth(self, k: int, out: np.ndarray) -> bool:
        """Fill ``out`` with the true state at tick ``k`` (``ehs_control.core.laws.TRUTH_NAMES``);
        False = no truth (hardware)."""
        del k, out
        return False

    def record_extras(self, row: np.ndarray, k: int) -> None:
        """Fill the :attr:`record_fields` columns of tick ``k`` (``row`` holds just them)."""
        del row, k

    # -- optional, for simulators that run lockstep blocks compiled -------------------------
    #: :meth:`run_block`, :meth:`save_state` and :meth:`restore_state` are implemented.
    block_capable = False

    def run_block(self, controller: Any, refs: np.ndarray, k0: int, rec: BlockRecord) -> int:
        """Lockstep: run ticks ``k0 .. k0 + len(refs) - 1`` closed loop, in compiled code,
        with ``controller`` (an :class:`ehs_control.core.laws.Controller`, stepped at each
        tick's reading and reference row, its voltage written unchanged), as the executive's
        per-tick path would if no safety layer acted. Fills ``rec``'s first rows; returns how
        many ticks ran regularly (the plant in range after each, no injected fault due; fewer
        than asked: the driver's and the controller's state may be past them, so the caller
        restores it with :meth:`restore_state` before going on). The caller checks the
        rows with the safety layers' block forms and keeps only what they pass."""
        raise NotImplementedError

    def save_state(self) -> Any:
        """A copy of everything :meth:`run_block` changes in the driver."""
        raise NotImplementedError

    def restore_state(self, state: Any) -> None:
        """Back to a :meth:`save_state` copy."""
        raise NotImplementedError


@dataclass
class BlockRecord:
    """Rows of a :meth:`ActuatorDriver.run_block`: per tick the angle read [rad], the voltage
    written [V], the controller's read-out after its step and the truth at the tick
    (``ehs_control.core.laws.TRUTH_NAMES``)."""

    y: np.ndarray
    u: np.ndarray
    est: np.ndarray
    truth: np.ndarray

    @classmethod
    def empty(cls, n: int, n_estimates: int, n_truth: int) -> BlockRecord:
        return cls(np.zeros(n), np.zeros(n), np.zeros((n, n_estimates)), np.zeros((n, n_truth)))


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=DRIVER_GROUP)}


def available_drivers() -> list[str]:
    """Names of the installed driver plugins."""
    return sorted(_entry_points())


def driver_class(name: str) -> type[ActuatorDriver]:
    """The driver class registered as ``name`` in :data:`DRIVER_GROUP`."""
    eps = _entry_points()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise ConfigError(f"driver {name!r} is not an installed driver plugin (known: {known})")
    try:
        cls = eps[name].load()
    except Exception as err:  # noqa: BLE001 - a broken plugin is a configuration error here
        raise ConfigError(f"driver {name!r} ({eps[name].value}) cannot be loaded: {err}") from err
    if not (isinstance(cls, type) and issubclass(cls, ActuatorDriver)):
        raise ConfigError(f"driver {name!r} ({eps[name].value}) is not an ActuatorDriver class")
    return cls


def load_driver(name: str, sections: Mapping[str, Mapping[str, Any]]) -> ActuatorDriver:
    """Build the driver plugin ``name`` from validated parameter ``sections``."""
    return driver_class(name)(sections)
