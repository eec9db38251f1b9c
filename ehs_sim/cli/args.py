"""Argument types and the options several verbs share: ``--params``/``--set``, the run's
options, the output options, namespaces, keys, worker counts, and the progress bar.

Invalid values are refused by argparse (exit 2) with the option named.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import LAW_NAMES, TRAJECTORY_KINDS, Config, load_config
from ehs_control.ros.contract import namespace_of


def add_config_args(p: argparse.ArgumentParser) -> None:
    """``--params FILE`` (repeatable) and ``--set section.key=value`` (repeatable)."""
    p.add_argument(
        "--params",
        action="append",
        default=[],
        metavar="FILE",
        help="ROS 2 parameter file (repeatable; later files win)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        dest="overrides",
        help="override one parameter, e.g. --set controller.bsmc.k=200 "
        "(repeatable; applied after the files)",
    )


def add_run_args(p: argparse.ArgumentParser) -> None:
    """The run's options of ``simulate`` and ``up``: law, trajectory, duration and the like."""
    p.add_argument("--law", choices=LAW_NAMES, help="control law (default: controller.law)")
    p.add_argument(
        "--trajectory",
        choices=TRAJECTORY_KINDS,
        help="reference (default: trajectory.kind); low/high = the paper's sines",
    )
    p.add_argument(
        "--duration",
        type=float,
        help="run length [s] (default: run.duration; written as it runs: memory does not grow "
        "with it)",
    )
    p.add_argument("--seed", type=int, help="noise seed (default: plant.noise.seed)")
    p.add_argument("--no-noise", action="store_true", help="turn measurement noise off")


def add_output_args(p: argparse.ArgumentParser) -> None:
    """``--out DIR`` and the output options (``--every``, ``--no-plots``, ``--quiet``)."""
    p.add_argument(
        "--every",
        type=int,
        default=10,
        metavar="N",
        help="write every N-th tick to timeseries.csv (default 10 = 1 kHz; 1 = all)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")


def config_from_args(args: argparse.Namespace, extra: Sequence[str] = ()) -> Config:
    """The configuration of ``--params``/``--set``, ``extra`` overrides after them (refused,
    naming the key, if invalid)."""
    return load_config(args.params, [*args.overrides, *extra])


class Progress:
    """tqdm bar that appears only once a run has lasted more than a second; a context manager
    (closed on leaving, whatever happened)."""

    def __init__(self, desc: str, unit: str, scale: float = 1.0, enabled: bool = True) -> None:
        self.bar = None
        self.desc, self.unit, self.scale, self.enabled = desc, unit, scale, enabled
        self.done = 0  # units done so far, times ``scale`` in the bar's unit

    def __call__(self, done: int, total: int) -> None:
        self.done = done
        if not self.enabled:
            return
        if self.bar is None:
            from tqdm import tqdm

            # no monitor thread: this bar is updated explicitly, and a process with no thread
            # but its own may fork (the plots draw their second figure in a forked child)
            tqdm.monitor_interval = 0
            self.bar = tqdm(
                total=round(total * self.scale, 3),
                desc=self.desc,
                unit=self.unit,
                delay=1.0,
                leave=False,
                dynamic_ncols=True,
            )
        self.bar.update(round(done * self.scale, 3) - self.bar.n)  # respects tqdm's delay

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def namespace_name(text: str) -> str:
    """``--namespace``: a ROS namespace, absolute (``/`` = the root)."""
    try:
        return namespace_of(text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def positive_or_zero(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number of ticks, 0 or more")
    return value


def whole(low: int, high: int | None = None, what: str = "a whole number") -> Any:
    """An argparse type: an integer in [``low``, ``high``] (the message says the range)."""
    span = f"{low} or more" if high is None else f"{low} ... {high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: {what}, {span}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{text!r}: {what}, {span}")
        return value

    return parse


def study_seed(text: str) -> int:
    """A study's seed: one 32-bit word of ``default_rng([seed, run id])``
    (:data:`ehs_sim.studies.montecarlo.SEED_LIMIT`)."""
    return whole(0, 2**32 - 1, "a seed")(text)


#: ``--jobs`` at most this many worker processes per core (each holds a compiled engine)
JOBS_PER_CORE = 4


def jobs(text: str) -> int:
    """``--jobs``: 1 to :data:`JOBS_PER_CORE` workers per core of this machine."""
    return whole(1, JOBS_PER_CORE * (os.cpu_count() or 1), "worker processes")(text)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: a finite number")
    return value


def fraction(text: str) -> float:
    """A quantile: a finite number in [0, 1]."""
    value = _finite(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: a quantile, 0 ... 1")
    return value


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = _finite(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a finite number > 0")
    return value


def add_max_runs_arg(p: argparse.ArgumentParser) -> None:
    """``--max-runs N``: the most runs a study may plan."""
    from ehs_sim.studies.runner import DEFAULT_MAX_RUNS

    p.add_argument(
        "--max-runs", type=whole(1), default=DEFAULT_MAX_RUNS, metavar="N",
        help=f"refuse a study that plans more than N runs (draws or cells x laws; default "
        f"{DEFAULT_MAX_RUNS}); the memory it plans is checked as well",
    )  # fmt: skip


def add_namespace_arg(p: argparse.ArgumentParser, what: str) -> None:
    """``--namespace NS`` with the help text ``what``."""
    p.add_argument("--namespace", type=namespace_name, default="/", metavar="NS", help=what)


def add_key_args(p: argparse.ArgumentParser) -> None:
    """The operator's key for the signed requests (docs/security.md "Arming and reset")."""
    p.add_argument(
        "--key-file",
        default="",
        metavar="FILE",
        help="the stack's key (auth.key_file of its nodes; default ~/.config/ehs/stack.key, "
        "the key of nodes started by hand)",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="unsigned: the plain Trigger / /ehs/estop false (nodes with auth.insecure only)",
    )


def num(x: float | None) -> str:
    """``x`` to 4 significant digits for a summary line (``n/a`` for None)."""
    return "n/a" if x is None else f"{x:.4g}"
