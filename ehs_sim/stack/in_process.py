"""``ehs up --driver NAME``: the trajectory node and the controller node hosting the driver
plugin ``NAME`` in its process (one real-time loop, :mod:`ehs_control.executive`); the outputs
are computed from the ``run.mcap`` the controller writes from its ring, the way ``ehs report``
does. ``--driver canopen402`` on the simulated drive also starts ``ehs drive-sim``.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_control.ros.contract import sim_time_args
from ehs_sim.stack.ament import ament_env
from ehs_sim.stack.processes import (
    INCOMPLETE_MCAP,
    NODES,
    StopSignals,
    UpResult,
    default_timeout,
    exit_check,
    failure_text,
    fresh_logs,
    launch,
    mark_stopped,
    namespace_args,
    operator_auth,
    run_key_settings,
    start_bound,
    stop_nodes,
    watch_run,
)

#: ``ehs up --driver X --mode wall``: at least this long from the reference's publication to its
#: start [s] (the controller's loop and streamer are set up in between)
IN_PROCESS_START_DELAY = 3.0


def up_in_process(
    config: Config,
    out_dir: Path,
    driver: str,
    *,
    mode: str = "sim",
    env: dict[str, str] | None = None,
    timeout: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    every: int = 10,
    plots: bool = True,
    namespace: str = "/",
) -> UpResult:
    """``ehs up --driver NAME``: the trajectory node and the controller node hosting the
    driver plugin ``NAME`` (one real-time loop, :mod:`ehs_control.executive`). The controller
    writes every tick to ``out_dir/run.mcap`` from its ring; the outputs are computed from that
    log (:func:`ehs_sim.log.run_log.result_from_log`), the way ``ehs report`` does."""
    fresh_logs(out_dir)
    log_path = out_dir / "run.mcap"
    progress_path = log_path.with_suffix(".progress")
    for stale in (log_path, out_dir / INCOMPLETE_MCAP, progress_path):
        stale.unlink(missing_ok=True)
    settings, drive_port = _in_process_settings(config, log_path, driver, mode)
    key_dir = Path(tempfile.mkdtemp(prefix="ehs-key-"))  # the run's key (removed after it)
    config = config.replace(settings)
    config = config.replace(run_key_settings(config, key_dir))
    params = out_dir / "params.yaml"
    params.write_text(config.to_ros_yaml(namespace=namespace))
    env = ament_env(env)
    env["PYTHONUNBUFFERED"] = "1"
    duration = float(config["run"]["duration"])
    if timeout is None:
        timeout = default_timeout(mode, duration)
    procs: dict[str, subprocess.Popen] = {}
    started = time.monotonic()
    with StopSignals() as signals:
        try:
            if drive_port:
                procs["drive-sim"] = _start_drive_sim(drive_port, params, out_dir, env)
            run = _Run(procs, params, out_dir, env, mode, namespace, timeout, signals)
            _start_and_arm(run, operator_auth(config, "controller"))
            _follow(run, started, progress, progress_path)
        finally:
            order = {"controller": procs.get("controller"), "trajectory": procs.get("trajectory")}
            stop_nodes({k: v for k, v in order.items() if v is not None})
            if "drive-sim" in procs:  # after the driver has let go of the drive
                stop_nodes({"drive-sim": procs["drive-sim"]})
            shutil.rmtree(key_dir, ignore_errors=True)
    if not log_path.exists():
        raise EhsError(failure_text(out_dir, "controller", procs["controller"].returncode))
    return _outputs(config, log_path, signals, started, every, plots)


def _in_process_settings(
    config: Config, log_path: Path, driver: str, mode: str
) -> tuple[dict[str, object], int]:
    """The settings of an in-process run logging to ``log_path``, and the port of the
    simulated drive to start (0: none)."""
    settings: dict[str, object] = {
        "controller.driver": driver,
        "controller.executive.mcap": str(log_path.resolve()),
        "controller.ros.clock_mode": mode,
        "trajectory.ros.clock_mode": mode,
    }
    if mode == "wall":  # the reference starts this long after the controller is waiting for
        # it (the controller sets up its loop and streamer in between: ~1 s of CPU here)
        settings["trajectory.ros.start_ns"] = 0
        settings["trajectory.ros.start_delay"] = max(
            float(config["trajectory"]["ros.start_delay"]), IN_PROCESS_START_DELAY
        )
    drive_port = _simulated_drive_port(config, driver)
    if drive_port:  # the simulated CiA 402 drive in a process of its own (ehs drive-sim)
        settings["canopen.bus.interface"] = "remote"
        settings["canopen.bus.channel"] = f"ws://127.0.0.1:{drive_port}/"
    return settings, drive_port


@dataclass
class _Run:
    """The processes of an in-process run and what starting and watching them needs."""

    procs: dict[str, subprocess.Popen]
    params: Path
    out_dir: Path
    env: dict[str, str]
    mode: str
    namespace: str
    timeout: float | None
    signals: StopSignals


def _start_and_arm(run: _Run, auth: dict[str, Any]) -> None:
    """Start the controller, then the trajectory node, and arm the controller once its loop
    exists (it answers "not running yet" until the reference has come)."""
    from ehs_sim.stack.operator import call_trigger

    # the controller first: in wall mode the trajectory node's reference starts a set time
    # after it is published, which must find the controller waiting for it (a loop begun
    # after the reference's start follows it from mid-way: C4 swung 15-37 degrees then)
    for package, exe, name in (NODES[2], NODES[1]):  # controller, trajectory
        extra = (*namespace_args(run.namespace), *sim_time_args(run.mode, run.namespace))
        run.procs[name] = launch(package, exe, name, run.params, run.out_dir, run.env, extra)
        if name == "controller" and run.mode == "wall":  # up: "not running yet" (no reference)
            call_trigger(
                "controller/arm", timeout=start_bound(run.timeout),
                alive=exit_check(run.procs, run.out_dir), namespace=run.namespace, **auth,
            )  # fmt: skip
    alive = exit_check(run.procs, run.out_dir)
    wait = start_bound(run.timeout)
    deadline = time.monotonic() + wait
    while True:  # the loop exists once the reference has come: arm it then
        ok, message = call_trigger(
            "controller/arm", timeout=wait, alive=alive, namespace=run.namespace, **auth
        )
        if ok or "not running yet" not in message or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    if not ok:
        raise EhsError(f"the in-process driver refused to arm: {message}")


def _follow(
    run: _Run,
    started: float,
    progress: Callable[[int, int], None] | None,
    progress_path: Path,
) -> None:
    """Wait until the controller has run (or a timeout, a signal, a trajectory node that
    failed), reporting its progress."""
    ctl, trajectory = run.procs["controller"], run.procs["trajectory"]
    watch = watch_run(progress_path, started, run.timeout, run.mode, progress)
    while ctl.poll() is None and not run.signals.interrupted:
        run.signals.gave_up = watch.poll()
        if run.signals.gave_up:
            break
        if trajectory.poll() not in (None, 0):
            raise EhsError(failure_text(run.out_dir, "trajectory", trajectory.returncode))
        time.sleep(0.1)


def _outputs(
    config: Config,
    log_path: Path,
    signals: StopSignals,
    started: float,
    every: int,
    plots: bool,
) -> UpResult:
    """The run's outputs computed from its log, as ``ehs report`` does, with the executive's
    counters as ``metrics.json["ros"]``."""
    from ehs_sim.log.reader import read_log
    from ehs_sim.log.run_log import result_from_log
    from ehs_sim.output.writers import write_run

    data = read_log(log_path)
    whole = data.complete and not (signals.gave_up or signals.interrupted)
    result, info = result_from_log(data)
    meta = data.metadata.get("ehs_executive", {})
    nodes = _executive_counters(meta, info, float(config["plant"]["period"]))
    if meta.get("stopped_early"):
        result.stopped_early = meta["stopped_early"]
    mark_stopped(result, signals)
    result.wall_time_s = time.monotonic() - started
    metrics = write_run(
        result, log_path.parent, every=every, plots=plots, extra={"ros": nodes}, complete=whole
    )
    return UpResult(result, metrics, nodes)


def _simulated_drive_port(config: Config, driver: str) -> int:
    """``--driver canopen402`` with the simulated drive and no bus of its own: a free port for
    ``ehs drive-sim`` (0 = none to start)."""
    if driver != "canopen402":
        return 0
    c = config["canopen"]
    if c["bus.interface"] != "virtual" or not c["bus.simulate"]:
        return 0
    from ehs_sim.stack.drive_server import free_port

    return free_port()


#: how long ``ehs drive-sim`` may take to listen [s]
DRIVE_SIM_START_S = 120.0


def _start_drive_sim(port: int, params: Path, out_dir: Path, env: dict[str, str]) -> Any:
    """``ehs drive-sim --port PORT`` with the run's parameters; returns once it listens."""
    cmd = [sys.executable, "-m", "ehs_sim.cli.main", "drive-sim", "--port", str(port)]
    cmd += ["--params", str(params), "--quiet"]
    with (out_dir / "logs" / "drive-sim.log").open("a") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)  # fmt: skip
    # it listens once its imports and the drive's set-up are done: a few seconds, but 30 s
    # passed once on a loaded machine; the wait ends as soon as it listens or dies
    deadline = time.monotonic() + DRIVE_SIM_START_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise EhsError(failure_text(out_dir, "drive-sim", proc.returncode))
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return proc
        except OSError:
            time.sleep(0.1)
    proc.kill()
    raise EhsError(
        f"ehs drive-sim did not listen on 127.0.0.1:{port} within {DRIVE_SIM_START_S:g} s"
    )


def _executive_counters(meta: dict[str, str], info: dict[str, Any], period: float) -> dict:
    """``metrics.json["ros"]`` of an in-process run, named as for the topic stack."""

    def num(text: str) -> Any:
        try:
            value = float(text)
        except ValueError:
            return text
        return int(value) if value.is_integer() and "." not in text and "e" not in text else value

    ctl = {k: num(v) for k, v in meta.items()}
    ticks = int(info.get("ticks", 0))
    rate = float(ctl.get("ticks_per_s", 0.0) or 0.0)
    return {
        "driver": ctl.get("driver", ""),
        "controller": ctl,
        "plant": {"ticks": ticks},
        "unmatched_ticks": 0,
        "ticks_per_s": rate,
        "real_time_factor": rate * period,
    }
