"""The ``plant`` section: the simulated EHPS (:mod:`ehs_sim.core.plant`: physical parameters,
integrator, scenario, initial state, noise), its node (:mod:`ehs_sim.nodes.plant`, the ``sim``
driver's topic shell: ``ros.*``), the actuator side's safety settings every driver declares, and
fault injection (``inject.*``, also read by the simulated CiA 402 drive).

Registered on import (order 10, first in files) and named in the entry-point group
``ehs_control.parameters``, so a process that never imports the simulator (a controller node
reading config/ehs.yaml) still knows the section.
"""

from __future__ import annotations

import math

from ehs_control.core.model_params import physical_params
from ehs_control.core.params import Param, register_section, ros_params, wait_for_recorders
from ehs_control.core.safety_params import DRIVER_SAFETY

__all__ = ["PLANT_PARAMS"]

PLANT_PARAMS: list[Param] = [
    *physical_params("", "plant truth"),
    Param(
        "period", 1.0e-4, "plant step = control period (zero-order hold on u)", "s", 0.0, 0.1, True
    ),
    Param(
        "integrator.method",
        "rodas3",
        "plant integrator: rodas3 = Rosenbrock RODAS3 with step-size control inside the period "
        "(docs/integrator.md), sdirk3 = the former SDIRK3 with fixed substeps and period redo",
        choices=("rodas3", "sdirk3"),
    ),
    Param("integrator.substeps", 2, "sdirk3: substeps per control period", "", 1, 1000),
    Param(
        "integrator.error_tol",
        3.0e-9,
        "local error as the angle it becomes (docs/integrator.md); rodas3: per step, above it "
        "the step is retried shorter (must be > 0); sdirk3: per period, above it the period is "
        "redone with more substeps, 0 = fixed substeps",
        "rad",
        0.0,
    ),
    Param(
        "integrator.max_substeps",
        256,
        "most steps (rodas3: tried, sdirk3: substeps) error control may give one period",
        "",
        1,
        100000,
    ),
    Param(
        "integrator.newton_tol",
        1.0e-10,
        "sdirk3: Newton tolerance, relative to each state's scale",
        "",
        0.0,
        1.0e-3,
        True,
    ),
    Param(
        "scenario.leak_start",
        6.0,
        "time leakage switches on (S2); beyond the run = never",
        "s",
        0.0,
        allow_inf=True,
    ),
    Param(
        "scenario.load_start",
        12.0,
        "time the load torque switches on (S3)",
        "s",
        0.0,
        allow_inf=True,
    ),
    Param("initial.angle", 0.0, "initial angle phi(0)", "rad", -math.pi, math.pi),
    Param("initial.velocity", 0.0, "initial angular velocity", "rad/s"),
    Param("initial.p1", 0.0, "initial chamber 1 gauge pressure", "Pa"),
    Param("initial.p2", 0.0, "initial chamber 2 gauge pressure", "Pa"),
    Param(
        "limits.angle",
        1.2,
        "angle range the volumes stay positive in; leaving it stops the run",
        "rad",
        0.0,
        None,
        True,
    ),
    Param("noise.enabled", True, "add band-limited white noise to the measured angle"),
    Param(
        "noise.power",
        1.0e-15,
        "noise power (Simulink convention, variance = power/sample_time)",
        "rad^2 s",
        0.0,
    ),
    Param("noise.sample_time", 1.0e-4, "noise sample (hold) time", "s", 0.0, None, True),
    Param("noise.seed", 0, "seed of the noise generator", "", 0, 2**63 - 1),
    Param(
        "noise.quantisation_bits",
        0,
        "absolute encoder of this many bits over one turn: the measured angle (noise included) "
        "rounded to the nearest multiple of 2 pi / 2^bits rad (16 bits: 9.587e-5 rad); 0 = off",
        "bits",
        0,
        52,
    ),
    *ros_params("plant node"),
    Param("ros.publish_truth", True, "plant node: publish the true state on /ehs/sim/truth"),
    Param(
        "ros.start_ns",
        0,
        "plant node (wall): system time [ns] of tick 0; 0 = the next period",
        "ns",
        0,
    ),
    Param("ros.clock_every", 10, "plant node (sim): publish /clock every N ticks", "", 1),
    Param(
        "ros.state_every",
        1,
        "plant node: publish /ehs/sim/truth and /ehs/driver/state every N ticks (while "
        "listened to; 0 = never)",
        "",
        0,
    ),
    Param(
        "ros.resend_timeout",
        0.05,
        "plant node (sim): re-send the angle if no command came within this wall time",
        "s",
        0.0,
        None,
        True,
    ),
    wait_for_recorders("plant node"),
    Param(
        "ros.recorder_window",
        32,
        "plant node (sim, with recorders): run at most this many ticks ahead of the slowest "
        "recorder's acknowledged tick, so that no per-tick message can be lost",
        "",
        1,
        1000,
    ),
    Param(
        "ros.recorder_timeout",
        10.0,
        "plant node (sim, with recorders): stop waiting for a recorder that acknowledged "
        "nothing new for this long (wall time; logged as an error)",
        "s",
        0.0,
        None,
        True,
    ),
    *DRIVER_SAFETY,
    Param(
        "inject.kind",
        "none",
        "plant node, fault injection: what the published angle does from inject.at on",
        choices=("none", "nan", "out_of_range", "jump", "silence"),
    ),
    Param(
        "inject.drive_fault",
        "none",
        "the simulated CiA 402 drive (canopen402 driver): this drive fault from inject.at on",
        choices=("none", "over_current", "lost_heartbeat", "frozen_position", "bus_off"),
    ),
    Param(
        "inject.at",
        math.inf,
        "plant node, fault injection: from this simulated time",
        "s",
        0.0,
        allow_inf=True,
    ),
    Param("inject.ticks", 1, "plant node, fault injection: for this many ticks", "", 1),
]

register_section("plant", PLANT_PARAMS, order=10)
