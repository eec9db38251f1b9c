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

from ehs_control.core.laws import N_TRUTH
from ehs_control.driver.interface import ActuatorDriver, BlockRecord
from ehs_sim.core.engine import run_ticks
from ehs_sim.core.noise import NoiseSource, quantise
from ehs_sim.core.plant import N_STATES, Plant

__all__ = ["JUMP_RAD", "SimDriver", "wall_executive"]

_NONE = np.zeros(0)
_NO_MISSES = np.zeros(0, dtype=np.bool_)


def _load_block_loop(plant: Plant) -> None:
    """Call the compiled loop for zero ticks with :meth:`SimDriver.run_block`'s argument types."""
    v, m = np.zeros(1), np.zeros((1, 1))
    run_ticks(
        0, 0, plant.x.copy(), plant.pp, plant.period, 1, 1.0, 0.0, 1, 0, 0, 0.0, 0.0, 1.0,
        v, v, m, v, np.zeros((0, 4)), _NONE, 0, _NONE, False, np.zeros((0, N_STATES)), _NONE,
        _NONE, m, plant._work, plant._jac, v, v, m, _NO_MISSES, 0, plant.method,
    )  # fmt: skip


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
        _load_block_loop(self.plant)  # and the block loop (a first load in a run stalls it)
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
        quantise(0.0, self.quantisation_bits)  # loaded now: its first call took 6-8 ms of tick 0
        at = float(c["inject.at"])  # [s]; inf = never
        first = at if math.isinf(at) else round(at / self.plant.period)
        self.inject = (c["inject.kind"], first, int(c["inject.ticks"]))
        self._rec_x = np.zeros((0, N_STATES))  # run_block's states, grown to its record
        self._truth = np.zeros(N_TRUTH)  # run_block's scratch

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

    # -- compiled lockstep blocks -------------------------------------------------------------
    @property
    def block_capable(self) -> bool:  # type: ignore[override]
        """True for this class itself with its own plant and noise: :meth:`run_block` runs the
        engine's loop on them directly, so a subclass (whatever it changes: ``read``,
        ``write``, ``fault``, the plant's ``step``) runs tick by tick unless it says otherwise
        by overriding this property."""
        return (
            type(self) is SimDriver
            and type(self.plant) is Plant
            and type(self.noise) is NoiseSource
        )

    def run_block(self, controller: Any, refs: np.ndarray, k0: int, rec: BlockRecord) -> int:
        """The offline engine's compiled loop (:func:`ehs_sim.core.engine.run_ticks`) over
        ticks ``k0 ..``: each tick's reading, law step and plant period are those of
        :meth:`read`, ``controller.step`` and :meth:`write`. Stops short of an injected
        measurement fault (those ticks run through :meth:`read`)."""
        plant = self.plant
        n = len(refs)
        kind, at, ticks = self.inject
        if kind != "none" and k0 < at + ticks:
            n = int(min(n, max(at - k0, 0)))  # (at = inf: never)
        if n <= 0 or plant.tick != k0:
            return 0
        if self._rec_x.shape[0] < n:
            self._rec_x = np.zeros((rec.y.size, N_STATES))
        noise = self.noise.values[k0 : k0 + n]
        if noise.size < n:  # past the prepared horizon: no noise (``NoiseSource.at_tick``)
            noise = np.concatenate((noise, np.zeros(n - noise.size)))
        sc = plant.scenario
        reached = run_ticks(
            k0, k0 + n, plant.x, plant.pp, plant.period, plant.substeps, plant.tol,
            plant.err_tol, plant.max_substeps, sc.leak_tick, sc.load_tick, sc.leak, sc.load,
            plant.angle_limit, controller.cp, controller.pp, controller.centres, controller.xs,
            np.ascontiguousarray(refs), np.ascontiguousarray(noise), self.quantisation_bits,
            _NONE, False, self._rec_x, rec.y, rec.u, rec.est, plant._work, plant._jac,
            self._truth, controller.estimates, controller.rbf_work, _NO_MISSES, k0, plant.method,
        )  # fmt: skip
        ran = reached - k0
        plant.tick += ran
        x = self._rec_x[:ran]
        rec.truth[:ran, :N_STATES] = x
        rec.truth[:ran, N_STATES], rec.truth[:ran, N_STATES + 1] = sc.at_ticks(k0 + np.arange(ran))
        # regular: every state after a tick finite and in range (Plant.step's test)
        after = np.vstack((x[1:], plant.x[None, :]))
        ok = np.isfinite(after.sum(axis=1)) & (np.abs(after[:, 0]) < plant.angle_limit)
        bad = np.flatnonzero(~ok)
        return int(bad[0]) if bad.size else ran

    def save_state(self) -> tuple[np.ndarray, int]:
        return self.plant.x.copy(), self.plant.tick

    def restore_state(self, state: tuple[np.ndarray, int]) -> None:
        self.plant.x[:], self.plant.tick = state[0], state[1]


def wall_executive(
    law: str,
    duration: float,
    settings: tuple[str, ...] = (),
    driver_cls: type[SimDriver] = SimDriver,
    ring_rows: int = 1 << 16,
) -> Any:
    """An :class:`~ehs_control.executive.loop.Executive` on ``driver_cls`` (the simulated
    EHPS or a subclass), wall clock, the actuator armed at start, for runs without ROS (the
    fault suite's in-process cases, ``bench/bench_tick.py``); ``settings``: more
    ``section.key=value`` overrides. Its ring is ``ex.ring``; run it with ``ex.run``."""
    from ehs_control.core.laws import Controller
    from ehs_control.core.params import load_config
    from ehs_control.core.reference import TickSampler
    from ehs_control.core.trajectories import trajectory_from_config
    from ehs_control.executive.loop import ROW_FIELDS, Executive
    from ehs_control.executive.ring import TickRing

    cfg = load_config(
        [],
        [
            f"controller.law={law}",
            "controller.ros.clock_mode=wall",
            "plant.safety.arm_on_start=true",
            f"run.duration={duration}",
            *settings,
        ],
    )
    driver = driver_cls({s: cfg[s] for s in ("plant", "run")})
    traj = trajectory_from_config(cfg["trajectory"])
    ctl = Controller(cfg["controller"], traj.peak_speed())
    ctl.warm_up()
    ring = TickRing(ROW_FIELDS, ring_rows)
    h = float(cfg["controller"]["period"])
    return Executive(driver, cfg["controller"], cfg["plant"], TickSampler(traj, h, 0.0), ctl, ring)
