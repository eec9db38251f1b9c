"""The ``trajectory`` section: the reference's kind and shape (:mod:`ehs_control.core.trajectories`,
checked by :mod:`ehs_control.core.reference`) and the trajectory node's settings
(:mod:`ehs_control.nodes.trajectory`). Registered on import (order 30)."""

from __future__ import annotations

import math

from ehs_control.core.params.registry import register_section
from ehs_control.core.params.schema import CLOCK_MODES, Param

__all__ = ["TRAJECTORY_KINDS", "TRAJECTORY_PARAMS"]

TRAJECTORY_KINDS = (
    "low", "high", "sine", "multisine", "p2p", "waypoints", "chirp", "prbs", "steps"
)  # fmt: skip

TRAJECTORY_PARAMS: list[Param] = [
    Param(
        "kind",
        "low",
        "reference: low/high = the paper's sines (T = 4 s / 2 s); waypoints = trajectory.file; "
        "chirp, prbs, steps = excitation for identification (docs/identification.md)",
        choices=TRAJECTORY_KINDS,
    ),
    Param("sine.amplitude", math.radians(30.0), "sine amplitude A0", "rad", 0.0, 1.2),
    Param("sine.period", 4.0, "sine period T (kind = sine)", "s", 0.0, None, True),
    Param("sine.offset", 0.0, "sine offset", "rad", -1.2, 1.2),
    Param("multisine.amplitudes", [0.3, 0.1, 0.05], "multi-sine amplitudes", "rad", 0.0, 1.2),
    Param("multisine.periods", [4.0, 1.3, 0.55], "multi-sine periods", "s", 0.0, None, True),
    Param("multisine.phases", [0.0, 0.7, 1.9], "multi-sine phases", "rad"),
    Param(
        "p2p.waypoints",
        [0.0, 0.4, -0.3, 0.2, 0.0],
        "point-to-point waypoints, visited in order",
        "rad",
        -1.2,
        1.2,
    ),
    Param(
        "p2p.move_time", 1.5, "duration of each septic (C3-continuous) move", "s", 0.0, None, True
    ),
    Param("p2p.dwell", 0.5, "rest at each waypoint", "s", 0.0),
    Param("chirp.amplitude", 0.2, "chirp amplitude (|offset| + amplitude <= 1.2)", "rad", 0.0, 1.2),
    Param("chirp.f0", 0.2, "chirp start frequency", "Hz", 0.0, 1000.0, True),
    Param("chirp.f1", 5.0, "chirp end frequency (linear sweep)", "Hz", 0.0, 1000.0, True),
    Param(
        "chirp.duration",
        20.0,
        "chirp sweep length T; offset at rest after it",
        "s",
        0.0,
        None,
        True,
    ),  # fmt: skip
    Param("chirp.taper", 0.5, "septic fade-in and fade-out of the chirp at each end", "s", 0.0),
    Param("chirp.offset", 0.0, "chirp operating point", "rad", -1.2, 1.2),
    Param("prbs.amplitude", 0.1, "PRBS level: offset +- amplitude", "rad", 0.0, 1.2),
    Param("prbs.offset", 0.0, "PRBS operating point", "rad", -1.2, 1.2),
    Param("prbs.bit_time", 0.25, "PRBS bit (clock) length", "s", 0.0, None, True),
    Param(
        "prbs.move_time", 0.1, "septic move between PRBS levels (<= bit_time)", "s", 0.0, None, True
    ),  # fmt: skip
    Param("prbs.order", 7, "PRBS register length: the bits repeat after 2^order - 1", "", 2, 16),
    Param("prbs.seed", 1, "PRBS register's initial state (not 0 mod 2^order)", "", 1, 65535),
    Param(
        "steps.amplitudes",
        [0.05, 0.15, 0.3],
        "steps: offset +a, back, -a, back, per amplitude",
        "rad",
        0.0,
        1.2,
    ),  # fmt: skip
    Param("steps.offset", 0.0, "steps' operating point", "rad", -1.2, 1.2),
    Param("steps.move_time", 0.3, "septic move of each step", "s", 0.0, None, True),
    Param("steps.dwell", 0.5, "rest after each step", "s", 0.0),
    Param(
        "file",
        "",
        "kind = waypoints: a CSV with a header row and columns t [s], position [rad], optional "
        "velocity [rad/s] and acceleration [rad/s^2], joined by quintic segments",
    ),
    Param("ros.clock_mode", "sim", "trajectory node: sim or wall", choices=CLOCK_MODES),
    Param(
        "ros.start_delay",
        1.0,
        "trajectory node (wall): the reference starts this long after it is published",
        "s",
        0.0,
    ),
    Param(
        "ros.start_ns",
        0,
        "trajectory node (wall): system time [ns] of the reference's t = 0; 0 = now + start_delay",
        "ns",
        0,
    ),
    Param(
        "ros.heartbeat_period",
        0.1,
        "trajectory node: re-publish the spec this often (the controller's reference watchdog)",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "ros.preview_rate",
        100.0,
        "rate of the /ehs/reference/preview samples",
        "Hz",
        0.0,
        None,
        True,
    ),
]

register_section("trajectory", TRAJECTORY_PARAMS, order=30)
