"""The verbs on an MCAP log: ``ehs report``, ``identify``, ``rerun``, ``replay`` and ``info``."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import LAW_NAMES
from ehs_sim.cli.args import Progress, add_config_args, add_output_args, namespace_name, num
from ehs_sim.cli.simulate import verdict_status


def _read_log_or_fail(path: str, quiet: bool):  # noqa: ANN202
    """The log, with its problems printed as warnings; EhsError if nothing is readable."""
    from ehs_sim.log.reader import describe_problems, read_log

    data = read_log(path)
    if not quiet:
        for line in describe_problems(data):
            print(f"warning: {line}", file=sys.stderr)
    return data


def cmd_report(args: argparse.Namespace) -> int:
    """``ehs report``: a log's run outputs, as ``simulate`` writes them."""
    from ehs_sim.log.run_log import result_from_log
    from ehs_sim.output.writers import write_run

    data = _read_log_or_fail(args.log, args.quiet)
    result, info = result_from_log(data, args.params, args.overrides)
    out = Path(args.out)
    metrics = write_run(result, out, every=args.every, plots=not args.no_plots, extra={"log": info})
    if not args.quiet:
        print(
            f"{result.law} on {metrics['trajectory']} from {args.log}: RMSE "
            f"{num(metrics['rmse_deg'])} deg over {info['ticks']} ticks ({info['clock']} clock), "
            f"max |u| {num(metrics['max_abs_u_v'])} V -> {out}/"
        )
    return verdict_status(metrics, args.quiet, damaged=bool(data.problems))


def cmd_identify(args: argparse.Namespace) -> int:
    """``ehs identify``: the plant's parameters fitted to logs."""
    from ehs_sim.identify.output import FILES, write_identification
    from ehs_sim.identify.run import identify
    from ehs_sim.output.writers import prepare_out_dir

    if not 0.0 <= args.holdout < 1.0:
        raise ConfigError(f"--holdout {args.holdout:g}: a share in [0, 1)")
    if args.delay < 0:
        raise ConfigError(f"--delay {args.delay}: a number of bus cycles >= 0")
    if args.bus_cycle is not None and args.bus_cycle < 1:
        raise ConfigError(f"--bus-cycle {args.bus_cycle}: a number of ticks >= 1")
    if not args.fit_seconds > 0.0:
        raise ConfigError(f"--fit-seconds {args.fit_seconds:g}: must be > 0 s")
    if not args.segment > 0.0:
        raise ConfigError(f"--segment {args.segment:g}: must be > 0 s")
    free = [k.strip() for k in args.free.split(",") if k.strip()] if args.free else None
    out = prepare_out_dir(Path(args.out), FILES)
    damaged = False
    for log in args.logs:
        damaged |= bool(_read_log_or_fail(log, args.quiet).problems)
    note = (lambda _: None) if args.quiet else (lambda text: print(f"  {text}", flush=True))
    ident = identify(
        args.logs, args.params, args.overrides, free=free, holdout=args.holdout,
        segment=args.segment, leak_start=args.leak_start, load_start=args.load_start,
        ci_limit=args.ci_limit, fit_seconds=args.fit_seconds, jobs=args.jobs, note=note,
        delay=args.delay, cycle=args.bus_cycle,
    )  # fmt: skip
    rep = write_identification(ident, out)
    if not args.quiet:
        for k, v in rep["identified"].items():
            print(f"{k}: {v['estimate']:.6g} (95 % CI +-{100 * v['ci95_relative']:.2g} %, "
                  f"configured {v['configured']:.6g}; {v['stands_for']})")  # fmt: skip
        fits = ", ".join(f"{f:.2f} %" for f in rep["holdout"]["nrmse_fit_percent"])
        print(f"held-out fit (NRMSE): {fits or 'none'}; {ident.wall_s:.1f} s "
              f"-> {out}/identified.yaml")  # fmt: skip
    return 3 if damaged else 0


def cmd_info(args: argparse.Namespace) -> int:
    """``ehs info``: what a log holds (exit 3 if damaged)."""
    from ehs_sim.log.reader import describe_problems, read_log

    data = read_log(args.log)
    state = "complete" if data.complete else "INCOMPLETE (no footer)"
    if data.damage:
        n = len(data.damage)
        state += f", DAMAGED ({n} unreadable region{'s' if n > 1 else ''})"
    print(f"file: {args.log}  profile: {data.profile or '?'}  {state}")
    spans = [(m[0].log_time, m[-1].log_time) for m in data.messages.values() if m]
    if spans:
        t0, t1 = min(s[0] for s in spans), max(s[1] for s in spans)
        print(f"log time: {t0} .. {t1} ns ({(t1 - t0) / 1e9:.4f} s)")
    width = max((len(t) for t in data.types), default=5)
    for topic, type_name in data.types.items():
        print(f"  {topic:<{width}}  {data.count(topic):>9}  {type_name}")
    for name, values in data.metadata.items():
        if name != "rosbag2":
            print(f"metadata {name}: {values}")
    for line in describe_problems(data):
        print(f"warning: {line}", file=sys.stderr)
    return 3 if data.problems else 0


def cmd_rerun(args: argparse.Namespace) -> int:
    """``ehs rerun``: a law stepped offline over a log's measurements."""
    from ehs_sim.log.rerun import rerun, write_rerun
    from ehs_sim.log.run_log import result_from_log

    data = _read_log_or_fail(args.log, args.quiet)
    run, info = result_from_log(data, args.params, args.overrides)
    recorded = run.metrics()  # the verdict of the recorded run the rerun stands on
    res = rerun(run, args.law)
    judged = {k: recorded[k] for k in ("valid", "verdict_reasons", "stable")}
    summary = write_rerun(
        res, Path(args.out), plots=not args.no_plots, every=args.every,
        extra={"log": info, "recorded_run": judged},
    )  # fmt: skip
    if not args.quiet:
        print(
            f"{summary['rerun_law']} on the measurements of {args.log} (recorded: "
            f"{summary['recorded_law']}): {summary['compared_ticks']} ticks, command difference "
            f"RMS {num(summary['rms_difference_v'])} V, "
            f"max {num(summary['max_abs_difference_v'])} V"
            f"{' (identical)' if summary['identical'] else ''} -> {args.out}/"
        )
    return verdict_status(recorded, args.quiet, damaged=bool(data.problems))


def cmd_replay(args: argparse.Namespace) -> int:
    """``ehs replay``: a log's messages republished with their recorded timing."""
    from ehs_sim.log.replay import replay
    from ehs_sim.stack.ament import ament_env

    os.environ.update(ament_env())
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    stop = {"now": False}

    def _stop(signum: int, frame: object) -> None:
        del signum, frame
        stop["now"] = True

    import signal

    previous = signal.signal(signal.SIGINT, _stop)
    with Progress("replaying", "log-s", 1.0, not args.quiet) as bar:
        try:
            stats = replay(
                args.log,
                rate=args.rate,
                topics=args.topics or None,
                loop=args.loop,
                delay=args.delay,
                progress=lambda done, total: bar(done, max(total, done)),
                should_stop=lambda: stop["now"],
                namespace=args.namespace,
            )
        finally:
            signal.signal(signal.SIGINT, previous)
    for line in stats.problems:
        print(f"warning: {line}", file=sys.stderr)
    if not args.quiet:
        total = sum(stats.published.values())
        print(
            f"replayed {total} messages ({stats.passes} pass(es), {stats.log_span_s:.3f} log-s in "
            f"{stats.wall_s:.3f} s, max lag {stats.max_lag_s * 1e3:.1f} ms): {stats.published}"
        )
    return 3 if stats.damaged else 0  # as report, rerun and info: what was read went out


def add_report(sub: Any) -> None:
    """The subparser of ``ehs report``."""
    p = sub.add_parser(
        "report",
        help="metrics.json, timeseries.csv and plots from an MCAP log",
        description="Compute from a log alone (ehs simulate's or ehs up's run.mcap, or a "
        "recording of hardware) the same outputs as 'simulate'. The settings come from the log "
        "(/ehs/sim/config, /ehs/controller/config, /ehs/reference/spec); --params/--set "
        "override them. A damaged log is reported on and what can be read is used (exit 3).",
    )
    p.add_argument("log", metavar="FILE.mcap")
    add_output_args(p)
    add_config_args(p)
    p.set_defaults(func=cmd_report)


def add_identify(sub: Any) -> None:
    """The subparser of ``ehs identify``."""
    p = sub.add_parser(
        "identify",
        help="grey-box identification of the plant from recorded runs",
        description="Fit the plant model's parameters to the measured angle and the applied "
        "voltage of one or more logs (ehs simulate's or ehs up's run.mcap; the truth is never "
        "read) by output-error simulation, and write identification.json (estimates, 95 % "
        "intervals, what is held and why, the held-out NRMSE fit), identified.yaml "
        "(controller.nominal.*: ehs simulate --params, ros2 run --params-file), fit.png and "
        "residuals.png. A log that does not excite a parameter asked for is refused (exit 2, "
        "naming it); a damaged log is used as far as it reads (exit 3). The configured values "
        "(--params/--set controller.nominal.*) are the start and what is held.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG.mcap")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--free",
        metavar="A,B",
        help="parameters to fit (default: leakage, viscous and Coulomb friction, link mass and "
        "bulk modulus, each held if the log does not identify it; load_torque too with "
        "--load-start)",
    )
    p.add_argument(
        "--holdout",
        type=float,
        default=0.25,
        help="share of each log's end held out for the comparison (default 0.25)",
    )
    p.add_argument(
        "--segment",
        type=float,
        default=0.25,
        metavar="S",
        help="multiple-shooting segment length [s] (default 0.25)",
    )
    p.add_argument(
        "--leak-start",
        type=float,
        default=0.0,
        metavar="S",
        help="time the leakage is on from in the logs [s] (default 0: always)",
    )
    p.add_argument(
        "--load-start",
        type=float,
        default=math.inf,
        metavar="S",
        help="time a load torque is on from in the logs [s] (default: never)",
    )
    p.add_argument(
        "--ci-limit",
        type=float,
        default=0.05,
        help="a parameter is identified when its 95 %% half-interval is below this "
        "share of it (default 0.05)",
    )
    p.add_argument(
        "--fit-seconds",
        type=float,
        default=4.0,
        metavar="S",
        help="fit on at most this much of the training data, segments taken evenly (default 4)",
    )
    p.add_argument("--bus-cycle", type=int, default=None, metavar="TICKS",
                   help="the drive samples and applies once per this many ticks (default: "
                   "found from the log's held samples)")  # fmt: skip
    p.add_argument("--delay", type=int, default=0, metavar="CYCLES",
                   help="the voltage acts this many bus cycles after the tick it was written "
                   "at (default 0, as the simulated CiA 402 drive)")  # fmt: skip
    p.add_argument("--jobs", type=int, default=2, help="threads for the Jacobian (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress or summary")
    add_config_args(p)
    p.set_defaults(func=cmd_identify)


def add_rerun(sub: Any) -> None:
    """The subparser of ``ehs rerun``."""
    p = sub.add_parser(
        "rerun",
        help="feed a log's measurements to a law offline; compare the commands",
        description="Step --law (default: the recorded one) over the recorded angles and "
        "references and write rerun.csv, summary.json and rerun.png: what it would have "
        "commanded next to what was commanded (open loop: its commands act on nothing).",
    )
    p.add_argument("log", metavar="FILE.mcap")
    p.add_argument("--law", choices=LAW_NAMES, help="law to run (default: the recorded one)")
    add_output_args(p)
    add_config_args(p)
    p.set_defaults(func=cmd_rerun)


def add_replay(sub: Any) -> None:
    """The subparser of ``ehs replay``."""
    p = sub.add_parser(
        "replay",
        help="republish a log's messages with their recorded timing",
        description="Publish every message of FILE.mcap (raw bytes, recorded QoS) at its "
        "recorded time, scaled by --rate; /clock is replayed with the rest. Ctrl-C stops. "
        "DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set).",
    )
    p.add_argument("log", metavar="FILE.mcap")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (+ /clock)")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    p.add_argument(
        "--delay",
        type=float,
        default=0.5,
        metavar="S",
        help="wait this long after creating the publishers, for discovery (default 0.5)",
    )
    p.add_argument(
        "--namespace",
        type=namespace_name,
        default=None,
        metavar="NS",
        help="publish the stack's topics in this namespace (default: the one they were "
        "recorded in; / = the root)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=cmd_replay)


def add_info(sub: Any) -> None:
    """The subparser of ``ehs info``."""
    p = sub.add_parser(
        "info",
        help="topics, counts, times and health of an MCAP log",
        description="Like 'ros2 bag info': what FILE.mcap holds; exit 3 if it is damaged.",
    )
    p.add_argument("log", metavar="FILE.mcap")
    p.set_defaults(func=cmd_info)
