"""The node processes of a stack run, shared by both bring-ups (three processes, or the
controller hosting its driver): which nodes, started how (``ros2 run`` with the run's parameter
file, output to ``logs/<name>.log``), watched (a node that died ends the wait, with the tail of
its log), stopped (SIGINT, the plant first and the recorder last; SIGKILL after a grace), and
what a run returns (:class:`UpResult`).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.core.params import Config
from ehs_sim.core.engine import RunResult
from ehs_sim.stack.ament import resolve_executable

__all__ = ["NODES", "UpResult", "launch", "stop_nodes"]

#: (package, executable, node name) in start order: the plant last, so that it finds the others.
NODES = (
    ("ehs_sim", "recorder", "recorder"),
    ("ehs_control", "trajectory", "trajectory"),
    ("ehs_control", "ofnbsmc", "controller"),
    ("ehs_sim", "plant", "plant"),
)

STOP_GRACE_S = 10.0

#: Lockstep: ``ehs up`` gives up on a run whose progress file has shown no new tick for this
#: long [s of wall time]. A lockstep run's results do not depend on the machine's speed, so a
#: run that still advances is followed to its end however slowly (no overall bound unless
#: ``--timeout`` sets one): a 1 s run at 147 ticks/s on a CI machine hit the old 80 s bound.
STALL_S = 60.0
#: How long one start-up step (a node coming up, the arming) may take [s of wall time]
START_S = 120.0

#: The recorder's file until it is closed whole (:func:`ehs_control.ros.bag.incomplete_path`)
INCOMPLETE_MCAP = "run.incomplete.mcap"


@dataclass
class UpResult:
    """What ``ehs up`` leaves: the joined run, its metrics and the nodes' counters."""

    result: RunResult
    metrics: dict[str, Any]
    nodes: dict[str, Any] = field(default_factory=dict)


class StopSignals:
    """SIGINT/SIGTERM/SIGHUP only set :attr:`interrupted` while a bring-up runs (then
    restored)."""

    def __init__(self) -> None:
        self.interrupted = False
        #: why ``ehs up`` stopped following the run (:class:`RunWatch`), None = it did not
        self.gave_up: str | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        def _forward(signum: int, frame: Any) -> None:
            del signum, frame
            self.interrupted = True

        stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        self._previous = {s: signal.signal(s, _forward) for s in stops}
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


def fresh_logs(out_dir: Path) -> None:
    """``out_dir/logs`` made, its old logs removed (but the viewer's of this run)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "logs").mkdir(exist_ok=True)
    for old_log in (out_dir / "logs").glob("*.log"):
        if old_log.name != "view.log":  # the viewer of this run (ehs up --view) is already up
            old_log.unlink()


def exit_check(procs: dict[str, subprocess.Popen], out_dir: Path) -> Callable[[], str]:
    """For :func:`~ehs_sim.stack.operator.call_trigger`: a node that died at start-up ends the
    wait."""

    def check() -> str:
        for name, p in procs.items():
            if p.poll() is not None:
                raise EhsError(failure_text(out_dir, name, p.returncode))
        return ""

    return check


def mark_stopped(result: RunResult, signals: StopSignals) -> None:
    """Say in ``result.stopped_early`` why the run ended early (given up, interrupted)."""
    t_end = float(result.t[-1]) if result.t.size else 0.0
    if signals.gave_up:
        result.stopped_early = f"{signals.gave_up} at t = {t_end:.4f} s"
    elif signals.interrupted:
        result.stopped_early = f"interrupted at t = {t_end:.4f} s"


def default_timeout(mode: str, duration: float) -> float | None:
    """``ehs up``'s overall bound [s of wall time] when ``--timeout`` sets none: wall mode, the
    duration and a minute of start-up; lockstep, none (:data:`STALL_S` ends a stuck run)."""
    return 60.0 + 1.5 * duration if mode == "wall" else None


def start_bound(timeout: float | None) -> float:
    """How long one start-up step may take [s]: :data:`START_S`, or less under ``timeout``."""
    return START_S if timeout is None else min(timeout, START_S)


class RunWatch:
    """When ``ehs up`` stops following a run, and why (:attr:`StopSignals.gave_up`): once
    ``timeout`` [s of wall time] since ``started`` has passed (None = no bound), or, with
    ``stall_s`` set, once the node's progress file ``path`` has shown no new tick for that
    long since :meth:`poll` first ran. Each :meth:`poll` also reports the progress."""

    def __init__(
        self,
        path: Path,
        started: float,
        timeout: float | None,
        stall_s: float | None,
        progress: Callable[[int, int], None] | None = None,
    ) -> None:
        self.path, self.started, self.timeout, self.stall_s = path, started, timeout, stall_s
        self.progress = progress
        self.done: int | None = None
        self.moved: float | None = None  # when ``done`` last grew (monotonic)

    def poll(self) -> str | None:
        """Why to stop following the run now, or None."""
        now = time.monotonic()
        state = read_progress(self.path)
        if state is not None and self.progress is not None:
            self.progress(*state)
        if state is not None and state[0] != self.done:
            self.done, self.moved = state[0], now
        elif self.moved is None:  # the first poll, before any progress
            self.moved = now
        if self.timeout is not None and now - self.started > self.timeout:
            return f"timed out after {self.timeout:.0f} s of wall time"
        if self.stall_s is not None and now - self.moved > self.stall_s:
            return f"stalled: no new tick for {self.stall_s:.0f} s of wall time"
        return None


def watch_run(
    path: Path,
    started: float,
    timeout: float | None,
    mode: str,
    progress: Callable[[int, int], None] | None = None,
) -> RunWatch:
    """The :class:`RunWatch` of an ``ehs up`` run in ``mode``: a stall watch of
    :data:`STALL_S` in lockstep, none in wall mode (its clock moves the run on anyway)."""
    return RunWatch(path, started, timeout, STALL_S if mode == "sim" else None, progress)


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


def read_progress(path: Path) -> tuple[int, int] | None:
    """(done, total) ticks from a node's progress file, None while it is unreadable."""
    try:
        state = json.loads(path.read_text())
        return int(state["done"]), int(state["total"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def failure_text(out_dir: Path, name: str, code: int | None) -> str:
    """That node ``name`` exited with ``code``, and the last lines of its log."""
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
