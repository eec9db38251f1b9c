"""The ``ehs`` parser as a registry: each verb group's module adds its verbs' subparsers (with
their handlers as ``func``), and :data:`VERBS` lists them in the order ``ehs --help`` shows.
"""

from __future__ import annotations

import argparse

from ehs_sim.cli.faults import add_faults
from ehs_sim.cli.logs import add_identify, add_info, add_replay, add_report, add_rerun
from ehs_sim.cli.simulate import add_config, add_simulate
from ehs_sim.cli.stack import (
    add_drive_sim,
    add_estop,
    add_send_trajectory,
    add_triggers,
    add_up,
    add_view,
)
from ehs_sim.cli.studies import add_montecarlo_and_sweep, add_reproduce, add_study, add_tune

#: The verbs' subparser builders, in the order ``ehs --help`` lists them.
VERBS = (
    add_simulate,
    add_up,
    add_report,
    add_identify,
    add_rerun,
    add_replay,
    add_triggers,
    add_estop,
    add_send_trajectory,
    add_view,
    add_faults,
    add_info,
    add_reproduce,
    add_study,
    add_montecarlo_and_sweep,
    add_tune,
    add_drive_sim,
    add_config,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``ehs`` parser: each verb's subparser (:data:`VERBS`), in the order of ``ehs --help``."""
    parser = argparse.ArgumentParser(
        prog="ehs", description="EHPS control stack: offline engine, paper reproduction, tools."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in VERBS:
        add(sub)
    return parser
