"""``ehs up``: bring up recorder, trajectory, controller and plant as separate ROS 2 processes.

The executables are found the way ``ros2 run`` finds them: the package's install prefix from the
ament resource index, then ``lib/<package>/<executable>`` (:func:`resolve_executable`). Each node
gets the run's parameter file and writes its full-rate record; when the plant has run its
duration (or on Ctrl-C / SIGTERM / SIGHUP) the others are stopped with SIGINT, and the records
are joined by tick into the same ``metrics.json``, ``timeseries.csv`` and plots as ``ehs
simulate``; a run cut short (interrupted, timed out, a node's record incomplete) writes
``metrics.partial.json`` instead, never ``metrics.json``. The recorder writes everything that
went over DDS to ``run.incomplete.mcap``, renamed ``run.mcap`` once it has closed the file whole
(stopped last, so that it takes the final messages; killed, or on a full disk, what it wrote
stays readable under the incomplete name); in lockstep the plant and the controller hold tick 0
until it listens.
"""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_control.ros.contract import lockstep_recording, sim_time_args
from ehs_sim.stack.ament import ament_env
from ehs_sim.stack.collect import collect
from ehs_sim.stack.in_process import up_in_process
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
    start_viewer,
    stop_nodes,
    watch_run,
)

__all__ = ["node_settings", "up"]


def up(
    config: Config,
    out_dir: Path,
    *,
    mode: str = "sim",
    env: dict[str, str] | None = None,
    timeout: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    every: int = 10,
    plots: bool = True,
    record: bool = True,
    state_every: int | None = None,
    driver: str = "topic",
    namespace: str = "/",
    view_port: int | None = None,
) -> UpResult:
    """Run the node stack on ``config`` and write its outputs into ``out_dir``.

    ``record``: also run the recorder, which writes ``out_dir/run.mcap``. ``state_every``: see
    :func:`node_settings`. ``driver``: ``topic`` = the three-process stack (plant node,
    controller node, trajectory node, recorder); a driver plugin name (``sim``) = the
    trajectory node and the controller node with that driver in its process
    (:func:`up_in_process`).

    ``namespace``: every node runs in it (``-r __ns:=``), so the whole topic contract, the
    services and the log's channel names move there; two stacks in two namespaces share a
    domain without a collision.

    ``view_port``: also serve the run live to the Foxglove app on this port (``ehs view``).

    ``timeout`` [s of wall time] bounds the whole run (default: :func:`default_timeout`; in
    lockstep a run with no new tick for :data:`~ehs_sim.stack.processes.STALL_S` is given up
    too); on either the nodes are stopped and what they recorded is still reported.
    """
    if view_port is not None:
        viewer = _start_view(view_port, namespace, out_dir, env)
        try:
            return up(
                config, out_dir, mode=mode, env=env, timeout=timeout, progress=progress,
                every=every, plots=plots, record=record, state_every=state_every,
                driver=driver, namespace=namespace,
            )  # fmt: skip
        finally:
            stop_nodes({"view": viewer})
    if driver != "topic":
        return up_in_process(
            config, out_dir, driver, mode=mode, env=env, timeout=timeout, progress=progress,
            every=every, plots=plots, namespace=namespace,
        )  # fmt: skip
    fresh_logs(out_dir)
    duration = float(config["run"]["duration"])
    settings = node_settings(out_dir, mode, record, state_every)
    key_dir = Path(tempfile.mkdtemp(prefix="ehs-key-"))  # mode 0700, removed after the run
    config = config.replace(settings | run_key_settings(config, key_dir))
    params = out_dir / "params.yaml"
    params.write_text(config.to_ros_yaml(namespace=namespace))
    for stale in ("plant.npz", "controller.npz", "plant.progress", "run.mcap", INCOMPLETE_MCAP):
        (out_dir / stale).unlink(missing_ok=True)
    env = ament_env(env)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    if timeout is None:
        timeout = default_timeout(mode, duration)
    procs: dict[str, subprocess.Popen] = {}
    started = time.monotonic()
    with StopSignals() as signals:
        try:
            _run_stack(
                procs, params, out_dir, env, record, timeout, started, signals, progress,
                namespace, mode, operator_auth(config, "plant"),
            )  # fmt: skip
        finally:
            stop_nodes(procs)
            shutil.rmtree(key_dir, ignore_errors=True)
    return _outputs(config, out_dir, mode, signals, started, every, plots)


def _start_view(
    port: int, namespace: str, out_dir: Path, env: dict[str, str] | None
) -> subprocess.Popen:
    """``ehs view`` on ``port`` as a process of the run, its log fresh."""
    fresh_logs(out_dir)
    (out_dir / "logs" / "view.log").unlink(missing_ok=True)
    return start_viewer(port, namespace, out_dir, ament_env(env))


def _outputs(
    config: Config,
    out_dir: Path,
    mode: str,
    signals: StopSignals,
    started: float,
    every: int,
    plots: bool,
) -> UpResult:
    """The nodes' records joined (:func:`~ehs_sim.stack.collect.collect`) and written as
    ``ehs simulate`` writes a run; partial unless the plant's record is whole and the run was
    neither timed out nor interrupted."""
    from ehs_sim.output.writers import write_run

    result, nodes = collect(config, out_dir, mode)
    mark_stopped(result, signals)
    result.wall_time_s = time.monotonic() - started
    whole = nodes["plant_complete"] and not (signals.gave_up or signals.interrupted)
    metrics = write_run(
        result, out_dir, every=every, plots=plots, extra={"ros": nodes}, complete=whole
    )
    return UpResult(result, metrics, nodes)


def _run_stack(
    procs: dict[str, subprocess.Popen],
    params: Path,
    out_dir: Path,
    env: dict[str, str],
    record: bool,
    timeout: float | None,
    started: float,
    signals: StopSignals,
    progress: Callable[[int, int], None] | None,
    namespace: str = "/",
    mode: str = "sim",
    auth: dict[str, Any] | None = None,
) -> None:
    """Start the nodes, arm the plant (a request signed as ``auth`` says:
    :func:`operator_auth`), follow it until it has run (or timeout / a signal).

    Wall clock: recorder and controller first; plant and reference are then told one start
    instant (:func:`wall_start_ns`) far enough ahead for them to come up, as measured on the
    controller: a fixed lead passed under load (nodes took 12 s to start), and the plant then
    simulated the whole run at once with 0 V, before the controller had a sample."""
    from ehs_sim.stack.operator import call_trigger

    extra = (*namespace_args(namespace), *sim_time_args(mode, namespace))
    alive = exit_check(procs, out_dir)
    first = ("recorder", "controller") if mode == "wall" else tuple(n for _, _, n in NODES)
    for package, exe, name in NODES:
        if name in first and (name != "recorder" or record):
            procs[name] = launch(package, exe, name, params, out_dir, env, extra)
    if mode == "wall":
        start = wall_start_ns(out_dir / "logs" / "controller.log", alive, start_bound(timeout))
        for package, exe, name in NODES:
            if name not in first:
                at = ("-p", f"ros.start_ns:={start}")
                procs[name] = launch(package, exe, name, params, out_dir, env, (*extra, *at))
    plant = procs["plant"]
    # the plant starts disarmed (lockstep: it holds tick 0); arm it as an operator would
    ok, message = call_trigger(
        "plant/arm", timeout=start_bound(timeout), alive=alive, namespace=namespace,
        **(auth or {}),
    )  # fmt: skip
    if not ok:
        raise EhsError(f"the plant refused to arm: {message}")
    watch = watch_run(out_dir / "plant.progress", started, timeout, mode, progress)
    while plant.poll() is None and not signals.interrupted:
        signals.gave_up = watch.poll()
        if signals.gave_up:
            break
        for name, p in procs.items():
            if name != "plant" and p.poll() is not None:
                raise EhsError(failure_text(out_dir, name, p.returncode))
        time.sleep(0.1)
    stop_nodes(procs)
    if plant.returncode not in (0, None, -signal.SIGINT) and not (out_dir / "plant.npz").exists():
        raise EhsError(failure_text(out_dir, "plant", plant.returncode))


#: ``ehs up --mode wall``: the common start is at least this far [s] ahead of the moment the
#: controller is up, and at least twice as long as the controller took to come up
WALL_START_LEAD_S = 4.0


def wall_start_ns(
    controller_log: Path, alive: Callable[[], str], wait: float, lead_s: float = WALL_START_LEAD_S
) -> int:
    """The plant's and the reference's common start [ns, system clock, a whole second]: once
    the controller waits for its reference (its log says so), ``max(lead_s, 2 x its start-up
    time)`` ahead: plant and trajectory node take about as long to come up as it did.
    ``alive()`` raises if a node died meanwhile, and so does a controller not waiting within
    ``wait`` [s]."""
    t0 = time.monotonic()
    deadline = t0 + wait
    while "waiting for the reference" not in (
        controller_log.read_text() if controller_log.exists() else ""
    ):
        alive()
        if time.monotonic() > deadline:
            raise EhsError(f"the controller did not come up within {deadline - t0:.0f} s")
        time.sleep(0.05)
    lead = max(lead_s, 2.0 * (time.monotonic() - t0))
    return (time.time_ns() // 10**9 + math.ceil(lead) + 1) * 10**9


#: ``ehs up`` in wall mode publishes the optional per-tick read-outs (truth, driver and
#: controller state) every this many ticks by default: at full rate, with the recorder
#: listening, they cost both 10 kHz loops about half their periods on 2 cores (README).
WALL_STATE_EVERY = 10


def node_settings(
    out_dir: Path, mode: str, record: bool, state_every: int | None = None
) -> dict[str, object]:
    """The ``*.ros.*`` settings of a stack run into ``out_dir``: clock modes, record paths,
    the common start time in wall mode, the recorder's file, the read-outs' decimation
    (``state_every``; None = every tick in lockstep, :data:`WALL_STATE_EVERY` in wall mode)."""
    settings: dict[str, object] = {
        f"{s}.ros.clock_mode": mode for s in ("plant", "controller", "trajectory")
    }
    if state_every is None:
        state_every = WALL_STATE_EVERY if mode == "wall" else 1
    settings |= {f"{s}.ros.state_every": state_every for s in ("plant", "controller")}
    if mode == "wall":
        start = (time.time_ns() // 10**9 + 4) * 10**9  # the nodes need ~1-2 s to come up
        settings |= {"plant.ros.start_ns": start, "trajectory.ros.start_ns": start}
    for name in ("plant", "controller"):
        settings[f"{name}.ros.record"] = str((out_dir / f"{name}.npz").resolve())
    if record:
        settings |= {
            "recorder.path": str((out_dir / "run.mcap").resolve()),
            "recorder.ros.clock_mode": mode,
        }
        for node, values in lockstep_recording(mode).items():  # every tick in the log
            settings |= {f"{node}.{key}": value for key, value in values.items()}
    return settings
