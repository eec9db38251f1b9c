"""``ehs simulate`` (one offline run, open loop from a voltage profile too) and ``ehs config``
(the effective parameters as a ROS 2 parameter file).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_sim.cli.args import (
    Progress,
    add_config_args,
    add_output_args,
    add_run_args,
    config_from_args,
    num,
)
from ehs_sim.cli.limits import check_run_size


def _voltage_bound(plant: Mapping[str, Any]) -> float:
    """|u| [V] at which the pump would sweep the actuator across its whole angle range
    (2 ``limits.angle``) within one period: u = 2 phi_max A / (Dp kp h). No experiment needs
    more (the plant's Newton solve divides by zero at 1e30 V)."""
    flow_per_volt = plant["pump_displacement"] * plant["pump_gain"]  # [m^3/s/V]
    return 2 * plant["limits.angle"] * plant["area"] / (flow_per_volt * plant["period"])


def _read_profile(path: str, plant: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """A two-column t [s], u [V] CSV; a first row that is not numbers is a header, blank lines
    and ``#`` comments are skipped. EhsError names the file and the row; |u| is bounded by
    :func:`_voltage_bound` of ``plant``."""
    try:
        raw = Path(path).read_bytes()
        text = None if b"\0" in raw else raw.decode("utf-8")
    except OSError as err:
        raise EhsError(f"cannot read voltage profile {path}: {err.strerror or err}") from err
    except UnicodeDecodeError:
        text = None
    if text is None:
        raise EhsError(f"{path}: not a text CSV (binary content); expected two columns t,u")
    bound = _voltage_bound(plant)
    rows: list[tuple[float, float]] = []
    first = True
    for line_no, line in enumerate(text.splitlines(), 1):
        fields = [f.strip() for f in line.split("#", 1)[0].split(",")]
        if fields == [""]:
            continue
        where = f"{path}: row {len(rows) + 1} of the data (line {line_no})"
        if len(fields) != 2:
            raise EhsError(f"{where} has {len(fields)} fields; expected two columns t,u")
        values = [_number(f) for f in fields]
        header, first = first and values == [None, None], False
        if header:
            continue
        if None in values or not all(math.isfinite(v) for v in values):
            raise EhsError(f"{where} is not two finite numbers: {line.strip()!r:.60}")
        t, u = values
        if abs(u) > bound:
            raise EhsError(
                f"{where}: |u| = {abs(u):g} V is beyond {bound:.3g} V, at which the pump would "
                "sweep the whole angle range (2 plant.limits.angle) in one plant.period"
            )
        rows.append((t, u))
    if not rows:
        raise EhsError(f"{path}: no data rows; expected two columns t,u (seconds, volts)")
    data = np.array(rows)
    return data[:, 0], data[:, 1]


def _number(text: str) -> float | None:
    """``text`` as a float, None if it is not a number."""
    try:
        return float(text)
    except ValueError:
        return None


def _simulate(cfg: Config, profile: Any, out: Path, quiet: bool, sink: Any = None):  # noqa: ANN202
    """The engine's run with a progress bar (``sink``: the writers, fed chunk by chunk, the
    engine keeping no record); Ctrl-C and a numerical failure become one line."""
    from ehs_sim.core.engine import simulate

    duration = cfg["run"]["duration"]
    scale = duration / max(round(duration / cfg["plant"]["period"]), 1)
    with Progress("simulating", "sim-s", scale, not quiet) as bar:
        try:
            if sink is None:
                return simulate(cfg, voltage_profile=profile, progress=bar)
            return simulate(cfg, voltage_profile=profile, progress=bar, sink=sink, keep=False)
        except KeyboardInterrupt as err:
            if err.args:  # a writer fed along the run already said what it was writing
                raise
            reached = bar.done * bar.scale
            raise KeyboardInterrupt(
                f"during the simulation, after t = {reached:.4f} s of {duration:g} s: "
                f"nothing written to {out}"
            ) from None
        except ArithmeticError as err:
            raise EhsError(
                f"the simulation failed ({type(err).__name__}: {err}): the model cannot follow "
                "these settings (extreme gains, noise or voltages?)"
            ) from err


def cmd_simulate(args: argparse.Namespace) -> int:
    """``ehs simulate``: one offline run and its outputs."""
    from ehs_sim.output.writers import (
        RUN_FILES,
        BackgroundSink,
        RunOutputs,
        finish_run,
        prepare_out_dir,
    )

    cfg = config_from_args(args, run_overrides(args))
    check_run_size(cfg)
    profile = _read_profile(args.voltage_profile, cfg["plant"]) if args.voltage_profile else None
    out = prepare_out_dir(Path(args.out), RUN_FILES)
    n_ticks = int(round(cfg["run"]["duration"] / cfg["plant"]["period"])) + 1
    mcap = None if args.no_mcap else _mcap_writer(cfg)
    outs = RunOutputs(out, n_ticks, every=args.every, plots=not args.no_plots, mcap=mcap)
    runs = []

    def run():  # noqa: ANN202
        writers = BackgroundSink(outs.add)  # the writers work while the loop computes
        try:
            runs.append(_simulate(cfg, profile, out, args.quiet, sink=writers))
            writers.close()
        except BaseException:
            writers.stop()  # before the partial files are removed
            raise
        return runs[-1]

    metrics = finish_run(outs, None, run)
    result = runs[-1]
    if not args.quiet:
        sc = metrics["scenarios"]
        e1 = " / ".join(num(sc[s]["max_abs_e1_deg"]) for s in sc)
        print(
            f"{result.law} on {metrics['trajectory']}: RMSE {num(metrics['rmse_deg'])} deg, "
            f"max |e1| S1/S2/S3 {e1} deg, max |u| {num(metrics['max_abs_u_v'])} V "
            f"({result.wall_time_s:.2f} s wall) -> {out}/"
        )
    return verdict_status(metrics, args.quiet)


def verdict_status(metrics: Mapping[str, Any], quiet: bool, damaged: bool = False) -> int:
    """Print the run's verdict (:mod:`ehs_sim.core.verdict`: stdout when valid unless
    ``quiet``, stderr when invalid); the exit status: 3 when ``damaged`` (a damaged log),
    else :data:`~ehs_sim.core.verdict.EXIT_INVALID_RUN` for an invalid run, else 0."""
    from ehs_sim.core.verdict import EXIT_INVALID_RUN, summary_line

    valid = bool(metrics.get("valid"))
    if not valid:
        print(f"warning: {summary_line(metrics)}", file=sys.stderr)
    elif not quiet:
        print(summary_line(metrics))
    if damaged:
        return 3
    return 0 if valid else EXIT_INVALID_RUN


def _mcap_writer(cfg: Config):  # noqa: ANN202
    """A factory of ``run.mcap``'s writer (the run as the ROS nodes would have exchanged it,
    written along the run under a temporary name, renamed when complete), or None with a
    warning when the ROS 2 messages are not installed."""
    import importlib.util

    if importlib.util.find_spec("rclpy") is None:
        print(
            "warning: no run.mcap: the ROS 2 messages are not installed (the 'ros' extra)",
            file=sys.stderr,
        )
        return None
    from ehs_sim.log.run_log import RunLogWriter

    def open_log(path: Path, part: Any) -> RunLogWriter:
        return RunLogWriter(path, cfg, part.law, atomic=True)

    return open_log


def run_overrides(args: argparse.Namespace) -> list[str]:
    """``--law/--trajectory/--duration/--seed/--no-noise`` as ``section.key=value`` overrides."""
    extra = []
    if args.law:
        extra.append(f"controller.law={args.law}")
    if args.trajectory:
        extra.append(f"trajectory.kind={args.trajectory}")
    if args.duration is not None:
        extra.append(f"run.duration={args.duration}")
    if args.seed is not None:
        extra.append(f"plant.noise.seed={args.seed}")
    if args.no_noise:
        extra.append("plant.noise.enabled=false")
    return extra


def cmd_config(args: argparse.Namespace) -> int:
    """``ehs config``: the effective parameters as a ROS 2 parameter file on stdout."""
    from ehs_control.core.laws import resolve_discretisation

    cfg = config_from_args(args)
    sys.stdout.write(cfg.to_ros_yaml())
    ctl = cfg["controller"]
    if ctl["discretisation"] == "auto":
        sys.stdout.write(
            f"# controller.discretisation: auto resolves to {resolve_discretisation(ctl)} at "
            f"controller.period {ctl['period']:g} s (docs/rates.md)\n"
        )
    return 0


def add_simulate(sub: Any) -> None:
    """The subparser of ``ehs simulate``."""
    p = sub.add_parser(
        "simulate",
        help="one closed-loop (or open-loop) run",
        description="Run one simulation and write metrics.json, timeseries.csv, "
        "params.yaml and PNG plots into --out.",
    )
    add_run_args(p)
    p.add_argument(
        "--voltage-profile",
        metavar="CSV",
        help="drive the plant open loop from a t,u table (zero-order hold)",
    )
    p.add_argument("--no-mcap", action="store_true", help="do not write run.mcap")
    add_output_args(p)
    add_config_args(p)
    p.set_defaults(func=cmd_simulate)


def add_config(sub: Any) -> None:
    """The subparser of ``ehs config``."""
    p = sub.add_parser(
        "config",
        help="print the effective parameters as a ROS 2 parameter file",
        description="Validate --params/--set and print the merged parameters.",
    )
    add_config_args(p)
    p.set_defaults(func=cmd_config)
