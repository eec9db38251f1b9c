"""The ``ehs`` command: simulation, the ROS stack, logs, operator actions, fault injection.

PyPI's ROS 2 has no ``ros2`` CLI, so the project ships its own entry points. Every command that
builds a configuration (simulate, up, reproduce, report, rerun, config) takes ``--params FILE``
(ROS 2 parameter files, repeatable) and ``--set section.key=value`` (repeatable) and rejects
invalid values before running, naming the key.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.core.params import LAW_NAMES, TRAJECTORY_KINDS, Config, load_config
from ehs_control.ros.contract import TOPIC_ESTOP, namespace_of, namespaced

__all__ = ["main"]


def _add_config_args(p: argparse.ArgumentParser) -> None:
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


def _add_run_args(p: argparse.ArgumentParser) -> None:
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


def _add_output_args(p: argparse.ArgumentParser) -> None:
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


def _config(args: argparse.Namespace, extra: Sequence[str] = ()) -> Config:
    return load_config(args.params, [*args.overrides, *extra])


class _Progress:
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

    def __enter__(self) -> _Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), else free physical pages."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def _check_run_size(cfg: Config) -> None:
    """ConfigError unless what ``ehs simulate`` holds for the run fits in the memory available.

    The engine streams the run to the writers chunk by chunk (``simulate(keep=False)``), so
    what grows with the run is only the missed-period schedule (``run.miss_rate`` > 0: one byte
    per tick); the noise generator holds one chunk's samples (``plant.noise.sample_time``).
    """
    from ehs_sim.core.engine import CHUNK_TICKS

    plant = cfg["plant"]
    duration, period = float(cfg["run"]["duration"]), float(plant["period"])
    per_tick = 1 if cfg["run"]["miss_rate"] > 0 else 0
    ticks = duration / period + 1.0
    noisy = plant["noise.enabled"] and plant["noise.power"] > 0
    samples = CHUNK_TICKS * period / float(plant["noise.sample_time"]) + 1.0 if noisy else 0.0
    available = _available_memory()
    if available is None or ticks * per_tick + 8 * samples <= available / 2:
        return
    if 8 * samples > available / 2:
        raise ConfigError(
            f"plant.noise.sample_time = {plant['noise.sample_time']:g} s at plant.period = "
            f"{period:g} s draws {samples:.3g} noise samples per chunk of {CHUNK_TICKS} ticks: "
            f"more than the {available / 2**30:.1f} GiB available here hold"
        )
    fit = available / 2 // per_tick
    raise ConfigError(
        f"run.duration = {duration:g} s at plant.period = {period:g} s is {ticks:.3g} ticks: "
        f"with run.miss_rate > 0 a run keeps {per_tick} byte per tick in memory (the "
        f"missed-period schedule), so at most {fit:.3g} ticks ({fit * period:.4g} s at this "
        f"period) fit in half the {available / 2**30:.1f} GiB available here"
    )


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
    with _Progress("simulating", "sim-s", scale, not quiet) as bar:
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
    from ehs_sim.output.writers import (
        RUN_FILES,
        BackgroundSink,
        RunOutputs,
        finish_run,
        prepare_out_dir,
    )

    cfg = _config(args, _run_overrides(args))
    _check_run_size(cfg)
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
        e1 = " / ".join(_f(sc[s]["max_abs_e1_deg"]) for s in sc)
        print(
            f"{result.law} on {metrics['trajectory']}: RMSE {_f(metrics['rmse_deg'])} deg, "
            f"max |e1| S1/S2/S3 {e1} deg, max |u| {_f(metrics['max_abs_u_v'])} V "
            f"({result.wall_time_s:.2f} s wall) -> {out}/"
        )
    return _verdict_status(metrics, args.quiet)


def _verdict_status(metrics: Mapping[str, Any], quiet: bool, damaged: bool = False) -> int:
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


def _read_log_or_fail(path: str, quiet: bool):  # noqa: ANN202
    """The log, with its problems printed as warnings; EhsError if nothing is readable."""
    from ehs_sim.log.reader import describe_problems, read_log

    data = read_log(path)
    if not quiet:
        for line in describe_problems(data):
            print(f"warning: {line}", file=sys.stderr)
    return data


def cmd_report(args: argparse.Namespace) -> int:
    from ehs_sim.log.run_log import result_from_log
    from ehs_sim.output.writers import write_run

    data = _read_log_or_fail(args.log, args.quiet)
    result, info = result_from_log(data, args.params, args.overrides)
    out = Path(args.out)
    metrics = write_run(result, out, every=args.every, plots=not args.no_plots, extra={"log": info})
    if not args.quiet:
        print(
            f"{result.law} on {metrics['trajectory']} from {args.log}: RMSE "
            f"{_f(metrics['rmse_deg'])} deg over {info['ticks']} ticks ({info['clock']} clock), "
            f"max |u| {_f(metrics['max_abs_u_v'])} V -> {out}/"
        )
    return _verdict_status(metrics, args.quiet, damaged=bool(data.problems))


def cmd_identify(args: argparse.Namespace) -> int:
    from ehs_sim.identify.output import FILES, write_identification
    from ehs_sim.identify.run import identify
    from ehs_sim.output.writers import prepare_out_dir

    if not 0.0 <= args.holdout < 1.0:
        raise ConfigError(f"--holdout {args.holdout:g}: a share in [0, 1)")
    if args.delay < 0:
        raise ConfigError(f"--delay {args.delay}: a number of ticks >= 0")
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
        delay=args.delay, drop_repeats=args.drop_repeats,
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
            f"RMS {_f(summary['rms_difference_v'])} V, max {_f(summary['max_abs_difference_v'])} V"
            f"{' (identical)' if summary['identical'] else ''} -> {args.out}/"
        )
    return _verdict_status(recorded, args.quiet, damaged=bool(data.problems))


def cmd_replay(args: argparse.Namespace) -> int:
    import os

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
    with _Progress("replaying", "log-s", 1.0, not args.quiet) as bar:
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


def cmd_trigger(args: argparse.Namespace) -> int:
    import time

    from ehs_sim.stack.operator import Operator

    service = f"{args.node.strip('/')}/{args.command}"
    deadline = time.monotonic() + args.timeout
    op = Operator(args.namespace, args.key_file, args.insecure)
    try:
        while True:
            left = max(deadline - time.monotonic(), 0.1)
            ok, message = op.trigger(service, timeout=left)
            if ok or not args.retry or time.monotonic() >= deadline:
                break
            time.sleep(0.1)  # refused (say "not running yet"): ask again until the timeout
    finally:
        op.close()
    print(f"{args.command} {args.node}: {'ok' if ok else 'REFUSED'}: {message}")
    return 0 if ok else 1


def cmd_estop(args: argparse.Namespace) -> int:
    from ehs_sim.stack.operator import publish_estop

    n, _ = publish_estop(
        not args.release, args.timeout, args.namespace, args.key_file, args.insecure
    )
    what = "released" if args.release else "ENGAGED"
    topic = namespaced(TOPIC_ESTOP, args.namespace)
    print(f"e-stop {what} on {topic} ({n} subscriber(s) acknowledged)")
    return 0 if n else 1


def cmd_send_trajectory(args: argparse.Namespace) -> int:
    import time

    from ehs_control.core.trajectories import Waypoints
    from ehs_sim.stack.operator import Operator

    traj = Waypoints.from_csv(args.file)  # checked here first: the message is well formed
    if args.at is not None:
        start_ns = round(args.at * 1e9)
    elif args.start_in is not None:
        start_ns = time.time_ns() + round(args.start_in * 1e9)
    else:
        start_ns = 0
    points = {
        "times": traj.times.tolist(),
        "positions": traj.positions.tolist(),
        "velocities": traj.velocities.tolist(),
        "accelerations": traj.accelerations.tolist(),
    }
    node = args.node.strip("/")
    op = Operator(args.namespace)
    try:
        # the controller refuses a trajectory over its cap (logged there, unseen here): ask first
        try:
            cap = op.parameters(node).get(["ros.max_trajectory_points"], timeout=args.timeout)
        except TimeoutError as err:
            raise EhsError(f"{err} within {args.timeout:g} s: is the controller running?") from None
        limit = int(cap["ros.max_trajectory_points"])
        if traj.times.size > limit:
            raise ConfigError(
                f"{args.file}: {traj.times.size} points, more than {node}'s "
                f"ros.max_trajectory_points = {limit}: it would refuse the trajectory"
            )
        n = op.send_trajectory(points, start_ns, node=node, timeout=args.timeout)
    finally:
        op.close()
    topic = f"{args.namespace.rstrip('/')}/{node}/joint_trajectory"
    print(f"sent {traj.times.size} points to {topic} ({n} subscriber(s) acknowledged)")
    return 0 if n else 1


def cmd_view(args: argparse.Namespace) -> int:
    import signal

    from ehs_sim.stack.ament import ament_env
    from ehs_sim.stack.view import serve

    os.environ.update(ament_env())
    stop = {"now": False}

    def _stop(signum: int, frame: object) -> None:
        del signum, frame
        stop["now"] = True

    previous = signal.signal(signal.SIGINT, _stop)

    def ready(port: int) -> None:
        if not args.quiet:
            print(
                f"serving the stack in {args.namespace} to Foxglove on ws://{args.host}:{port} "
                "(Open connection > Foxglove WebSocket; layout: config/foxglove_layout.json); "
                "Ctrl-C stops",
                flush=True,
            )

    try:
        sent = serve(
            args.namespace, args.host, args.port, args.rate, lambda: stop["now"], args.duration,
            ready,
        )  # fmt: skip
    finally:
        signal.signal(signal.SIGINT, previous)
    if not args.quiet:
        print(f"sent {sum(sent.values())} messages: {sent}")
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    from ehs_sim.faults.cases import CASES
    from ehs_sim.faults.runner import run_suite, suite_verdict, table

    cases = [c for c in CASES if args.mode == "all" or c.mode in (args.mode, "-")]
    if args.only:
        cases = [c for c in cases if any(word in c.name for word in args.only)]
    if not cases:
        print("ehs: error: no fault case matches", file=sys.stderr)
        return 2
    with _Progress("fault cases", "case", 1.0, not args.quiet) as bar:
        rows = run_suite(Path(args.out), cases, progress=bar)
    text = table(rows)
    (Path(args.out) / "faults.md").write_text(text + "\n")
    print(text)
    return 0 if suite_verdict(rows)[0] else 1


def _f(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ehs_sim.studies.reproduce import reproduce

    cfg = _config(args)
    _check_run_size(cfg)
    modes = ("noise-off", "noise-on") if args.noise == "both" else (f"noise-{args.noise}",)
    with _Progress("reproducing", "run", 1.0, not args.quiet) as bar:
        summary = reproduce(
            cfg,
            Path(args.out),
            jobs=args.jobs,
            noise_modes=modes,
            figures=not args.no_plots,
            progress=bar,
        )
    failed = [c for c in summary["checks"] if not c["passed"]]
    if not args.quiet:
        for c in summary["checks"]:
            print(
                f"{'PASS' if c['passed'] else 'FAIL'}  [{c['noise']}] {c['check']}: {c['detail']}"
            )
        print(f"report: {Path(args.out) / 'report.md'} ({summary['elapsed_s']:.1f} s)")
    for run, reasons in summary["invalid_runs"].items():
        print(f"warning: run {run} is INVALID: {'; '.join(reasons)}", file=sys.stderr)
    if summary["did_not_run"]:  # a diverged run is a result; a run that did not run is not
        from ehs_sim.core.verdict import EXIT_INVALID_RUN

        return EXIT_INVALID_RUN
    return 4 if failed and args.strict else 0


def cmd_study(args: argparse.Namespace) -> int:
    from ehs_sim.studies.grids import grid, run_study

    cfg = _study_config(args)
    laws = args.law or list(LAW_NAMES)
    total = len(grid(args.study, cfg)) * len(laws) * 2
    with _Progress(f"study {args.study}", "run", 1.0, not args.quiet) as bar:
        rows = run_study(
            args.study, cfg, Path(args.out), laws=laws, jobs=args.jobs,
            plots=not args.no_plots, progress=bar,
        )  # fmt: skip
    if not args.quiet:
        for r in rows:
            verdict = "stable" if r["stable"] else "UNSTABLE"
            valid = "valid" if r["valid"] else f"INVALID ({r['verdict_reasons']})"
            print(
                f"{r['cell']:>14} {r['trajectory']:>4} {r['law']:>14}: RMSE "
                f"{_f(r['rmse_deg'])} deg, max |u| {_f(r['max_abs_u_v'])} V, {verdict}, {valid}"
            )
        print(f"{len(rows)} of {total} runs -> {args.out}/study.json, study.csv, study.png")
    return _study_status(rows)


def _study_status(rows: Sequence[Mapping[str, Any]]) -> int:
    """A study's exit status: a run that diverged is a result (0); a run that did not run
    (invalid for another reason, :func:`ehs_sim.core.verdict.ran`) makes it
    :data:`~ehs_sim.core.verdict.EXIT_INVALID_RUN`, each such run named on stderr."""
    from ehs_sim.core.verdict import EXIT_INVALID_RUN, ran

    bad = [r for r in rows if not ran(r)]
    for r in bad:
        print(
            f"warning: run {r.get('run_id', r.get('cell', '?'))} {r['law']} did not run: "
            f"{r.get('verdict_reasons') or 'no verdict'}",
            file=sys.stderr,
        )
    return EXIT_INVALID_RUN if bad else 0


def _batch_report(kind: str, args: argparse.Namespace, summary: dict) -> None:
    if args.quiet:
        return
    for law, s in summary["laws"].items():
        q = s["rmse_deg"]
        spread = f"RMSE p5/p50/p95 {_f(q.get('p5'))} / {_f(q.get('p50'))} / {_f(q.get('p95'))} deg"
        print(f"{law:>14}: {s['stable']} of {s['runs']} stable, {s['valid']} valid; {spread}")
    order = summary.get("paper_order")
    if order and order["draws"]:
        print(f"C4 < C3 < C2 < C1 held in {order['held']} of {order['draws']} draws")
    print(f"{kind} -> {args.out}/runs.parquet, summary.json, plots")


def _batch_status(summary: Mapping[str, Any]) -> int:
    """A Monte Carlo's or sweep's exit status, as :func:`_study_status`: runs that did not run
    (``did_not_run`` per law in ``summary.json``) make it ``EXIT_INVALID_RUN``."""
    from ehs_sim.core.verdict import EXIT_INVALID_RUN

    bad = {law: s["did_not_run"] for law, s in summary["laws"].items() if s.get("did_not_run")}
    if bad:
        print(f"warning: runs that did not run, per law: {bad}", file=sys.stderr)
    return EXIT_INVALID_RUN if bad else 0


def _study_config(args: argparse.Namespace, base: Config | None = None) -> Config:
    """The parameters of a study (``base``: the study's own defaults, then ``--params``,
    ``--set``, ``--duration`` over run.duration), its size checked."""
    extra = [] if args.duration is None else [f"run.duration={args.duration}"]
    cfg = load_config(args.params, [*args.overrides, *extra], base=base)
    _check_run_size(cfg)
    return cfg


def _study_laws(args: argparse.Namespace) -> list[str]:
    return args.law or ["pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc"]


def cmd_montecarlo(args: argparse.Namespace) -> int:
    from ehs_sim.studies.montecarlo import (
        check_draws,
        default_draws_path,
        load_draws,
        load_settings,
        run_montecarlo,
    )

    only = _run_ids(args.only) if args.only else None
    path = Path(args.draws) if args.draws else default_draws_path()
    cfg = _study_config(args, load_settings(path))
    draws = load_draws(path)
    try:
        check_draws(cfg, draws)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    laws = _study_laws(args)
    n = len(only) if only is not None else args.runs
    _check_plan("ehs montecarlo", n, len(laws), cfg, args.max_runs)
    with _Progress("montecarlo", "run", 1.0, not args.quiet) as bar:
        _, summary = run_montecarlo(
            cfg, Path(args.out), draws=draws, runs=args.runs, seed=args.seed, laws=laws,
            jobs=args.jobs, scheduler=args.scheduler, only=only, plots=not args.no_plots,
            progress=bar, traces=args.traces,
        )  # fmt: skip
    _batch_report(f"{n} runs x {len(laws)} laws", args, summary)
    return _batch_status(summary)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ehs_sim.studies.montecarlo import (
        default_draws_path,
        load_settings,
        parse_sweep,
        run_sweep,
    )

    laws = _study_laws(args)
    grids = [parse_sweep(p, _plan_limit(args.max_runs)[0]) for p in args.param]
    keys = [k for k, _ in grids]
    if not 1 <= len(grids) <= 2 or len(set(keys)) < len(keys):
        raise ConfigError(f"--param: one or two grids of different keys, got {', '.join(keys)}")
    cfg = _study_config(args, load_settings(default_draws_path()))  # the studies' defaults
    _check_plan("ehs sweep", math.prod(len(v) for _, v in grids), len(laws), cfg, args.max_runs)
    with _Progress("sweep", "cell", 1.0, not args.quiet) as bar:
        _, summary = run_sweep(
            cfg, Path(args.out), grids=grids, laws=laws, jobs=args.jobs,
            scheduler=args.scheduler, plots=not args.no_plots, progress=bar,
            traces=args.traces,
        )  # fmt: skip
    _batch_report(f"sweep of {' x '.join(k for k, _ in grids)}", args, summary)
    return _batch_status(summary)


def cmd_tune(args: argparse.Namespace) -> int:
    from ehs_sim.studies.montecarlo import default_draws_path, load_settings
    from ehs_sim.studies.tune import planned_runs, tune

    period = [] if args.period is None else [
        f"plant.period={args.period}", f"controller.period={args.period}"
    ]  # fmt: skip
    cfg = load_config(
        args.params,
        [*args.overrides, *period, f"run.duration={args.duration}"],
        base=load_settings(default_draws_path()),  # its draws' file: the study's defaults
    )
    _check_run_size(cfg)
    nyquist = 0.5 / float(cfg["controller"]["period"])
    if args.chatter_hz is not None and not args.chatter_hz < nyquist:
        raise ConfigError(
            f"--chatter-hz {args.chatter_hz:g}: at or above the controller's Nyquist frequency "
            f"{nyquist:g} Hz (controller.period): no power can be found there"
        )
    runs = planned_runs(args.method, args.trials, args.draws, args.held_out)
    _check_plan("ehs tune", runs, 1, cfg, args.max_runs)
    note = (lambda _: None) if args.quiet else (lambda text: print(f"  {text}", flush=True))
    report = tune(
        cfg, Path(args.out), law=args.law, methods=args.method, trials=args.trials,
        draws=args.draws, held_out=args.held_out, seed=args.seed, quantile=args.quantile,
        chatter_hz=args.chatter_hz, jobs=args.jobs, note=note,
    )  # fmt: skip
    if not args.quiet:
        held = report["held_out"]
        for name in ("paper", *args.method):
            r = held[name]
            gains = report["paper_gains"] if name == "paper" else report[name]["gains"]
            text = ", ".join(f"{k} {v:.4g}" for k, v in gains.items())
            print(f"{name:>8}: held-out RMSE q{args.quantile:g} {_f(r.get('rmse'))} deg, chatter "
                  f"{_f(r.get('chatter'))}, stable {r.get('stable')} ({text})")  # fmt: skip
        print(f"{report['runs']} runs, {report['pruned']} candidates pruned -> {args.out}/")
    return 0


def cmd_drive_sim(args: argparse.Namespace) -> int:
    import signal

    from ehs_sim.stack.drive_server import CHANNEL, DriveServer

    cfg = _config(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    server = DriveServer(cfg, args.port, args.socketcand_port).start()
    node_id = cfg["canopen"]["node_id"]
    print(
        f"ehs drive-sim: simulated CiA 402 drive, node {node_id}, on {server.url}\n"
        f"  driver side: -p canopen.bus.interface:=remote -p canopen.bus.channel:={server.url}",
        flush=True,
    )
    if server.socketcand is not None:
        print(
            f"  socketcand: interface='socketcand', host='127.0.0.1', "
            f"port={server.socketcand.port}, channel='{CHANNEL}' (any python-can master)",
            flush=True,
        )

    def note(figures: dict) -> None:
        if not args.quiet:
            print("  " + ", ".join(f"{k} {v}" for k, v in figures.items()), flush=True)

    inject = None if args.inject is None else (args.inject, args.inject_at)
    try:
        server.serve(args.duration, inject, stop.is_set, note)
    finally:
        server.stop()
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from ehs_sim.output.writers import RUN_FILES, prepare_out_dir
    from ehs_sim.stack.launch import up

    cfg = _config(args, _run_overrides(args))
    _check_run_size(cfg)
    prepare_out_dir(Path(args.out), RUN_FILES)
    period = cfg["plant"]["period"]
    with _Progress(f"ehs up ({args.mode})", "sim-s", period, not args.quiet) as bar:
        res = up(
            cfg,
            Path(args.out),
            mode=args.mode,
            timeout=args.timeout,
            progress=bar,
            every=args.every,
            plots=not args.no_plots,
            record=not args.no_record,
            state_every=args.state_every,
            driver=args.driver,
            namespace=args.namespace,
            view_port=args.view,
        )
    m, ros = res.metrics, res.nodes
    if not args.quiet:
        ctl = ros.get("controller", {})
        print(
            f"{res.result.law} on {m['trajectory']} ({args.mode}): RMSE {_f(m['rmse_deg'])} deg, "
            f"{res.result.t.size} ticks at {ros['ticks_per_s']:.0f} ticks/s "
            f"(real-time factor {ros['real_time_factor']:.2f}); controller ticks "
            f"{ctl.get('ticks')}, gaps {ctl.get('tick_gaps')}, missed deadlines "
            f"{ctl.get('missed_deadlines')} -> {args.out}/"
        )
    return _verdict_status(m, args.quiet)


def _run_overrides(args: argparse.Namespace) -> list[str]:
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
    from ehs_control.core.laws import resolve_discretisation

    cfg = _config(args)
    sys.stdout.write(cfg.to_ros_yaml())
    ctl = cfg["controller"]
    if ctl["discretisation"] == "auto":
        sys.stdout.write(
            f"# controller.discretisation: auto resolves to {resolve_discretisation(ctl)} at "
            f"controller.period {ctl['period']:g} s (docs/rates.md)\n"
        )
    return 0


def _namespace(text: str) -> str:
    try:
        return namespace_of(text)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _positive_or_zero(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number of ticks, 0 or more")
    return value


def _whole(low: int, high: int | None = None, what: str = "a whole number") -> Any:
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


def _study_seed(text: str) -> int:
    """A study's seed: one 32-bit word of ``default_rng([seed, run id])``
    (:data:`ehs_sim.studies.montecarlo.SEED_LIMIT`)."""
    return _whole(0, 2**32 - 1, "a seed")(text)


#: ``--jobs`` at most this many worker processes per core (each holds a compiled engine)
JOBS_PER_CORE = 4


def _jobs(text: str) -> int:
    """``--jobs``: 1 to :data:`JOBS_PER_CORE` workers per core of this machine."""
    return _whole(1, JOBS_PER_CORE * (os.cpu_count() or 1), "worker processes")(text)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: a finite number")
    return value


def _fraction(text: str) -> float:
    """A quantile: a finite number in [0, 1]."""
    value = _finite(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: a quantile, 0 ... 1")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a finite number > 0")
    return value


def _add_max_runs_arg(p: argparse.ArgumentParser) -> None:
    from ehs_sim.studies.runner import DEFAULT_MAX_RUNS

    p.add_argument(
        "--max-runs", type=_whole(1), default=DEFAULT_MAX_RUNS, metavar="N",
        help=f"refuse a study that plans more than N runs (draws or cells x laws; default "
        f"{DEFAULT_MAX_RUNS}); the memory it plans is checked as well",
    )  # fmt: skip


def _plan_limit(max_runs: int) -> tuple[int, str]:
    """The most runs a study may plan here, and why: ``--max-runs``, or what half the memory
    available holds at :data:`~ehs_sim.studies.runner.PLAN_BYTES_PER_RUN` a run."""
    from ehs_sim.studies.runner import PLAN_BYTES_PER_RUN

    available = _available_memory()
    if available is not None and available / 2 // PLAN_BYTES_PER_RUN < max_runs:
        fit = int(available / 2 // PLAN_BYTES_PER_RUN)
        return fit, (
            f"the {fit} runs half the {available / 2**30:.1f} GiB of memory available here "
            f"holds (about {PLAN_BYTES_PER_RUN // 1024} KiB a planned run)"
        )
    return max_runs, f"the study budget of {max_runs} runs: raise it with --max-runs N if meant"


def _check_plan(what: str, tasks: int, laws: int, cfg: Config, max_runs: int) -> None:
    """ConfigError unless a study of ``tasks`` runs of ``laws`` laws each stays within
    :func:`_plan_limit`; said before anything is made or written."""
    runs = tasks * laws
    limit, why = _plan_limit(max_runs)
    if runs > limit:
        sim_s = runs * float(cfg["run"]["duration"])
        raise ConfigError(
            f"{what}: {tasks} x {laws} law(s) = {runs} runs ({sim_s:.3g} simulated s), more "
            f"than {why}"
        )


def _run_ids(text: str) -> list[int]:
    """``--only``: run ids, comma-separated, each 0 ... 2**32 - 1; duplicates dropped."""
    from ehs_sim.studies.montecarlo import SEED_LIMIT

    try:
        ids = [int(x) for x in text.split(",")]
    except ValueError:
        ids = [-1]
    if not all(0 <= i < SEED_LIMIT for i in ids):
        raise EhsError(f"--only {text!r}: run ids, comma-separated, each 0 ... 2**32 - 1")
    return list(dict.fromkeys(ids))


def _add_namespace_arg(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--namespace", type=_namespace, default="/", metavar="NS", help=what)


def _add_key_args(p: argparse.ArgumentParser) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ehs", description="EHPS control stack: offline engine, paper reproduction, tools."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "simulate",
        help="one closed-loop (or open-loop) run",
        description="Run one simulation and write metrics.json, timeseries.csv, "
        "params.yaml and PNG plots into --out.",
    )
    _add_run_args(p)
    p.add_argument(
        "--voltage-profile",
        metavar="CSV",
        help="drive the plant open loop from a t,u table (zero-order hold)",
    )
    p.add_argument("--no-mcap", action="store_true", help="do not write run.mcap")
    _add_output_args(p)
    _add_config_args(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "up",
        help="run recorder, trajectory, controller and plant as ROS 2 processes",
        description="Bring up the nodes (found through the ament index, as ros2 run does), arm "
        "the plant, run for --duration, stop them cleanly (also on Ctrl-C) and write the same "
        "outputs as 'simulate' from what the nodes exchanged, plus the recorder's run.mcap. "
        "DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set).",
    )
    p.add_argument(
        "--mode",
        choices=("sim", "wall"),
        default="sim",
        help="sim = lockstep on simulated time (deterministic, default); wall = real time",
    )
    _add_run_args(p)
    p.add_argument("--timeout", type=float, help="give up after this many seconds of wall time")
    p.add_argument(
        "--driver",
        default="topic",
        metavar="NAME",
        help="topic = the actuator side as its own node over DDS (plant node, default); a driver "
        "plugin (sim) = that driver inside the controller's process: one real-time loop, every "
        "tick recorded to run.mcap from its ring (no recorder node)",
    )
    _add_namespace_arg(p, "run every node in this namespace (-r __ns:=/NS): topics, services "
                       "and the log's channel names move there")  # fmt: skip
    p.add_argument(
        "--view",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="also serve the run live to the Foxglove app (ehs view) on PORT (default 8765)",
    )
    p.add_argument("--no-record", action="store_true", help="do not run the recorder (no run.mcap)")
    p.add_argument(
        "--state-every",
        type=int,
        metavar="N",
        help="publish (and so record) the per-tick read-outs /ehs/sim/truth, /ehs/driver/state "
        "and /ehs/controller/state every N ticks (default: 1 in sim, 10 in wall mode, where "
        "full rate costs the loops their periods); angle and command stay at full rate",
    )
    _add_output_args(p)
    _add_config_args(p)
    p.set_defaults(func=cmd_up)

    p = sub.add_parser(
        "report",
        help="metrics.json, timeseries.csv and plots from an MCAP log",
        description="Compute from a log alone (ehs simulate's or ehs up's run.mcap, or a "
        "recording of hardware) the same outputs as 'simulate'. The settings come from the log "
        "(/ehs/sim/config, /ehs/controller/config, /ehs/reference/spec); --params/--set "
        "override them. A damaged log is reported on and what can be read is used (exit 3).",
    )
    p.add_argument("log", metavar="FILE.mcap")
    _add_output_args(p)
    _add_config_args(p)
    p.set_defaults(func=cmd_report)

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
    p.add_argument("--delay", type=int, default=0, metavar="TICKS",
                   help="the logged voltage acts this many ticks after its stamp (a bus that "
                   "applies it at a later SYNC; default 0)")  # fmt: skip
    p.add_argument("--drop-repeats", action="store_true",
                   help="an angle equal to the tick before is a sample held over a bus cycle: "
                   "no residual there")  # fmt: skip
    p.add_argument("--jobs", type=int, default=2, help="threads for the Jacobian (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress or summary")
    _add_config_args(p)
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser(
        "rerun",
        help="feed a log's measurements to a law offline; compare the commands",
        description="Step --law (default: the recorded one) over the recorded angles and "
        "references and write rerun.csv, summary.json and rerun.png: what it would have "
        "commanded next to what was commanded (open loop: its commands act on nothing).",
    )
    p.add_argument("log", metavar="FILE.mcap")
    p.add_argument("--law", choices=LAW_NAMES, help="law to run (default: the recorded one)")
    _add_output_args(p)
    _add_config_args(p)
    p.set_defaults(func=cmd_rerun)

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
        type=_namespace,
        default=None,
        metavar="NS",
        help="publish the stack's topics in this namespace (default: the one they were "
        "recorded in; / = the root)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=cmd_replay)

    for name, node, what in (
        ("arm", "plant", "arm the actuator side (it starts disarmed and moves nothing)"),
        ("disarm", "plant", "disarm the actuator side (0 V)"),
        ("reset", "controller", "clear the controller's latched fault and reset its law"),
    ):
        text = (
            f"Call the std_srvs/Trigger service /NODE/{name}; exit 1 if it refuses."
            if name == "disarm"
            else f"Ask NODE to {name} by a request signed with the stack's key (/NODE/request; "
            f"the plain Trigger /NODE/{name} is refused unless auth.insecure); exit 1 if it "
            "refuses."
        )
        p = sub.add_parser(name, help=what, description=text)
        _add_key_args(p)
        p.add_argument("--node", default=node, help=f"node name (default {node})")
        _add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
        p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait (default 10)")
        p.add_argument(
            "--retry",
            action="store_true",
            help="ask again while the node refuses (e.g. 'not running yet'), until --timeout",
        )
        p.set_defaults(func=cmd_trigger, command=name)

    p = sub.add_parser(
        "estop",
        help="engage (or --release) the e-stop on /ehs/estop",
        description="Publish std_msgs/Bool on the latched /ehs/estop: every actuator side goes to "
        "0 V and disarms at once, and refuses to arm until released. --release sends a signed "
        "request to every node on the e-stop (an unsigned false is ignored unless "
        "auth.insecure). Exit 1 if nobody listened.",
    )
    p.add_argument("--release", action="store_true", help="release instead (then re-arm)")
    _add_key_args(p)
    _add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for acks")
    p.set_defaults(func=cmd_estop)

    p = sub.add_parser(
        "send-trajectory",
        help="send a CSV of waypoints to a running controller as a JointTrajectory",
        description="Read FILE.csv (header t,position[,velocity,acceleration]; t in s from the "
        "start), check it, and publish it as trajectory_msgs/JointTrajectory on "
        "/controller/joint_trajectory. The controller follows it from its start, reached from "
        "the reference in force, and holds the last point; it refuses (and logs why) a "
        "trajectory beyond its limits. Exit 1 if nobody listened.",
    )
    p.add_argument("file", metavar="FILE.csv")
    when = p.add_mutually_exclusive_group()
    when.add_argument(
        "--start-in", type=float, metavar="S", help="start S seconds from now (wall clock)"
    )
    when.add_argument(
        "--at", type=float, metavar="T", help="start at run-clock time T [s] (lockstep)"
    )
    p.add_argument("--node", default="controller", help="controller node name")
    _add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for acks")
    p.set_defaults(func=cmd_send_trajectory)

    p = sub.add_parser(
        "view",
        help="serve a running stack live to the Foxglove app (WebSocket)",
        description="Subscribe to the stack's topics and serve them over Foxglove's WebSocket "
        "protocol (foxglove-sdk): raw CDR with the ros2msg schemas, the per-tick topics "
        "decimated to --rate per topic, plus /ehs/view/tracking (e1 in deg). In the app: Open "
        "connection > Foxglove WebSocket > ws://127.0.0.1:8765, then import "
        "config/foxglove_layout.json. The same layout plays back run.mcap.",
    )
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument(
        "--rate", type=float, default=50.0, help="per-tick topics per second (default 50)"
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    _add_namespace_arg(p, "the stack's namespace (ehs up --namespace)")
    p.add_argument("--quiet", action="store_true", help="no messages")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser(
        "faults",
        help="inject every fault into the real node stack; table of reactions",
        description="Run trajectory, controller and plant as processes (lockstep and wall "
        "clock), inject each fault (bad angles, killed/frozen/restarted nodes, e-stop, a second "
        "command publisher, limits, bad parameters) and check the reaction time and that no "
        "unsafe command reached the plant. Writes faults.json and faults.md; exit 1 if a case "
        "fails.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--mode", choices=("all", "sim", "wall"), default="all")
    p.add_argument("--only", nargs="+", metavar="WORD", help="cases whose name contains a WORD")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_faults)

    p = sub.add_parser(
        "info",
        help="topics, counts, times and health of an MCAP log",
        description="Like 'ros2 bag info': what FILE.mcap holds; exit 3 if it is damaged.",
    )
    p.add_argument("log", metavar="FILE.mcap")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "reproduce",
        help="the paper's Tables 4-5 and Figures 3-10",
        description="Run C0-C4 on both trajectories with noise off and on; write "
        "report.md, tables.json, per-run metrics and figures.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--noise",
        choices=("both", "off", "on"),
        default="both",
        help="which noise settings to run (default both)",
    )
    p.add_argument("--jobs", type=_jobs, default=None, help="worker processes (default: cores)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--strict", action="store_true", help="exit 4 if an expected outcome fails")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    _add_config_args(p)
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "study",
        help="every law over measurement noise, plant mismatch or control rate, both trajectories",
        description="noise: noise power 1e-16 ... 1e-11 rad^2 s, noise off, and an absolute "
        "encoder's quantisation alone (12, 14, 16, 18, 20 bits, noise off); mismatch: the "
        "plant's beta -30 %%, J +50 %%, leakage x2, friction x2, each alone and all together "
        "(the controller keeps its nominal model); rate: the control period at 10, 5, 2, 1 "
        "and 0.5 kHz, noise on and off (combine with --set for a mismatched plant at a rate). "
        "One 20 s run per cell, law and trajectory, in parallel; writes study.json, study.csv "
        "and study.png into --out.",
    )
    p.add_argument("study", choices=("noise", "mismatch", "rate"))
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--law", nargs="+", choices=LAW_NAMES, help="laws (default: all five)")
    p.add_argument("--duration", type=float, help="simulated seconds per run (default 20)")
    p.add_argument("--jobs", type=_jobs, default=None, help="worker processes (default: cores)")
    p.add_argument("--no-plots", action="store_true", help="skip study.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar or table")
    _add_config_args(p)
    p.set_defaults(func=cmd_study)

    for name in ("montecarlo", "sweep"):
        if name == "montecarlo":
            p = sub.add_parser(
                name,
                help="N runs with plant parameters drawn at random (robustness)",
                description="Run each law on --runs draws of the plant (config/montecarlo.yaml, "
                "or --draws FILE: uniform / normal / log_uniform per key, absolute or relative), "
                "seeded per run: run ID of seed S is the same run whatever --runs says. Writes "
                "runs.parquet, summary.json (stability rate, RMSE quantiles, worst ids, the "
                "paper's ordering C4 < C3 < C2 < C1 per draw), rmse_hist.png, "
                "rmse_vs_params.png and params.yaml (the settings every run starts from: the "
                "draws file's settings: block, e.g. the integrator tolerance of studies, under "
                "--params and --set). Killed, it resumes: the same command skips finished runs.",
            )
            p.add_argument("--runs", type=_whole(1), default=100,
                           help="number of draws (default 100)")  # fmt: skip
            p.add_argument("--seed", type=_study_seed, default=0,
                           help="the study's seed, 0 ... 2**32 - 1 (default 0)")  # fmt: skip
            p.add_argument("--draws", metavar="FILE", help="the distributions (YAML)")
            p.add_argument("--only", metavar="IDS", help="just these run ids (comma-separated)")
        else:
            p = sub.add_parser(
                name,
                help="a grid over one or two parameters (gains or plant), with a heat map",
                description="Run each law on the grid of one or two --param KEY=LO:HI:N[:log] "
                "(or KEY=v1,v2,...). Writes runs.parquet, summary.json, sweep.png (lines for "
                "one parameter, heat maps for two) and params.yaml; resumes like montecarlo. "
                "Starts from the studies' settings in config/montecarlo.yaml (integrator "
                "tolerance 1e-7), under --params and --set.",
            )
            p.add_argument("--param", action="append", required=True, metavar="KEY=GRID",
                           help="a grid: controller.bsmc.k=100:500:5, plant.noise.power="
                           "1e-15:1e-11:5:log, controller.law values are --law")  # fmt: skip
        p.add_argument("--out", required=True, metavar="DIR", help="output directory")
        p.add_argument(
            "--law", nargs="+", choices=LAW_NAMES,
            help="laws (default: the paper's four, pid eso-bsmc dual-eso-bsmc ofnbsmc)",
        )  # fmt: skip
        p.add_argument("--duration", type=float, help="simulated seconds per run (default 20)")
        p.add_argument("--jobs", type=_jobs, help="worker processes here (default: cores)")
        _add_max_runs_arg(p)
        p.add_argument(
            "--scheduler", metavar="tcp://HOST:8786",
            help="run on this Dask distributed cluster instead (ehs_stack installed on its "
            "workers); results stream back as runs finish",
        )  # fmt: skip
        p.add_argument(
            "--traces", type=_positive_or_zero, default=0, metavar="EVERY",
            help="also keep every EVERY-th tick of each run (timeseries.csv's columns) in "
            "traces/run-ID.parquet; 0 = metrics only (default)",
        )  # fmt: skip
        p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
        p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
        _add_config_args(p)
        p.set_defaults(func=cmd_montecarlo if name == "montecarlo" else cmd_sweep)

    p = sub.add_parser(
        "tune",
        help="tune the gains of C2-C4: Remark 2's procedure and Optuna, side by side",
        description="Judge candidates on the nominal plant plus --draws Monte Carlo draws "
        "(robust RMSE = the --quantile over them; chatter = the command's power share above "
        "--chatter-hz), prune those that break Remark 2's checkable conditions, run the "
        "paper's staged procedure (K and eta, alpha, omega/zeta/gamma, back off) and a "
        "multi-objective Optuna TPE search; compare tuned and paper gains on --held-out draws. "
        "Writes tune.json, pareto.png and tuned_<method>.yaml (ehs simulate --params).",
    )
    p.add_argument("--law", required=True, choices=("eso-bsmc", "dual-eso-bsmc", "ofnbsmc"))
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--method", nargs="+", choices=("remark2", "optuna"),
                   default=["remark2", "optuna"], help="which (default both)")  # fmt: skip
    p.add_argument("--trials", type=_whole(1), default=40, help="Optuna trials (default 40)")
    p.add_argument("--draws", type=_whole(0), default=3,
                   help="evaluation draws, besides the nominal plant (default 3)")  # fmt: skip
    p.add_argument("--held-out", type=_whole(0), default=10, help="held-out draws (default 10)")
    p.add_argument("--duration", type=float, default=14.0,
                   help="seconds per run (default 14: leakage and load on)")  # fmt: skip
    p.add_argument("--seed", type=_study_seed, default=0,
                   help="seed of draws and sampler, 0 ... 2**32 - 1 (default 0)")  # fmt: skip
    p.add_argument("--quantile", type=_fraction, default=0.75,
                   help="robust RMSE quantile, 0 ... 1 (0.75)")  # fmt: skip
    p.add_argument("--chatter-hz", type=_positive, default=None,
                   help="chatter cut-off, below the Nyquist frequency (default 500 Hz or a "
                   "quarter of the control rate, whichever is lower)")  # fmt: skip
    p.add_argument("--period", type=float, default=None, metavar="S",
                   help="control period = plant step to tune at [s] (default: controller.period;"
                   " 0.001 for a 1 kHz bus)")  # fmt: skip
    p.add_argument("--jobs", type=_jobs, help="worker processes (default: cores)")
    _add_max_runs_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines or summary")
    _add_config_args(p)
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser(
        "drive-sim",
        help="the simulated CiA 402 pump drive on a CAN bus served to other processes",
        description="Run the simulated CANopen CiA 402 drive (the plant behind its object "
        "dictionary) on a virtual CAN bus served by python-can-remote on 127.0.0.1, for the "
        "canopen402 driver in another process (canopen.bus.interface:=remote, "
        "canopen.bus.channel:=ws://127.0.0.1:PORT/). Ctrl-C stops it.",
    )
    p.add_argument("--port", type=int, default=54701, help="TCP port (default 54701; 0 = any)")
    p.add_argument(
        "--socketcand-port", type=int, metavar="P",
        help="also serve the bus socketcand-style on 127.0.0.1:P (0 = any) for third-party "
        "masters (python-can interface 'socketcand'; docs/canopen.md)",
    )  # fmt: skip
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: never)")
    p.add_argument(
        "--inject",
        choices=("over_current", "lost_heartbeat", "frozen_position", "bus_off"),
        help="inject this drive fault ...",
    )
    p.add_argument(
        "--inject-at", type=float, default=5.0, metavar="S",
        help="... when the drive's simulated time reaches S seconds (default 5)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no once-a-second status lines")
    _add_config_args(p)
    p.set_defaults(func=cmd_drive_sim)

    p = sub.add_parser(
        "config",
        help="print the effective parameters as a ROS 2 parameter file",
        description="Validate --params/--set and print the merged parameters.",
    )
    _add_config_args(p)
    p.set_defaults(func=cmd_config)
    return parser


#: Commands that write a run's outputs: SIGTERM and SIGHUP stop them as Ctrl-C does (their
#: partial files removed, no metrics.json), instead of killing them mid-write.
STOPPED_LIKE_CTRL_C = ("simulate", "up", "report", "rerun", "identify")


def _stop_like_ctrl_c(received: list[int]) -> dict[int, Any]:
    """Make SIGTERM and SIGHUP raise ``KeyboardInterrupt`` (their numbers appended to
    ``received``); returns the handlers they replace (none off the main thread)."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        return {}

    def interrupt(signum: int, frame: object) -> None:
        del frame
        received.append(signum)
        raise KeyboardInterrupt

    return {s: signal.signal(s, interrupt) for s in (signal.SIGTERM, signal.SIGHUP)}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ehs``; returns the exit status.

    1 = a fault case or an operator action failed, 2 = invalid input or an output that cannot
    be written (one line naming the key or file), 3 = a damaged log, 4 = ``reproduce --strict``
    checks failed, 5 = an invalid run (:data:`ehs_sim.core.verdict.EXIT_INVALID_RUN`: its
    verdict names why), 130 = Ctrl-C (128 + the signal's number for SIGTERM and SIGHUP, which
    stop :data:`STOPPED_LIKE_CTRL_C` as Ctrl-C does).
    """
    import signal

    args = build_parser().parse_args(argv)
    if getattr(args, "every", 1) < 1:
        print("ehs: error: --every must be >= 1", file=sys.stderr)
        return 2
    received: list[int] = []
    previous = _stop_like_ctrl_c(received) if args.command in STOPPED_LIKE_CTRL_C else {}
    try:
        return _run(args, received)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace, received: list[int]) -> int:
    """``args.func(args)`` with every expected failure as one line and its exit status."""
    import signal

    try:
        return int(args.func(args))
    except EhsError as err:
        print(f"ehs: error: {' '.join(str(err).split())}", file=sys.stderr)  # one line
        return 2
    except OSError as err:  # a file error no command named: still one line, no traceback
        where = f"{err.filename}: " if err.filename else ""
        print(f"ehs: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except MemoryError as err:
        print(f"ehs: error: out of memory ({err or 'no detail'})", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        by = f" by {signal.Signals(received[0]).name}" if received else ""
        print(f"ehs: interrupted{by}{f' {err}' if err.args else ''}", file=sys.stderr)
        return 128 + (received[0] if received else signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
