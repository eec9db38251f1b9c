"""The declaration types of the parameter schema: one :class:`Param` per tunable number.

Each section is declared beside the code that reads it (docs/parameters.md, "Where a section is
declared") as a list of :class:`Param`; the helpers here build the entries several sections
share (a node's ``ros.*`` settings).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["CLOCK_MODES", "Param", "ros_params", "wait_for_recorders"]

#: A node's clock: lockstep on simulated time, or real time.
CLOCK_MODES = ("sim", "wall")


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    ``low``/``high`` are inclusive bounds unless ``low_open``/``high_open``; ``choices`` restricts
    strings. The type is that of ``default`` (float, int, bool, str, or a list of floats). Numbers
    must be finite; ``allow_inf`` admits ``+inf`` where it means "off" or "never" (a limit, a
    switch time), and needs ``high = None``. A node declares every parameter read-only: only
    the start value counts (:mod:`ehs_control.ros.node_params`).
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    allow_inf: bool = False

    def __post_init__(self) -> None:
        if self.allow_inf and self.high is not None:
            raise ValueError(f"{self.name}: allow_inf needs an unbounded range (high = None)")

    @property
    def kind(self) -> str:
        """The parameter's type name: ``float``, ``int``, ``bool``, ``str`` or ``float_list``."""
        if isinstance(self.default, bool):
            return "bool"
        if isinstance(self.default, int):
            return "int"
        if isinstance(self.default, float):
            return "float"
        if isinstance(self.default, str):
            return "str"
        return "float_list"

    def range_text(self) -> str:
        """Human-readable allowed range, used in error messages and the parameter reference."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "str":
            return "any text"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if self.low_open or self.low is None else "["
        right = ")" if self.high_open or self.high is None else "]"
        return f"{left}{lo}, {hi}{right}"


def ros_params(role: str) -> list[Param]:
    """Settings of the ROS node of a section (ignored by the offline engine)."""
    return [
        Param(
            "ros.clock_mode",
            "sim",
            f"{role}: sim = lockstep on simulated time, wall = real time",
            choices=CLOCK_MODES,
        ),
        Param("ros.record", "", f"{role}: write the node's full-rate record here (.npz)"),
    ]


def wait_for_recorders(role: str) -> Param:
    """A lockstep node's ``ros.wait_for_recorders``: hold tick 0 for the recorders."""
    return Param(
        "ros.wait_for_recorders",
        0,
        f"{role} (sim): hold tick 0 until this many recorders listen to its per-tick topics",
        "",
        0,
    )
