"""The paper's study as data: its laws (C0-C4), trajectories, and Tables 4-5
(``paper_tables.json``)."""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

__all__ = ["PAPER_LAWS", "load_paper_tables"]

PAPER_LAWS = ("pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc")

ALL_LAWS = ("model-bsc", *PAPER_LAWS)

TRAJECTORIES = ("low", "high")

C_NAME = {"model-bsc": "C0", "pid": "C1", "eso-bsmc": "C2", "dual-eso-bsmc": "C3", "ofnbsmc": "C4"}


def load_paper_tables() -> dict[tuple[str, str], dict[str, Any]]:
    """The paper's Tables 4-5 keyed by (trajectory, law)."""
    doc = json.loads(resources.files("ehs_sim.data").joinpath("paper_tables.json").read_text())
    out = {}
    for table in ("table4", "table5"):
        for row in doc[table]["rows"]:
            out[(doc[table]["trajectory"], row["law"])] = row
    return out
