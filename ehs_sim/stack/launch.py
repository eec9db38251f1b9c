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

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.laws import ESTIMATE_NAMES, N_ESTIMATES
from ehs_control.core.model import active_torque
from ehs_control.core.params import Config
from ehs_control.core.trajectories import trajectory_from_config
from ehs_control.ros.contract import DRIVER_STATES, FASTDDS_PROFILE, sim_time_args
from ehs_control.ros.record import load_record
from ehs_sim.core.engine import RunResult
from ehs_sim.core.plant import Plant
from ehs_sim.core.verdict import stack_evidence

__all__ = [
    "NODES",
    "UpResult",
    "collect",
    "launch",
    "node_settings",
    "resolve_executable",
    "stop_nodes",
    "up",
]

#: (package, executable, node name) in start order: the plant last, so that it finds the others.
NODES = (
    ("ehs_sim", "recorder", "recorder"),
    ("ehs_control", "trajectory", "trajectory"),
    ("ehs_control", "ofnbsmc", "controller"),
    ("ehs_sim", "plant", "plant"),
)
STOP_GRACE_S = 10.0
#: The recorder's file until it is closed whole (:func:`ehs_control.ros.bag.incomplete_path`)
INCOMPLETE_MCAP = "run.incomplete.mcap"


def ament_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: os.environ) with this interpreter's prefix on AMENT_PREFIX_PATH,
    loopback-only discovery and the stack's Fast DDS profile, unless they are set."""
    env = dict(os.environ if env is None else env)
    paths = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in paths:
        paths.append(sys.prefix)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(paths)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if FASTDDS_PROFILE.exists():
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    return env


def resolve_executable(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>`` via the ament index, as ``ros2 run`` does."""
    os.environ.update({"AMENT_PREFIX_PATH": ament_env()["AMENT_PREFIX_PATH"]})
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as err:
        raise EhsError(
            f"package {package!r} is not in the ament index ({os.environ['AMENT_PREFIX_PATH']}); "
            "install the project with 'pip install .' (editable installs drop the index markers)"
        ) from err
    path = prefix / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise EhsError(f"{path} is missing or not executable")
    return path


@dataclass
class UpResult:
    """What ``ehs up`` leaves: the joined run, its metrics and the nodes' counters."""

    result: RunResult
    metrics: dict[str, Any]
    nodes: dict[str, Any] = field(default_factory=dict)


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

    ``timeout`` [s of wall time] bounds the whole run (default: generous for the duration);
    on timeout the nodes are stopped and what they recorded is still reported.
    """
    from ehs_sim.output.writers import write_run

    if view_port is not None:
        _fresh_logs(out_dir)
        (out_dir / "logs" / "view.log").unlink(missing_ok=True)
        viewer = start_viewer(view_port, namespace, out_dir, ament_env(env))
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
    _fresh_logs(out_dir)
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
        timeout = 60.0 + duration * (1.5 if mode == "wall" else 20.0)
    procs: dict[str, subprocess.Popen] = {}
    started = time.monotonic()
    with _Signals() as signals:
        try:
            _run_stack(
                procs, params, out_dir, env, record, timeout, started, signals, progress,
                namespace, mode, operator_auth(config, "plant"),
            )  # fmt: skip
        finally:
            stop_nodes(procs)
            shutil.rmtree(key_dir, ignore_errors=True)
    timed_out = signals.timed_out
    result, nodes = collect(config, out_dir, mode)
    _mark_stopped(result, timed_out, signals.interrupted, timeout)
    result.wall_time_s = time.monotonic() - started
    whole = nodes["plant_complete"] and not (timed_out or signals.interrupted)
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
    timeout: float,
    started: float,
    signals: _Signals,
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
    alive = _exited(procs, out_dir)
    first = ("recorder", "controller") if mode == "wall" else tuple(n for _, _, n in NODES)
    for package, exe, name in NODES:
        if name in first and (name != "recorder" or record):
            procs[name] = launch(package, exe, name, params, out_dir, env, extra)
    if mode == "wall":
        start = wall_start_ns(out_dir / "logs" / "controller.log", alive, timeout)
        for package, exe, name in NODES:
            if name not in first:
                at = ("-p", f"ros.start_ns:={start}")
                procs[name] = launch(package, exe, name, params, out_dir, env, (*extra, *at))
    plant = procs["plant"]
    # the plant starts disarmed (lockstep: it holds tick 0); arm it as an operator would
    ok, message = call_trigger(
        "plant/arm", timeout=min(timeout, 120.0), alive=alive, namespace=namespace,
        **(auth or {}),
    )  # fmt: skip
    if not ok:
        raise EhsError(f"the plant refused to arm: {message}")
    while plant.poll() is None:
        if signals.interrupted or time.monotonic() - started > timeout:
            break
        for name, p in procs.items():
            if name != "plant" and p.poll() is not None:
                raise EhsError(_failure(out_dir, name, p.returncode))
        if progress is not None:
            _report_progress(out_dir / "plant.progress", progress)
        time.sleep(0.1)
    signals.timed_out = plant.poll() is None and not signals.interrupted
    stop_nodes(procs)
    if plant.returncode not in (0, None, -signal.SIGINT) and not (out_dir / "plant.npz").exists():
        raise EhsError(_failure(out_dir, "plant", plant.returncode))


#: ``ehs up --mode wall``: the common start is at least this far [s] ahead of the moment the
#: controller is up, and at least twice as long as the controller took to come up
WALL_START_LEAD_S = 4.0


def wall_start_ns(controller_log: Path, alive: Callable[[], str], timeout: float) -> int:
    """The plant's and the reference's common start [ns, system clock, a whole second]: once
    the controller waits for its reference (its log says so), ``max(WALL_START_LEAD_S, 2 x its
    start-up time)`` ahead: plant and trajectory node take about as long to come up as it did.
    ``alive()`` raises if a node died meanwhile."""
    t0 = time.monotonic()
    deadline = t0 + min(timeout, 120.0)
    while "waiting for the reference" not in (
        controller_log.read_text() if controller_log.exists() else ""
    ):
        alive()
        if time.monotonic() > deadline:
            raise EhsError(f"the controller did not come up within {deadline - t0:.0f} s")
        time.sleep(0.05)
    lead = max(WALL_START_LEAD_S, 2.0 * (time.monotonic() - t0))
    return (time.time_ns() // 10**9 + math.ceil(lead) + 1) * 10**9


class _Signals:
    """SIGINT/SIGTERM/SIGHUP only set :attr:`interrupted` while a bring-up runs (then
    restored)."""

    def __init__(self) -> None:
        self.interrupted = False
        self.timed_out = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        def _forward(signum: int, frame: Any) -> None:
            del signum, frame
            self.interrupted = True

        stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        self._previous = {s: signal.signal(s, _forward) for s in stops}
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


def _fresh_logs(out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "logs").mkdir(exist_ok=True)
    for old_log in (out_dir / "logs").glob("*.log"):
        if old_log.name != "view.log":  # the viewer of this run (ehs up --view) is already up
            old_log.unlink()


def _exited(procs: dict[str, subprocess.Popen], out_dir: Path) -> Callable[[], str]:
    """For :func:`~ehs_sim.stack.operator.call_trigger`: a node that died at start-up ends the
    wait."""

    def check() -> str:
        for name, p in procs.items():
            if p.poll() is not None:
                raise EhsError(_failure(out_dir, name, p.returncode))
        return ""

    return check


def _mark_stopped(result: RunResult, timed_out: bool, interrupted: bool, timeout: float) -> None:
    t_end = float(result.t[-1]) if result.t.size else 0.0
    if timed_out:
        result.stopped_early = f"timed out after {timeout:.0f} s of wall time at t = {t_end:.4f} s"
    elif interrupted:
        result.stopped_early = f"interrupted at t = {t_end:.4f} s"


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
        if mode == "sim":  # every tick in the log: hold tick 0 until the recorder listens,
            # run at most recorder_window ticks ahead of it, over reliable streams
            settings |= {
                "plant.ros.wait_for_recorders": 1,
                "controller.ros.wait_for_recorders": 1,
                "recorder.reliable_streams": True,
            }
    return settings


def operator_auth(config: Config, section: str) -> dict[str, Any]:
    """How the operator signs its requests to the node of ``section`` (the run's key, or
    unsigned if the node runs with ``auth.insecure``): keyword arguments of
    :func:`~ehs_sim.stack.operator.call_trigger` and :class:`~ehs_sim.stack.operator.Operator`."""
    cfg = config[section]
    return {"key_file": str(cfg["auth.key_file"]), "insecure": bool(cfg["auth.insecure"])}


def run_key_settings(config: Config, key_dir: Path) -> dict[str, object]:
    """A fresh key for this run's actuator streams (:func:`ehs_control.ros.auth.create_key`
    in ``key_dir``), passed to the plant and the controller by ``auth.key_file``; a key file
    the configuration names already is kept (a deployment's own)."""
    from ehs_control.ros.auth import create_key

    names = [s for s in ("plant", "controller") if not config[s]["auth.key_file"]]
    if not names:
        return {}
    key = str(create_key(key_dir / "stack.key"))
    return {f"{s}.auth.key_file": key for s in names}


def start_viewer(port: int, namespace: str, out_dir: Path, env: dict[str, str]) -> subprocess.Popen:
    """``ehs view`` as a process of the run (output to ``out_dir/logs/view.log``)."""
    code = "import sys; del sys.path[0]; from ehs_sim.cli.main import main; sys.exit(main())"
    cmd = [sys.executable, "-c", code, "view", "--port", str(port), "--namespace", namespace]
    with (out_dir / "logs" / "view.log").open("a") as log:
        return subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )


def namespace_args(namespace: str) -> tuple[str, ...]:
    """The node arguments that put a node into ``namespace`` (none for the root)."""
    return () if namespace in ("", "/") else ("-r", f"__ns:={namespace}")


def launch(
    package: str,
    exe: str,
    name: str,
    params: Path,
    out_dir: Path,
    env: dict[str, str],
    extra: tuple[str, ...] = (),
    log_name: str | None = None,
) -> subprocess.Popen:
    """Start ``ros2 run package exe --ros-args --params-file params [extra]`` in its own
    session, output to ``out_dir/logs/<log_name or name>.log`` (appended)."""
    cmd = [str(resolve_executable(package, exe)), "--ros-args", "--params-file", str(params)]
    with (out_dir / "logs" / f"{log_name or name}.log").open("a") as log:
        return subprocess.Popen(
            [*cmd, *extra], stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )


def _report_progress(path: Path, progress: Callable[[int, int], None]) -> None:
    try:
        state = json.loads(path.read_text())
        progress(int(state["done"]), int(state["total"]))
    except (OSError, ValueError, KeyError):
        pass


def _failure(out_dir: Path, name: str, code: int | None) -> str:
    log = out_dir / "logs" / f"{name}.log"
    tail = log.read_text().strip().splitlines()[-5:] if log.exists() else []
    lines = "\n  ".join(tail)
    return f"node {name} exited with code {code}; last lines of {log}:\n  {lines}"


def stop_nodes(procs: dict[str, subprocess.Popen]) -> None:
    """SIGINT the plant first, the recorder last; SIGKILL whatever outlives the grace period."""
    order = sorted(procs, key=lambda n: (n != "plant", n == "recorder"))
    for name in order:
        p = procs[name]
        if name == "recorder":  # after the others have sent their last messages
            for other in order[:-1]:
                _wait(procs[other], STOP_GRACE_S)
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            if name == "plant":
                _wait(p, STOP_GRACE_S)
    killed = False
    for name in order:
        if not _wait(procs[name], STOP_GRACE_S):
            procs[name].kill()
            procs[name].wait()
            killed = True
    if killed:  # SIGKILL leaves Fast DDS shared-memory segments behind
        fastdds = Path(sys.prefix) / "bin" / "fastdds"
        if fastdds.exists():
            subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False)


def _wait(p: subprocess.Popen, seconds: float) -> bool:
    try:
        p.wait(timeout=seconds)
        return True
    except subprocess.TimeoutExpired:
        return False


def collect(config: Config, out_dir: Path, mode: str) -> tuple[RunResult, dict[str, Any]]:
    """Join ``plant.npz`` and ``controller.npz`` by tick into a :class:`RunResult`.

    Lockstep: both records hold the same ticks; the reference and the estimates come from the
    controller's record. Wall clock: the plant's ticks are the time base; the reference is
    evaluated at the plant's stamps and the controller's estimates are held (ZOH) between its
    ticks.
    """
    try:
        p, pmeta = load_record(out_dir / "plant.npz")
    except (OSError, ValueError, KeyError) as err:
        raise EhsError(f"no usable plant record in {out_dir}: {err}") from err
    try:
        c, cmeta = load_record(out_dir / "controller.npz")
    except (OSError, ValueError, KeyError):
        c, cmeta = None, {}
    plant = Plant(config["plant"])
    n = p["tick"].size
    if n == 0:
        raise EhsError(
            f"the plant in {out_dir} ran no tick (was it ever armed? see {out_dir}/logs/plant.log)"
        )
    k = p["tick"].astype(np.int64)
    t = k * plant.period
    x = np.column_stack([p[f] for f in ("phi", "w", "p1", "p2")])
    traj = trajectory_from_config(config["trajectory"])
    est = np.full((n, N_ESTIMATES), np.nan)
    nodes = {"plant": pmeta.get("counters", {}), "controller": cmeta.get("counters", {})}
    nodes["plant_complete"] = bool(pmeta.get("complete", False))  # ran its ticks, or stopped
    if mode == "sim" and c is not None:
        index = {int(tick): i for i, tick in enumerate(c["tick"].astype(np.int64))}
        rows = np.array([index.get(int(tick), -1) for tick in k])
        missing = int(np.sum(rows < 0))
        nodes["unmatched_ticks"] = missing
        ref = np.full((n, 4), np.nan)
        ok = rows >= 0
        ref[ok] = np.column_stack([c[f] for f in ("yd", "yd_dot", "yd_ddot", "yd_dddot")])[rows[ok]]
        est[ok] = np.column_stack([c[f] for f in ESTIMATE_NAMES])[rows[ok]]
    else:
        start = cmeta.get("reference_start_ns") or (int(p["stamp_ns"][0]) if n else 0)
        ref = traj.sample((p["stamp_ns"] - start) / 1e9) if n else np.zeros((0, 4))
        if c is not None and c["tick"].size:
            j = np.searchsorted(c["stamp_ns"], p["stamp_ns"], side="right") - 1
            ok = j >= 0
            est[ok] = np.column_stack([c[f] for f in ESTIMATE_NAMES])[j[ok]]
    windows = plant.scenario.windows(
        float(config["run"]["duration"]), config["run"]["metrics.transient"]
    )
    result = RunResult(
        law=config["controller"]["law"],
        trajectory=traj.describe() | {"kind": config["trajectory"]["kind"]},
        t=t,
        x=x,
        y_meas=p["y_meas"],
        ref=ref,
        u=p["u"],
        est=est,
        ct=p["ct"],
        tau_load=p["tau_load"],
        x3=active_torque(x[:, 2], x[:, 3], plant.pp),
        windows=windows,
        config=config,
        stopped_early=pmeta.get("stopped_early"),
        wall_time_s=float(pmeta.get("wall_time_s", 0.0)),
    )
    result.loop = stack_evidence(
        mode, p, c, nodes["plant"], nodes["controller"], DRIVER_STATES.index("armed"),
        round(plant.period * 1e9),
    )  # fmt: skip
    if not pmeta.get("complete", False) and result.stopped_early is None:
        result.stopped_early = f"the plant stopped after {n} of {pmeta.get('n_ticks')} ticks"
    wall = float(pmeta.get("loop_wall_s", 0.0))
    nodes["ticks_per_s"] = (n - 1) / wall if wall > 0 and n > 1 else 0.0
    nodes["real_time_factor"] = nodes["ticks_per_s"] * plant.period
    return result, nodes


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
    from ehs_sim.log.reader import read_log
    from ehs_sim.log.run_log import result_from_log
    from ehs_sim.output.writers import write_run
    from ehs_sim.stack.operator import call_trigger

    _fresh_logs(out_dir)
    log_path = out_dir / "run.mcap"
    progress_path = log_path.with_suffix(".progress")
    for stale in (log_path, out_dir / INCOMPLETE_MCAP, progress_path):
        stale.unlink(missing_ok=True)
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
    key_dir = Path(tempfile.mkdtemp(prefix="ehs-key-"))  # the run's key (removed after it)
    config = config.replace(settings)
    config = config.replace(run_key_settings(config, key_dir))
    auth = operator_auth(config, "controller")
    params = out_dir / "params.yaml"
    params.write_text(config.to_ros_yaml(namespace=namespace))
    env = ament_env(env)
    env["PYTHONUNBUFFERED"] = "1"
    duration = float(config["run"]["duration"])
    if timeout is None:
        timeout = 60.0 + duration * (1.5 if mode == "wall" else 5.0)
    procs: dict[str, subprocess.Popen] = {}
    started = time.monotonic()
    with _Signals() as signals:
        try:
            if drive_port:
                procs["drive-sim"] = _start_drive_sim(drive_port, params, out_dir, env)
            # the controller first: in wall mode the trajectory node's reference starts a set
            # time after it is published, which must find the controller waiting for it (a
            # loop begun after the reference's start follows it from mid-way: C4 swung 15-37
            # degrees then)
            for package, exe, name in (NODES[2], NODES[1]):  # controller, trajectory
                extra = (*namespace_args(namespace), *sim_time_args(mode, namespace))
                procs[name] = launch(package, exe, name, params, out_dir, env, extra)
                if name == "controller" and mode == "wall":  # up: "not running yet" (no reference)
                    call_trigger(
                        "controller/arm", timeout=min(timeout, 120.0),
                        alive=_exited(procs, out_dir), namespace=namespace, **auth,
                    )  # fmt: skip
            ctl = procs["controller"]
            alive = _exited(procs, out_dir)
            wait = min(timeout, 120.0)
            deadline = time.monotonic() + wait
            while True:  # the loop exists once the reference has come: arm it then
                ok, message = call_trigger(
                    "controller/arm", timeout=wait, alive=alive, namespace=namespace, **auth
                )
                if ok or "not running yet" not in message or time.monotonic() > deadline:
                    break
                time.sleep(0.1)
            if not ok:
                raise EhsError(f"the in-process driver refused to arm: {message}")
            while ctl.poll() is None:
                if signals.interrupted or time.monotonic() - started > timeout:
                    signals.timed_out = not signals.interrupted
                    break
                if procs["trajectory"].poll() not in (None, 0):
                    raise EhsError(_failure(out_dir, "trajectory", procs["trajectory"].returncode))
                if progress is not None:
                    _report_progress(progress_path, progress)
                time.sleep(0.1)
        finally:
            order = {"controller": procs.get("controller"), "trajectory": procs.get("trajectory")}
            stop_nodes({k: v for k, v in order.items() if v is not None})
            if "drive-sim" in procs:  # after the driver has let go of the drive
                stop_nodes({"drive-sim": procs["drive-sim"]})
            shutil.rmtree(key_dir, ignore_errors=True)
    if not log_path.exists():
        raise EhsError(_failure(out_dir, "controller", procs["controller"].returncode))
    data = read_log(log_path)
    whole = data.complete and not (signals.timed_out or signals.interrupted)
    result, info = result_from_log(data)
    meta = data.metadata.get("ehs_executive", {})
    nodes = _executive_counters(meta, info, float(config["plant"]["period"]))
    if meta.get("stopped_early"):
        result.stopped_early = meta["stopped_early"]
    _mark_stopped(result, signals.timed_out, signals.interrupted, timeout)
    result.wall_time_s = time.monotonic() - started
    metrics = write_run(
        result, out_dir, every=every, plots=plots, extra={"ros": nodes}, complete=whole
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
            raise EhsError(_failure(out_dir, "drive-sim", proc.returncode))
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
