"""The ``recorder`` section: the MCAP recorder node's settings (:mod:`ehs_sim.nodes.recorder`).

Registered on import (order 50) and named in the entry-point group ``ehs_control.parameters``.
"""

from __future__ import annotations

from ehs_control.core.params import CLOCK_MODES, Param, register_section

__all__ = ["RECORDER_PARAMS"]

RECORDER_PARAMS: list[Param] = [
    Param(
        "path",
        "",
        "recorder node: the MCAP file to write; '' = ehs_<date>-<time>.mcap here",
    ),
    Param(
        "topics",
        "",
        "recorder node: comma-separated topics to record; '' = every topic of the contract",
    ),
    Param(
        "chunk_size",
        1048576,
        "recorder node: an MCAP chunk is closed when its messages reach this size",
        "bytes",
        4096,
    ),
    Param(
        "flush_period",
        0.5,
        "recorder node: ... or when it is this old; bounds what a SIGKILL can lose",
        "s",
        0.01,
    ),
    Param(
        "nice",
        10,
        "recorder node: CPU niceness (0-19): on few cores the control loop comes first, the "
        "recorder catches up from its queue",
        "",
        0,
        19,
    ),
    Param(
        "queue_depth",
        10000,
        "recorder node: history depth of its per-tick subscriptions (1 s at 10 kHz)",
        "",
        1,
    ),
    Param(
        "ros.clock_mode",
        "sim",
        "recorder node: sim = log times from the run's simulated clock, wall = system time",
        choices=CLOCK_MODES,
    ),
    Param(
        "reliable_streams",
        False,
        "recorder node: subscribe the per-tick streams reliable, for the reliable writers of a "
        "lockstep run (ehs up sets it): every sample is repaired, none lost; a reliable "
        "reader does not match best-effort writers (wall mode, ehs replay)",
    ),
]

register_section("recorder", RECORDER_PARAMS, order=50)
