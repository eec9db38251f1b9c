"""The simulated EHPS as a pump driver (plugin ``sim``): plant, sensor noise, fault injection.

The plant is :class:`ehs_sim.core.plant.Plant` and the noise
:class:`ehs_sim.core.noise.NoiseSource`, the objects the offline engine's loop mirrors, so a
lockstep run through this driver ticks exactly as ``ehs simulate`` does: at tick k the angle
read is phi(t_k) + n_k, and the voltage written is held over [t_k, t_k + h) while the plant
advances one period.

Parameters: the ``plant`` section (model, scenario, noise, ``inject.*``, and the actuator
side's ``period`` and ``safety.*``) and ``run.duration`` (the run is ``duration / h + 1``
ticks).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ehs_control.driver.interface import ActuatorDriver
from ehs_sim.core.noise import NoiseSource, quantise
from ehs_sim.core.plant import Plant

__all__ = ["JUMP_RAD", "SimDriver"]

#: ``inject.kind = jump``: the measured angle is this far off [rad] (in range, implausible).
JUMP_RAD = 0.5


class SimDriver(ActuatorDriver):
    """The simulated pump and actuator; lockstep-capable."""

    section = "plant"
    extra_sections = ("run",)
    lockstep_capable = True
    simulator = True
    #: record columns: the true state and the disturbances in force at the tick
    record_fields = ("phi", "w", "p1", "p2", "ct", "tau_load")

    def __init__(self, sections: Mapping[str, Mapping[str, Any]]) -> None:
        super().__init__(sections)
        c = self.cfg
        self.plant = Plant(c)
        Plant(c).step(0.0)  # load the compiled integrator before the first period
        self.powered = False  # armed (enable) or not: what a run that went unstable was doing
        self.n_ticks = int(round(float(sections["run"]["duration"]) / self.plant.period)) + 1
        self.noise = NoiseSource(
            c["noise.enabled"],
            c["noise.power"],
            c["noise.sample_time"],
            c["noise.seed"],
            self.plant.period,
            self.n_ticks,
        )
        self.quantisation_bits = int(c["noise.quantisation_bits"])
        at = float(c["inject.at"])  # [s]; inf = never
        first = at if math.isinf(at) else round(at / self.plant.period)
        self.inject = (c["inject.kind"], first, int(c["inject.ticks"]))

    def read(self, k: int, stamp_ns: int) -> float | None:
        y = quantise(float(self.plant.x[0]) + self.noise.at_tick(k), self.quantisation_bits)
        kind, at, ticks = self.inject
        if kind != "none" and at <= k < at + ticks:
            if kind == "jump":
                return y + JUMP_RAD
            return {"nan": math.nan, "out_of_range": 10.0 * self.plant.angle_limit}.get(kind)
        return y

    def write(self, u: float, k: int, stamp_ns: int) -> bool:
        try:
            self.plant.step(u)
        except FloatingPointError as err:
            self.stopped_early = (
                f"{err}: the loop is unstable"
                if self.powered
                else f"{err}: the actuator left its range while not armed (0 V; the load and "
                "the leakage moved it: arm it sooner, or start without a load)"
            )
            return False
        return True

    def enable(self) -> None:
        self.powered = True

    def disable(self) -> None:
        self.powered = False

    def hold(self, k: int, stamp_ns: int, u: float) -> bool:
        """A missed period: the pump kept ``u``; the plant advances with it."""
        return self.write(u, k, stamp_ns)

    def truth(self, k: int, out: np.ndarray) -> bool:
        out[:4] = self.plant.x
        out[4], out[5] = self.plant.scenario.at_tick(k)
        return True

    def record_extras(self, row: np.ndarray, k: int) -> None:
        ct, tau = self.plant.scenario.at_tick(k)
        row[:] = (*self.plant.x.tolist(), ct, tau)

    def health(self) -> dict[str, Any]:
        return {"sim_time_s": self.plant.time}
