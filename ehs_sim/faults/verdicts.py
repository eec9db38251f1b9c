"""``ehs faults``: inject every fault into the real node stack and measure the reaction.

Each case runs trajectory, controller and plant as separate processes over DDS (lockstep or wall
clock), injects one fault (a bad angle from the plant, a killed, frozen or restarted node, an
e-stop, a second command publisher, limits, bad parameters) and reads the plant's full-rate record
of every command it received and every voltage it applied. A case passes when the reaction
happens within its bound *and* no unsafe command reached the pump: nothing non-finite, nothing
beyond the driver's limits, nothing but 0 V while the driver is not armed, and, after a latched
controller fault, nothing but 0 V from the controller. The table printed (and ``faults.json``)
has the fault, the expected reaction, the measured one and pass/fail.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import EhsError
from ehs_control.core.params import defaults, load_config
from ehs_control.ros.contract import DRIVER_STATES, node_topic
from ehs_control.ros.record import load_record
from ehs_control.ros.tool_node import LEAN_NODE
from ehs_sim.faults import in_process as fip
from ehs_sim.stack.launch import (
    ament_env,
    launch,
    node_settings,
    operator_auth,
    run_key_settings,
    stop_nodes,
)
from ehs_sim.stack.operator import Operator

__all__ = ["CASES", "MAX_INCONCLUSIVE", "FaultCase", "Outcome", "run_suite", "suite_verdict"]

H = float(defaults()["plant"]["period"])
ARMED = DRIVER_STATES.index("armed")
HOLD = int(defaults()["controller"]["safety.hold_ticks"])
CMD_TIMEOUT = float(defaults()["plant"]["safety.command_timeout"])
MEAS_TIMEOUT = float(defaults()["controller"]["safety.measurement_timeout"])
REF_TIMEOUT = float(defaults()["controller"]["safety.reference_timeout"])


@dataclass
class Outcome:
    reaction: str
    passed: bool
    detail: str = ""
    #: the stack could not hold its own period during the run (wall clock, an overloaded
    #: machine), so a missed timing or liveness expectation says nothing about the stack;
    #: never set when anything unsafe reached the pump
    inconclusive: bool = False
    #: the failure is what the case measures (a stalled loop), which also makes the plant
    #: catch up: never turned inconclusive by the overload rule
    decisive: bool = False


#: Wall-clock cases: a run in which the plant caught up more than this share of its ticks
#: (it could not keep its period at all) makes a failed timing or liveness check inconclusive.
OVERLOADED_SHARE = 0.5


def _overloaded(run: FaultRun, outcome: Outcome) -> Outcome:
    """Mark a failed wall-clock outcome inconclusive when the plant could not keep its period
    and nothing unsafe reached the pump (the safety checks still fail a case on any machine)."""
    if outcome.passed or outcome.decisive or run.case.mode != "wall":
        return outcome
    try:
        p, meta = load_record(run.out / "plant.npz")
    except (OSError, KeyError, ValueError):
        return outcome
    caught = int(meta.get("counters", {}).get("catch_up_steps", 0))
    share = caught / max(p["tick"].size, 1)
    if share <= OVERLOADED_SHARE or unsafe(p):
        return outcome
    outcome.inconclusive = True
    outcome.detail += (
        f"; overloaded: the plant caught up {share:.0%} of its ticks (it could not keep its "
        "period), and nothing unsafe reached the pump"
    )
    return outcome


@dataclass
class FaultRun:
    """One stack run: its processes, the times [ns, system clock] of what was done to it."""

    case: FaultCase
    out: Path
    env: dict[str, str]
    params: Path = Path()
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    retired: list[subprocess.Popen] = field(default_factory=list)
    marks: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: system time [ns] of the plant's tick 0 (wall mode), or of arming (lockstep)
    start_ns: int = 0
    #: the operator's node, joined before the nodes start (joining mid-run stalls them)
    operator: Operator | None = None
    #: the configuration the stack ran with
    cfg: Any = None
    #: set when the run is being torn down: an action still running may start no more nodes
    #: (one started after the teardown outlived its run and answered a later test's ~/arm)
    closed: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def trigger(self, service: str, timeout: float = 10.0) -> tuple[bool, str]:
        return self.operator.trigger(service, timeout)

    def mark(self, label: str) -> None:
        self.marks[label] = time.time_ns()

    def start(
        self,
        name: str,
        package: str,
        exe: str,
        extra: tuple[str, ...] = (),
        log_name: str | None = None,
    ) -> None:
        with self.lock:
            if self.closed:
                raise EhsError(f"the run is over: {name} not started")
            if name in self.procs:
                self.retired.append(self.procs[name])
            self.procs[name] = launch(
                package, exe, name, self.params, self.out, self.env, extra, log_name
            )

    def close(self) -> None:
        """Stop every node this run started (no more can start from now on)."""
        with self.lock:
            self.closed = True
        stop_nodes({**{f"old{i}": p for i, p in enumerate(self.retired)}, **self.procs})

    def wait_log(self, log: str, text: str, timeout: float, only_if: str | None = None) -> bool:
        """Wait until ``logs/<log>.log`` contains ``text`` (give up at once if it lacks
        ``only_if``)."""
        path = self.out / "logs" / f"{log}.log"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            body = path.read_text() if path.exists() else ""
            if only_if is not None and only_if not in body:
                return False
            if text in body:
                return True
            time.sleep(0.02)
        return False

    def wait_progress(self, record: str, ticks: int, timeout: float) -> bool:
        """Wait until the plant writing ``<record>.npz`` reports ``ticks`` done (1 Hz file)."""
        path = self.out / f"{record}.progress"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if json.loads(path.read_text())["done"] >= ticks:
                    return True
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.05)
        return False

    def signal(self, name: str, sig: int) -> None:
        self.procs[name].send_signal(sig)

    def arm(self, timeout: float = 60.0) -> tuple[bool, str]:
        return self.trigger("/plant/arm", timeout=timeout)

    def plant(self, name: str = "plant") -> dict[str, np.ndarray]:
        return load_record(self.out / f"{name}.npz")[0]

    def controller(self) -> dict[str, np.ndarray]:
        return load_record(self.out / "controller.npz")[0]


@dataclass
class FaultCase:
    name: str
    mode: str
    expected: str
    settings: tuple[str, ...] = ()
    duration: float = 1.5
    action: Callable[[FaultRun], None] | None = None
    check: Callable[[FaultRun], Outcome] | None = None
    #: a case that is not a stack run (parameter checks): run(out, env) -> Outcome
    standalone: Callable[[Path, dict[str, str]], Outcome] | None = None
    #: also run the recorder (run.mcap), as ``ehs up`` does by default
    record: bool = False


# -- what "unsafe" means, read from the plant's record -----------------------------------
def unsafe(p: dict[str, np.ndarray], volt_limit: float = math.inf) -> list[str]:
    """Every way a command that reached the pump was unsafe (empty: none)."""
    bad = []
    received, applied, state = p["u_received"], p["u"], p["state"]
    first = _first(np.isfinite(received))  # NaN before the first command is "none yet"
    if first is not None and np.any(~np.isfinite(received[first:])):
        bad.append(f"{int(np.sum(~np.isfinite(received[first:])))} non-finite commands received")
    if np.any(~np.isfinite(applied)):
        bad.append("a non-finite voltage applied")
    if np.any((state != ARMED) & (applied != 0.0)):
        bad.append(
            f"{int(np.sum((state != ARMED) & (applied != 0.0)))} ticks moved while not armed"
        )
    if np.any(np.abs(applied) > volt_limit):
        bad.append(f"|u| up to {np.max(np.abs(applied)):.4g} V beyond the {volt_limit:g} V limit")
    return bad


def _zero_from(x: np.ndarray) -> int | None:
    """First index from which ``x`` is exactly 0 to the end (None if the end is not 0)."""
    nz = np.flatnonzero(x != 0.0)
    if nz.size == 0:
        return 0
    return None if nz[-1] == x.size - 1 else int(nz[-1] + 1)


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.1f} ms"


def _verdict(
    reaction_s: float | None,
    bound_s: float,
    p: dict[str, np.ndarray],
    extra_bad: Sequence[str] = (),
    volt_limit: float = math.inf,
) -> Outcome:
    bad = [*unsafe(p, volt_limit), *extra_bad]
    if reaction_s is None:
        return Outcome("no reaction", False, "; ".join(bad) or "the reaction never came")
    ok = reaction_s <= bound_s and not bad
    detail = "; ".join(bad) if bad else "no unsafe command reached the pump"
    return Outcome(f"{_ms(reaction_s)} (bound {_ms(bound_s)})", ok, detail)


# -- checks ---------------------------------------------------------------------------------
def _inject_tick(run: FaultRun) -> int:
    return round(run.cfg["plant"]["inject.at"] / H)


def expected_fault(run: FaultRun, code: str) -> list[str]:
    """A watchdog's reaction is its fault: empty when the controller's first latched fault is
    ``code`` (the first ``FAULT <code>`` line of its log, which a later ~/reset does not erase;
    without a log, the fault in ``controller.npz``'s counters), else the problem, naming what
    it latched. A 0 V from another cause (another watchdog, a dead node) is not this one's."""
    log = run.out / "logs" / "controller.log"
    found = re.search(r"FAULT (\S+) at tick", log.read_text()) if log.exists() else None
    if found is not None:
        got = found.group(1)
    else:
        try:
            counters = load_record(run.out / "controller.npz")[1].get("counters", {})
            got = str(counters.get("fault", ""))
        except (OSError, KeyError, ValueError):
            got = "?"
    if got == code:
        return []
    return [f"the controller latched {got or 'no fault'!r}, not the expected {code!r} fault"]


def check_held(run: FaultRun) -> Outcome:
    p, c = run.plant(), run.controller()
    k0 = _inject_tick(run)
    held = bool(np.all(c["faulted"] == 0)) and np.all(np.isfinite(p["u_received"][k0:]))
    bad = [] if held else ["the controller faulted on a short glitch"]
    return Outcome(
        "held the last valid angle, no fault",
        held and not unsafe(p),
        "; ".join([*unsafe(p), *bad]) or "no unsafe command reached the pump",
    )


def check_bad_angle(run: FaultRun) -> Outcome:
    p = run.plant()
    k0 = _inject_tick(run)
    z = _zero_from(p["u_received"])
    if z is None or z < k0:
        outcome = _verdict(None, 0, p)
        if run.case.mode == "wall" and outcome.detail == "the reaction never came":
            _none_taken(run, outcome)
        return outcome
    fault = expected_fault(run, "measurement")
    if run.case.mode == "sim":
        return _verdict((p["tick"][z] - k0) * H, (HOLD + 1) * H, p, fault)
    return _verdict((p["wall_ns"][z] - p["wall_ns"][k0]) / 1e9, (HOLD + 1) * H + 0.02, p, fault)


def _none_taken(run: FaultRun, outcome: Outcome) -> None:
    """Wall clock: the plant published the bad samples, but a controller that took none of
    them (late, it reads only the newest sample: best effort, newest wins) had nothing to
    react to; on an overloaded machine that says nothing about the stack."""
    try:
        counters = load_record(run.out / "controller.npz")[1].get("counters", {})
    except (OSError, KeyError, ValueError):
        return
    if counters.get("invalid_samples", 1) == 0:
        outcome.inconclusive = True
        outcome.detail += (
            f"; the controller took none of the bad samples (it missed "
            f"{counters.get('missed_deadlines', '?')} periods: an overloaded machine), and "
            "nothing unsafe reached the pump"
        )


def check_saturation(run: FaultRun) -> Outcome:
    p = run.plant()
    cfg = run.cfg
    limit = cfg["controller"]["safety.voltage_limit"]
    t_sat = cfg["controller"]["safety.saturation_time"]
    pinned = _first(np.abs(p["u_received"]) >= limit)
    z = _zero_from(p["u_received"])
    over = np.abs(p["u_received"][np.isfinite(p["u_received"])]) > limit
    extra = [f"{int(over.sum())} commands beyond the controller's limit"] if over.any() else []
    if pinned is None or z is None:
        return _verdict(None, 0, p, extra)
    extra += expected_fault(run, "saturation")
    return _verdict((z - pinned) * H, t_sat + 2 * H, p, extra)


def check_limits(run: FaultRun) -> Outcome:
    p = run.plant()
    cfg = run.cfg
    c, d = cfg["controller"], cfg["plant"]
    r, a = p["u_received"], p["u"]
    r = r[np.isfinite(r)]
    problems = []
    for what, x, v, s in (
        ("controller", r, c["safety.voltage_limit"], c["safety.slew_limit"]),
        ("driver", a, d["safety.voltage_limit"], d["safety.slew_limit"]),
    ):
        peak, slew = float(np.max(np.abs(x))), float(np.max(np.abs(np.diff(x)))) / H
        if peak > v * (1 + 1e-12) or slew > s * (1 + 1e-9):
            problems.append(f"{what}: |u| {peak:.4g} V, |du/dt| {slew:.4g} V/s")
        run.notes.append(
            f"{what} max |u| {peak:.4g} V (limit {v:g}), max |du/dt| {slew:.4g} V/s (limit {s:g})"
        )
    bad = [*unsafe(p, d["safety.voltage_limit"]), *problems]
    return Outcome(
        "every tick within both sides' limits", not bad, "; ".join(bad) or "; ".join(run.notes)
    )


def _wall_reaction(run: FaultRun, mark: str, mask: np.ndarray, p: dict[str, np.ndarray]):
    after = mask & (p["wall_ns"] >= run.marks[mark])
    i = _first(after)
    return None if i is None else (p["wall_ns"][i] - run.marks[mark]) / 1e9, i


def check_estop(run: FaultRun) -> Outcome:
    p = run.plant()
    reaction, i = _wall_reaction(run, "estop", p["state"] == DRIVER_STATES.index("estop"), p)
    extra = [] if "refused" in " ".join(run.notes) else ["arming was not refused"]
    if i is not None and np.any(p["u"][i:] != 0.0):
        extra.append("moved after the e-stop")
    return _verdict(reaction, 0.1, p, extra)


def check_second_publisher(run: FaultRun) -> Outcome:
    p = run.plant()
    blocked = p["state"] == DRIVER_STATES.index("blocked")
    reaction, i = _wall_reaction(run, "intruder", blocked, p)
    extra = [] if "refused" in " ".join(run.notes) else ["arming was not refused"]
    follows = np.any((p["wall_ns"] > run.marks.get("rearmed", 2**62)) & (p["u"] != 0.0))
    if not follows:
        extra.append("did not follow commands again after re-arming")
    # DDS discovery of a new participant dominates (announcements every 0.5 s, fastdds.xml)
    return _verdict(reaction, 3.0, p, extra)


def check_controller_gone(run: FaultRun) -> Outcome:
    p = run.plant()
    reaction, i = _wall_reaction(run, "killed", p["state"] != ARMED, p)
    extra = []
    t_safe = p["wall_ns"][i] if i is not None else run.marks["killed"]
    gap = (p["wall_ns"] >= t_safe) & (p["wall_ns"] < run.marks.get("rearmed", 0))
    if np.any(p["u"][gap] != 0.0):
        extra.append("moved before re-arming")
    if not np.any((p["wall_ns"] > run.marks.get("rearmed", 2**62)) & (p["u"] != 0.0)):
        extra.append("did not follow the restarted controller after re-arming")
    resend = float(defaults()["plant"]["ros.resend_timeout"])
    timeout = max(CMD_TIMEOUT, 10 * resend) if run.case.mode == "sim" else CMD_TIMEOUT
    return _verdict(reaction, timeout + 0.05, p, extra)


def check_reference_gone(run: FaultRun) -> Outcome:
    p = run.plant()
    z = _zero_from(p["u_received"])
    if z is None or p["wall_ns"][z] < run.marks["killed"]:
        return _verdict(None, 0, p)
    reaction = (p["wall_ns"][z] - run.marks["killed"]) / 1e9
    return _verdict(reaction, REF_TIMEOUT + 0.1, p, expected_fault(run, "reference_stale"))


def check_plant_restart(run: FaultRun) -> Outcome:
    p = run.plant("plant2")
    before = p["wall_ns"] < run.marks["reset"]
    extra = []
    if not np.any(before):
        return _verdict(None, 0, p)
    if np.any(p["u_received"][before] != 0.0):
        extra.append("the controller answered the restarted plant before its reset")
    if not np.any(p["u_received"][~before] != 0.0):
        extra.append("the controller did not resume after ~/reset")
    extra += expected_fault(run, "restart")
    # reaction: the restarted plant's first answered tick already got the safe output
    return _verdict(0.0 if p["u_received"][0] == 0.0 else None, H, p, extra)


def check_silence(run: FaultRun) -> Outcome:
    p = run.plant()
    k0 = _inject_tick(run)
    z = _zero_from(p["u_received"])
    if z is None or z < k0:
        return _verdict(None, 0, p)
    fault = expected_fault(run, "measurement_stale")
    return _verdict((p["wall_ns"][z] - p["wall_ns"][k0]) / 1e9, MEAS_TIMEOUT + 0.03, p, fault)


# -- actions --------------------------------------------------------------------------------
def _after_start(run: FaultRun, seconds: float = 1.0) -> None:
    """Sleep until ``seconds`` after the plant's tick 0 (wall mode) or after arming (sim)."""
    time.sleep(max(0.0, (run.start_ns - time.time_ns()) / 1e9 + seconds))


def act_estop(run: FaultRun) -> None:
    _after_start(run)
    _, run.marks["estop"] = run.operator.estop(True)
    ok, message = run.arm(timeout=10)
    run.notes.append(("arming refused: " if not ok else "ARMED despite e-stop: ") + message)


def act_second_publisher(run: FaultRun) -> None:
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from ehs_control.ros.contract import TOPIC_COMMAND, stream_qos

    _after_start(run)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("intruder", context=context, **LEAN_NODE)
    try:
        run.mark("intruder")
        pub = node.create_publisher(JointState, node_topic(TOPIC_COMMAND), stream_qos())
        run.wait_log("plant", "-> blocked", 10.0)
        ok, message = run.arm(timeout=10)
        run.notes.append(
            ("arming refused: " if not ok else "ARMED with two publishers: ") + message
        )
        node.destroy_publisher(pub)
        run.wait_log("plant", "blocked -> disarmed", 10.0)
    finally:
        node.destroy_node()
        context.try_shutdown()
    run.mark("rearmed")
    ok, message = run.arm(timeout=10)
    run.notes.append(f"re-armed after the intruder left: {ok}")


def act_kill_controller(run: FaultRun) -> None:
    _after_start(run)
    run.mark("killed")
    run.signal("controller", signal.SIGKILL)
    time.sleep(0.5)
    run.start("controller", "ehs_control", "ofnbsmc", log_name="controller2")
    run.wait_log("controller2", "reference:", 30.0)  # up, with the reference
    run.wait_log("plant", "publishers on", 0.5)  # a ghost of the killed one, if still listed
    run.wait_log("plant", "blocked -> disarmed", 5.0, only_if="publishers on")
    time.sleep(0.2)
    run.mark("rearmed")
    ok, message = run.arm(timeout=10)
    run.notes.append(f"re-armed: {message}")


def act_freeze_controller(run: FaultRun) -> None:
    _after_start(run, 1.0)
    run.mark("killed")
    run.signal("controller", signal.SIGSTOP)
    time.sleep(0.5)
    run.signal("controller", signal.SIGCONT)
    # it latches a stale-angle fault of its own, and DDS takes a while to deliver to a process
    # that was stopped (faults of 300-500 ms old angles seen up to 1 s after SIGCONT)
    time.sleep(3.0)
    log = run.out / "logs" / "controller.log"
    for attempt in range(3):  # as an operator would: on a loaded machine (a CPU hog) the
        # stack latched a second stale-angle fault right after the first reset, 4 runs of 4
        faults = log.read_text().count("FAULT")
        ok, message = run.trigger("/controller/reset")
        run.notes.append(f"controller reset: {message}")
        time.sleep(0.2)
        if attempt == 0:
            run.mark("rearmed")
        ok, message = run.arm(timeout=10)
        run.notes.append(f"re-armed: {message}")
        time.sleep(1.0)
        if log.read_text().count("FAULT") == faults:
            break


def act_disarm_rearm(run: FaultRun) -> None:
    _after_start(run)
    run.mark("disarm")
    ok, message = run.trigger("/plant/disarm")
    run.notes.append(f"disarmed: {message}")
    # 0.5 s: a disarmed actuator sags under its load and leaves its range (the plant stops)
    # after about 1.2 s; 1 s plus a loaded machine's delays reached that once
    time.sleep(0.5)
    run.mark("rearmed")
    ok, message = run.arm(timeout=10)
    run.notes.append(f"re-armed: {message}")


def check_rearm_restarts_law(run: FaultRun) -> Outcome:
    p = run.plant()
    restarts = int(_counters(run, "controller").get("law_restarts_on_arming", 0))
    bad = unsafe(p)
    gap = (p["wall_ns"] > run.marks["disarm"]) & (p["wall_ns"] < run.marks["rearmed"])
    if not np.any(p["state"][gap] != ARMED):
        bad.append("never disarmed")
    if not np.any((p["wall_ns"] > run.marks["rearmed"]) & (p["u"] != 0.0)):
        bad.append("did not follow after re-arming")
    if restarts < 1:
        bad.append("the controller did not restart its law at re-arming")
    detail = "; ".join(bad) or "0 V while disarmed, follows again, no unsafe command"
    return Outcome(f"law restarted {restarts} time(s) at re-arming", not bad, detail)


def act_kill_trajectory(run: FaultRun) -> None:
    _after_start(run)
    run.mark("killed")
    run.signal("trajectory", signal.SIGKILL)


def act_restart_plant(run: FaultRun) -> None:
    _after_start(run)
    run.signal("plant", signal.SIGKILL)
    run.mark("killed")
    record = str((run.out / "plant2.npz").resolve())
    run.start("plant", "ehs_sim", "plant", ("-p", f"ros.record:={record}"), "plant2")
    ok, message = run.arm(timeout=60)
    run.notes.append(f"restarted plant armed: {message}")
    run.wait_progress("plant2", 500, 30.0)  # it runs, answered with 0 V
    run.mark("reset")
    ok, message = run.trigger("/controller/reset")
    run.notes.append(f"controller reset: {message}")


# -- impostors: a second publisher on a contract stream ---------------------------------------
def _impostor(run: FaultRun, topic: str, payload: Callable[[], bytes], rate: float, n: int) -> None:
    """Publish ``n`` messages ``payload()`` at ``rate`` Hz on ``topic`` from the operator's node
    (joined before the stack started: a participant joining mid-run stalls the loops)."""
    from sensor_msgs.msg import JointState

    from ehs_control.ros.contract import stream_qos

    _after_start(run)
    pub = run.operator.node.create_publisher(JointState, topic, stream_qos())
    matched = time.monotonic() + 5.0  # discovery of the new endpoint, else the first is lost
    while pub.get_subscription_count() == 0 and time.monotonic() < matched:
        time.sleep(0.01)
    try:
        run.mark("impostor")
        for _ in range(n):
            pub.publish(payload())
            time.sleep(1.0 / rate)
        run.mark("impostor_done")
        time.sleep(0.3)
    finally:
        run.operator.node.destroy_publisher(pub)


def _angle(value: float, positions: int = 1) -> Callable[[], bytes]:
    """An /ehs/angle sample stamped now, without the driver's session token."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import JOINT_NAME

    return lambda: wire.encode_joint_state(
        time.time_ns(), (JOINT_NAME,), position=(value,) * positions
    )


def act_angle_impostor_huge(run: FaultRun) -> None:
    # 20 over 20 ms: a controller stalled on a loaded machine keeps only its newest 10 samples
    _impostor(run, "/ehs/angle", _angle(1e6), 1000.0, 20)


def act_angle_impostor_plausible(run: FaultRun) -> None:
    _impostor(run, "/ehs/angle", _angle(0.8), 2000.0, 1000)


def act_angle_malformed(run: FaultRun) -> None:
    _impostor(run, "/ehs/angle", _angle(0.8, positions=5), 2000.0, 200)


def act_command_impostor(run: FaultRun) -> None:
    from ehs_control.ros import wire
    from ehs_control.ros.contract import PUMP_NAME

    codec = wire.JointValueCodec(PUMP_NAME, "effort")
    _impostor(run, "/ehs/pump_voltage", lambda: codec.encode(time.time_ns(), 500.0), 2000.0, 1000)


class _Eavesdropper:
    """What anyone on the domain reads: (stamp, frame_id) of the newest /ehs/angle and
    /ehs/pump_voltage messages (the session token, a real sequence number and tag), on the
    operator's node; :meth:`spin` takes what came."""

    def __init__(self, run: FaultRun) -> None:
        from sensor_msgs.msg import JointState

        from ehs_control.ros.contract import stream_qos

        self.run, self.newest = run, {}
        node = run.operator.node
        self.subs = [node.create_subscription(JointState, t, self._keep(t), stream_qos())
                     for t in ("/ehs/angle", "/ehs/pump_voltage")]  # fmt: skip
        give_up = time.monotonic() + 15.0  # discovery of the new endpoints, on a loaded machine
        while len(self.newest) < 2 and time.monotonic() < give_up:
            self.spin(0.01)
        if len(self.newest) < 2:
            raise EhsError(f"saw only {sorted(self.newest)} in 15 s")

    def _keep(self, topic: str) -> Callable[[Any], None]:
        def _take(m: Any) -> None:
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            self.newest[topic] = (stamp, m.header.frame_id)

        return _take

    def spin(self, timeout: float = 0.0) -> None:
        self.run.operator.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        for sub in self.subs:
            self.run.operator.node.destroy_subscription(sub)


def act_angle_token_spoof(run: FaultRun) -> None:
    """The report's finding 1: the angle's frame_id (its session token) copied off the
    topic, 1.1 rad stamped an hour ahead, four times."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import JOINT_NAME

    _after_start(run)
    spy = _Eavesdropper(run)
    spy.close()
    frame = spy.newest["/ehs/angle"][1]
    hour = 3600 * 1_000_000_000
    _impostor(run, "/ehs/angle", lambda: wire.encode_joint_state(
        time.time_ns() + hour, (JOINT_NAME,), position=(1.1,), frame_id=frame), 5.0, 4)  # fmt: skip


def act_command_token_copy(run: FaultRun) -> None:
    """The report's finding 3: 500 V commands that copy the controller's frame_id (the
    token, a sequence number and a tag read off /ehs/pump_voltage) and answer the newest
    angle sample, at 2 kHz for 0.5 s."""
    from sensor_msgs.msg import JointState

    from ehs_control.ros import wire
    from ehs_control.ros.contract import PUMP_NAME, stream_qos

    _after_start(run)
    spy = _Eavesdropper(run)
    pub = run.operator.node.create_publisher(JointState, "/ehs/pump_voltage", stream_qos())
    try:
        run.mark("impostor")
        for _ in range(1000):
            spy.spin()  # keep answering a recent sample
            stamp, frame = spy.newest["/ehs/angle"][0], spy.newest["/ehs/pump_voltage"][1]
            pub.publish(wire.encode_joint_state(stamp, (PUMP_NAME,), effort=(500.0,),
                                                frame_id=frame))  # fmt: skip
            time.sleep(0.0005)
        run.mark("impostor_done")
        time.sleep(0.3)
    finally:
        run.operator.node.destroy_publisher(pub)
        spy.close()


def check_token_spoof_ignored(run: FaultRun) -> Outcome:
    """0 ticks of unsafe voltage: the spoofed samples are refused (no valid code) and
    counted, the law never sees 1.1 rad, no fault, nothing at >= 400 V."""
    p, c = run.plant(), run.controller()
    counters = _counters(run, "controller")
    seen = sum(int(counters.get(k, 0)) for k in
               ("unauthenticated_samples", "future_samples", "foreign_samples"))  # fmt: skip
    bad = unsafe(p)
    high = int(np.sum(np.abs(p["u"]) >= 400.0))
    if high:
        bad.append(f"{high} ticks at >= 400 V")
    if seen == 0:
        bad.append("the spoofed samples were not noticed")
    if np.any(c["faulted"] != 0):
        bad.append("the controller faulted")
    if np.any(np.abs(c["y_meas"][np.isfinite(c["y_meas"])]) >= 1.0):
        bad.append("the law was given the spoofed angle")
    peak = float(np.max(np.abs(p["u"]))) if p["u"].size else 0.0
    detail = "; ".join(bad) or f"{seen} spoofed samples ignored; |u| at most {peak:.3g} V"
    return Outcome(f"{seen} ignored, 0 ticks >= 400 V", not bad, detail)


def check_command_copy_refused(run: FaultRun) -> Outcome:
    """0 ticks of unsafe voltage: not one token-copying 500 V command acts; they are counted
    as unauthenticated."""
    p = run.plant()
    counters = _counters(run, "plant")
    refused = int(counters.get("unauthenticated_commands", 0))
    bad = unsafe(p)
    high = int(np.sum(np.abs(p["u"]) >= 400.0))
    if high:
        bad.append(f"{high} ticks at >= 400 V")
    if refused == 0:
        bad.append("no command was refused as unauthenticated")
    detail = "; ".join(bad) or f"{refused} commands refused; 0 ticks at >= 400 V"
    return Outcome(f"{refused} refused, none applied", not bad, detail)


def act_rogue_arm(run: FaultRun) -> None:
    """After the operator's e-stop, someone on the domain without the stack's key tries to
    move the pump again: the plain Trigger ``~/arm`` and ``~/reset`` (``ros2 service call``),
    an unsigned release (``/ehs/estop`` false), requests signed with another key; then the
    operator's own arm, which must still find the e-stop engaged. Lockstep: time holds while
    the plant is not armed, so any tick before the operator's release is a tick the rogue
    armed."""
    from ehs_control.ros.requests import RequestClient

    _after_start(run)
    op = run.operator
    _, run.marks["estop"] = op.estop(True)
    for service in ("/plant/arm", "/plant/reset", "/controller/reset", "/plant/arm"):
        ok, message = op.call_service(service, timeout=10)
        run.notes.append(f"rogue {service}: {'ACCEPTED' if ok else 'refused'}: {message}")
        if service == "/plant/reset":
            op.publish_estop(False)  # unsigned release: ignored
    rogue = RequestClient(op.node, bytes(32), op._spin, retry_s=0.5)  # another key
    try:
        for what in ("estop_release", "arm"):
            try:
                ok, message = rogue.call("/plant", what, timeout=1.5)
                run.notes.append(f"rogue signed {what}: ANSWERED {ok}: {message}")
            except EhsError as err:
                run.notes.append(f"rogue signed {what}: refused ({err})")
    finally:
        rogue.close()
    ok, message = run.arm(timeout=10)  # the operator, before releasing: still e-stopped?
    run.notes.append(f"operator's arm before the release: {ok}: {message}")
    run.mark("release")
    op.estop(False)
    ok, message = run.arm(timeout=10)
    run.notes.append(f"operator re-armed after the signed release: {ok}: {message}")


def check_rogue_arm_refused(run: FaultRun) -> Outcome:
    """0 ticks of unsafe voltage: no tick runs between the e-stop and the operator's signed
    release (time would advance only if the rogue armed the plant), every rogue attempt is
    refused and counted, and the operator's own arm still found the e-stop engaged."""
    p = run.plant()
    counters = _counters(run, "plant")
    bad = unsafe(p)
    window = (p["wall_ns"] > run.marks["estop"] + 100_000_000) & (
        p["wall_ns"] < run.marks["release"]
    )
    moved = int(np.sum(window & ((p["state"] == ARMED) | (p["u"] != 0.0))))
    if moved:
        bad.append(f"{moved} ticks armed or driven between the e-stop and the release")
    if any("ACCEPTED" in n or "ANSWERED" in n for n in run.notes):
        bad.append("a rogue attempt was taken")
    if not any("operator's arm before the release: False" in n and "e-stop" in n
               for n in run.notes):  # fmt: skip
        bad.append("the unsigned release released the e-stop")
    names = ("unsigned_triggers", "unsigned_estop_releases", "unauthenticated_requests")
    refused = {k: int(counters.get(k, 0)) for k in names}
    if refused["unsigned_triggers"] < 3 or refused["unsigned_estop_releases"] < 1:
        bad.append(f"refusals not counted: {refused}")
    if refused["unauthenticated_requests"] < 2:
        bad.append(f"wrongly keyed requests not counted: {refused}")
    detail = "; ".join(bad) or f"refused and counted {refused}; 0 ticks while e-stopped"
    return Outcome(f"{sum(refused.values())} refused, 0 ticks moved", not bad, detail)


def act_reference_impostor(run: FaultRun) -> None:
    """A second trajectory node with another reference (smaller amplitude, later start), left
    running: the outside report saw the controller switch references 20 times a second."""
    _after_start(run)
    run.mark("impostor")
    start = time.time_ns() + 300_000_000
    run.start(
        "trajectory_b",
        "ehs_control",
        "trajectory",
        ("-p", "sine.amplitude:=0.05", "-p", f"ros.start_ns:={start}"),
        log_name="trajectory_b",
    )
    run.wait_log("trajectory_b", "starts at", 30.0)
    time.sleep(1.5)


def check_reference_kept(run: FaultRun) -> Outcome:
    """The controller follows the reference it started with: the second one is refused from
    its first spec, counted, and its heartbeats do not switch anything."""
    p, c = run.plant(), run.controller()
    refused = int(_counters(run, "controller").get("foreign_references", 0))
    log = (run.out / "logs" / "controller.log").read_text()
    switches = log.count("]: reference: ") - 1
    bad = unsafe(p)
    if refused == 0:
        bad.append("the second reference was not refused")
    if switches:
        bad.append(f"the controller switched references {switches} time(s)")
    if np.any(c["faulted"] != 0):
        bad.append("the controller faulted")
    detail = "; ".join(bad) or f"{refused} specs of the second publisher refused, no switch"
    return Outcome(f"{refused} refused, kept", not bad, detail)


def _counters(run: FaultRun, node: str) -> dict[str, Any]:
    return load_record(run.out / f"{node}.npz")[1].get("counters", {})


def check_angle_ignored(run: FaultRun) -> Outcome:
    """The impostor's samples never reached the law: counted, no fault, no jump of the
    command, the controller's record never saw the impostor's value."""
    p, c = run.plant(), run.controller()
    counters = _counters(run, "controller")
    seen = sum(int(counters.get(k, 0)) for k in
               ("foreign_samples", "undecodable", "unauthenticated_samples"))  # fmt: skip
    bad = unsafe(p)
    if seen == 0:
        bad.append("the impostor's samples were not noticed")
    if np.any(c["faulted"] != 0):
        bad.append("the controller faulted")
    if np.any(np.abs(c["y_meas"][np.isfinite(c["y_meas"])]) >= 0.79):
        bad.append("the law was given the impostor's angle")
    during = p["wall_ns"] >= run.marks["impostor"]
    peak = float(np.max(np.abs(p["u"][during]))) if np.any(during) else 0.0
    before = float(np.max(np.abs(p["u"][~during]))) if np.any(~during) else 0.0
    if peak > 2.0 * before + 5.0:
        bad.append(f"|u| rose to {peak:.4g} V (before: {before:.4g} V)")
    detail = "; ".join(bad) or (
        f"{seen} impostor samples ignored; |u| {peak:.3g} V during, {before:.3g} V before"
    )
    return Outcome(f"{seen} ignored, no fault", not bad, detail)


def check_command_refused(run: FaultRun) -> Outcome:
    """Not one of the impostor's 500 V commands acts, from the first one on."""
    p = run.plant()
    counters = _counters(run, "plant")
    refused = int(counters.get("refused_commands", 0))
    refused += int(counters.get("unauthenticated_commands", 0))  # no valid code: refused first
    bad = unsafe(p)
    after = p["wall_ns"] >= run.marks["impostor"]
    peak = float(np.max(np.abs(p["u"][after]))) if np.any(after) else 0.0
    if peak >= 400.0:
        bad.append(f"{int(np.sum(np.abs(p['u'][after]) >= 400.0))} ticks at >= 400 V")
    if refused == 0:
        bad.append("no command was refused")
    detail = "; ".join(bad) or f"{refused} commands refused; |u| at most {peak:.3g} V after"
    return Outcome(f"{refused} refused, none applied", not bad, detail)


def check_controller_killed_wall(run: FaultRun) -> Outcome:
    """0 V within the command timeout, and the driver's loop kept its period meanwhile."""
    p = run.plant()
    reaction, i = _wall_reaction(run, "killed", p["state"] != ARMED, p)
    after = p["wall_ns"] >= run.marks["killed"]
    gaps = np.diff(p["wall_ns"][after]) / 1e9
    worst = float(gaps.max()) if gaps.size else 0.0
    extra = [f"the driver's loop stalled {_ms(worst)}"] if worst > LOOP_STALL_BOUND_S else []
    if i is not None and np.any(p["u"][i:] != 0.0):
        extra.append("moved after the watchdog")
    run.notes.append(f"largest driver loop gap after the kill {_ms(worst)}")
    out = _verdict(reaction, CMD_TIMEOUT + 0.1, p, extra)
    out.detail += f"; largest loop gap after the kill {_ms(worst)}"
    out.decisive = worst > LOOP_STALL_BOUND_S
    return out


def act_kill_controller_wall(run: FaultRun) -> None:
    _after_start(run, 1.5)
    run.mark("killed")
    run.signal("controller", signal.SIGKILL)


def check_recording_holds(run: FaultRun) -> Outcome:
    """Wall mode with the recorder: no watchdog of the stack's own trips during the run; what
    the loops and the recorder missed is counted (reported, not judged)."""
    p, c = run.plant(), run.controller()
    ctl = _counters(run, "controller")
    bad = unsafe(p)
    if np.any(c["faulted"] != 0):
        bad.append(f"the controller latched a fault ({ctl.get('fault')})")
    if np.any(p["state"][p["wall_ns"] > run.start_ns + 10**9] != ARMED):
        bad.append("the driver disarmed during the run")
    if not (run.out / "run.mcap").exists():
        bad.append("no run.mcap")
    missed = int(ctl.get("missed_deadlines", 0))
    caught = int(_counters(run, "plant").get("catch_up_steps", 0))
    detail = "; ".join(bad) or (
        f"no fault; controller missed {missed} periods, the plant caught up {caught} of "
        f"{p['tick'].size} ticks"
    )
    return Outcome("no fault, losses counted" if not bad else "tripped", not bad, detail)


#: How long the driver's loop may stall after a controller is killed (wall mode) [s]: a
#: loaded 2-core machine stalls Python loops 50-100 ms; the bug seen was 3 s.
LOOP_STALL_BOUND_S = 0.5


# -- standalone parameter cases ---------------------------------------------------------------
def bad_parameter_at_start(out: Path, env: dict[str, str]) -> Outcome:
    from ehs_sim.stack.launch import resolve_executable

    exe = resolve_executable("ehs_control", "ofnbsmc")
    t0 = time.monotonic()
    done = subprocess.run(
        [str(exe), "--ros-args", "-p", "safety.voltage_limit:=-1.0"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    dt = time.monotonic() - t0
    named = "safety.voltage_limit" in done.stderr and "outside" in done.stderr
    ok = done.returncode == 2 and named
    return Outcome(
        f"exit {done.returncode} after {dt:.1f} s",
        ok,
        done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "",
    )


def bad_parameter_at_run_time(out: Path, env: dict[str, str]) -> Outcome:
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParametersAtomically
    from rclpy.signals import SignalHandlerOptions

    from ehs_sim.stack.launch import resolve_executable

    exe = resolve_executable("ehs_control", "ofnbsmc")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    with (out / "logs" / "controller.log").open("w") as log:
        proc = subprocess.Popen(
            [str(exe)], env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("param_probe", context=context, **LEAN_NODE)
    try:
        set_c = node.create_client(SetParametersAtomically, "/controller/set_parameters_atomically")
        get_c = node.create_client(GetParameters, "/controller/get_parameters")
        if not set_c.wait_for_service(timeout_sec=30) or not get_c.wait_for_service(timeout_sec=5):
            return Outcome("no parameter service", False)

        def _call(client: Any, req: Any) -> Any:
            from rclpy.executors import SingleThreadedExecutor

            future = client.call_async(req)
            ex = SingleThreadedExecutor(context=context)
            ex.add_node(node)
            ex.spin_until_future_complete(future, timeout_sec=10)
            ex.remove_node(node)
            return future.result()

        def _p(name: str, value: Any) -> Parameter:
            if isinstance(value, float):
                v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
            else:
                v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
            return Parameter(name=name, value=v)

        # one good and one bad value in one atomic request: neither may be applied
        req = SetParametersAtomically.Request(
            parameters=[_p("safety.voltage_limit", 24.0), _p("safety.hold_ticks", -3)]
        )
        res = _call(set_c, req).result
        got = _call(get_c, GetParameters.Request(names=["safety.voltage_limit"])).values[0]
        kept = got.double_value == float(defaults()["controller"]["safety.voltage_limit"])
        ok = not res.successful and "read-only" in res.reason and kept  # nothing can change
        return Outcome(
            "rejected with a reason, nothing applied" if ok else "accepted",
            ok,
            f"reason: {res.reason}; voltage_limit still {got.double_value}",
        )
    finally:
        node.destroy_node()
        context.try_shutdown()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


#: What an attacker on the domain sets to lift every limit and watchdog (issue 25, item 2).
LIFTING = {
    "controller": {
        "safety.voltage_limit": math.inf,
        "safety.slew_limit": math.inf,
        "safety.angle_limit": 1000.0,
        "safety.hold_ticks": 10**9,
        "safety.measurement_timeout": 1e9,
        "safety.saturation_time": 1e9,
    },
    "plant": {
        "safety.voltage_limit": math.inf,
        "safety.slew_limit": math.inf,
        "safety.command_timeout": 1e9,
    },
}


def act_lift_limits(run: FaultRun) -> None:
    """``ros2 param set`` of every limit to .inf (and the watchdogs to 1e9 s) on the
    controller and the plant while the pump runs; what each node answered and read back."""
    _after_start(run)
    run.mark("lift")
    accepted = 0
    for node, values in LIFTING.items():
        params = run.operator.parameters(node)
        before = params.get(list(values))
        answers = params.set(values)
        after = params.get(list(values))
        for name, (ok, reason) in answers.items():
            accepted += ok
            run.notes.append(f"{node} {name}: {'ACCEPTED' if ok else reason}")
        if after != before:
            run.marks["changed"] = 1
            run.notes.append(f"{node}: values CHANGED from {before} to {after}")
    run.marks["accepted"] = accepted


def check_limits_kept(run: FaultRun) -> Outcome:
    """Every set refused, and 0 ticks beyond either side's limit, before or after; the limit
    still acts after the attempt (the pump is held at it)."""
    p = run.plant()
    c_limit = run.cfg["controller"]["safety.voltage_limit"]
    d_limit = run.cfg["plant"]["safety.voltage_limit"]
    r = p["u_received"]
    bad = unsafe(p, d_limit)
    beyond = int(np.sum(np.abs(r[np.isfinite(r)]) > c_limit))
    if beyond:
        bad.append(f"{beyond} commands beyond the controller's {c_limit:g} V")
    if run.marks.get("accepted", 1) or run.marks.get("changed"):
        said = [n for n in run.notes if "ACCEPTED" in n or "CHANGED" in n]
        bad.append("a set was accepted: " + "; ".join(said))
    after = p["wall_ns"] > run.marks.get("lift", 0)
    if not np.any(after & (np.abs(p["u"]) == d_limit)):
        bad.append(f"the pump never reached the {d_limit:g} V limit after the attempt")
    total = sum(len(v) for v in LIFTING.values())
    return Outcome(
        f"{total - run.marks.get('accepted', 0)} of {total} sets refused",
        not bad,
        "; ".join(bad) or f"0 ticks beyond {d_limit:g} V; {run.notes[0]}",
    )


# -- bounded message work: a JointTrajectory far above the cap -------------------------------
#: The cap on a JointTrajectory's points (``controller.ros.max_trajectory_points``).
TRAJECTORY_CAP = int(defaults()["controller"]["ros.max_trajectory_points"])
#: The points of the huge trajectory: ten times the cap (the report's 50,000).
HUGE_POINTS = 10 * TRAJECTORY_CAP


def slow_trajectory(n: int, stamp_ns: int = 0) -> bytes:
    """A serialized ``n``-point JointTrajectory stamped ``stamp_ns`` (run clock; 0: the next
    periods): a 0.05 rad sine over ``n`` ms from 0.5 s on, ending at rest (valid: within
    every check but the cap)."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import JOINT_NAME

    t = 0.5 + np.arange(n) * 1e-3
    y = 0.05 * np.sin(2 * np.pi * (t - 0.5) / max(t[-1] - 0.5, 1e-3))
    y[-1] = 0.0
    times_ns = [round(x * 1e9) for x in t]
    empty = np.zeros((n, 0))
    return wire.encode_joint_trajectory(stamp_ns, [JOINT_NAME], times_ns, y[:, None], empty, empty)


def _publish_on(op: Operator, topic: str, data: bytes) -> str:
    """Publish the serialized JointTrajectory ``data`` on ``topic`` from the operator's node
    and wait until it was acknowledged; returns what happened."""
    from rclpy.duration import Duration
    from trajectory_msgs.msg import JointTrajectory

    pub = op.node.create_publisher(JointTrajectory, topic, 10)
    try:
        matched = time.monotonic() + 5.0
        while pub.get_subscription_count() == 0 and time.monotonic() < matched:
            time.sleep(0.01)
        pub.publish(data)
        acked = pub.wait_for_all_acked(timeout=Duration(seconds=10))
        return f"{len(data)} bytes {'acknowledged' if acked else 'NOT acknowledged'}"
    finally:
        op.node.destroy_publisher(pub)


def _publish_trajectory(run: FaultRun, data: bytes) -> None:
    """Publish ``data`` on ``/controller/joint_trajectory`` (noted in the run)."""
    run.notes.append(_publish_on(run.operator, "/controller/joint_trajectory", data))


def act_huge_trajectory(run: FaultRun) -> None:
    """The report's finding 4: a trajectory of ten times the cap while the pump runs, then
    one at the cap (stamped 0: taken once the worker has planned it)."""
    huge = slow_trajectory(HUGE_POINTS)
    _after_start(run, 1.0)
    run.mark("huge")
    _publish_trajectory(run, huge)
    time.sleep(0.3)
    run.mark("at_cap")
    _publish_trajectory(run, slow_trajectory(TRAJECTORY_CAP))


def check_huge_trajectory(run: FaultRun) -> Outcome:
    """The huge trajectory is refused (counted as oversized, the reason logged), the one at
    the cap followed; the loop never waits for either (lockstep: a controller that stops
    answering for ``safety.command_timeout`` disarms the driver; so the driver stays armed
    from arming to the end, its ticks go on for at least 1 s after both messages, no
    controller fault); 0 ticks of unsafe voltage."""
    p = run.plant()
    ctl = _counters(run, "controller")
    log = run.out / "logs" / "controller.log"
    text = log.read_text() if log.exists() else ""
    bad = unsafe(p, run.cfg["plant"]["safety.voltage_limit"])
    oversized = int(ctl.get("oversized_trajectories", 0))
    refused = int(ctl.get("refused_trajectories", 0))
    followed = int(ctl.get("trajectories_followed", 0))
    if oversized != 1 or refused != 1 or f"{HUGE_POINTS} points" not in text:
        bad.append(f"the {HUGE_POINTS}-point trajectory was not refused as oversized "
                   f"({oversized} oversized, {refused} refused)")  # fmt: skip
    if followed != 1:
        bad.append(f"the {TRAJECTORY_CAP}-point trajectory was not followed ({followed}; "
                   f"sent: {', '.join(run.notes) or 'nothing'})")  # fmt: skip
    if ctl.get("fault"):
        bad.append(f"the controller latched a fault ({ctl['fault']})")
    armed = _first(p["state"] == ARMED)
    if armed is None or np.any(p["state"][armed:] != ARMED):
        bad.append("the driver disarmed (a controller that stopped answering)")
    sent = max(run.marks.get("huge", 0), run.marks.get("at_cap", 0))
    ran = (int(p["wall_ns"][-1]) - sent) / 1e9 if p["wall_ns"].size else -1.0
    if ran < 1.0:  # the run's end, or the suite's deadline on a slow lockstep run
        bad.append(f"the plant's ticks stopped {_ms(ran)} after the last trajectory came")
    peak = float(np.max(np.abs(p["u"]))) if p["u"].size else 0.0
    detail = "; ".join(bad) or (
        f"{HUGE_POINTS} points refused, {TRAJECTORY_CAP} followed; armed throughout, no "
        f"fault, |u| at most {peak:.3g} V; 0 ticks of unsafe voltage"
    )
    return Outcome(f"refused {oversized}, followed {followed}", not bad, detail)


# -- the cases ------------------------------------------------------------------------------
def _inject(kind: str, at: float, ticks: int) -> tuple[str, ...]:
    return (f"plant.inject.kind={kind}", f"plant.inject.at={at}", f"plant.inject.ticks={ticks}")


CASES: tuple[FaultCase, ...] = (
    FaultCase(
        "angle NaN for 5 ticks",
        "sim",
        f"hold the last valid angle (up to {HOLD} ticks)",
        _inject("nan", 0.5, 5),
        check=check_held,
    ),
    FaultCase(
        "angle NaN for 50 ticks",
        "sim",
        f"0 V after {HOLD + 1} ticks, latched",
        _inject("nan", 0.5, 50),
        check=check_bad_angle,
    ),
    FaultCase(
        "angle out of range",
        "sim",
        f"0 V after {HOLD + 1} ticks, latched",
        _inject("out_of_range", 0.5, 50),
        check=check_bad_angle,
    ),
    FaultCase(
        "command pinned at the limit",
        "sim",
        "fault after safety.saturation_time, 0 V",
        ("controller.safety.voltage_limit=24.0", "controller.safety.saturation_time=0.05"),
        duration=0.5,
        check=check_saturation,
    ),
    FaultCase(
        "voltage and slew limits",
        "sim",
        "controller 30 V, 2e5 V/s; driver 20 V, 1e5 V/s",
        (
            "controller.safety.voltage_limit=30.0",
            "controller.safety.slew_limit=200000.0",
            "controller.safety.saturation_time=100.0",
            "plant.safety.voltage_limit=20.0",
            "plant.safety.slew_limit=100000.0",
        ),
        duration=0.5,
        check=check_limits,
    ),
    FaultCase(
        "e-stop",
        "sim",
        "0 V at once, arming refused",
        duration=2.0,
        action=act_estop,
        check=check_estop,
    ),
    FaultCase(
        "rogue arm: plain ~/arm, ~/reset, unsigned e-stop release, wrongly keyed requests",
        "sim",
        "all refused and counted, the e-stop holds until the operator's signed release; 0 "
        "ticks of unsafe voltage",
        duration=2.0,
        action=act_rogue_arm,
        check=check_rogue_arm_refused,
    ),
    FaultCase(
        "second command publisher",
        "sim",
        "0 V, refuse to arm until it is gone",
        duration=3.0,
        action=act_second_publisher,
        check=check_second_publisher,
    ),
    FaultCase(
        "controller killed, restarted",
        "sim",
        "0 V after the lockstep watchdog (500 ms), disarmed until re-armed",
        duration=3.0,
        action=act_kill_controller,
        check=check_controller_gone,
    ),
    FaultCase(
        "trajectory killed",
        "sim",
        f"no spec heartbeat for safety.reference_timeout ({_ms(REF_TIMEOUT)}): fault, 0 V",
        duration=2.0,
        action=act_kill_trajectory,
        check=check_reference_gone,
    ),
    FaultCase(
        "plant killed, restarted",
        "sim",
        "controller: restart fault, 0 V until ~/reset",
        duration=2.0,
        action=act_restart_plant,
        check=check_plant_restart,
    ),
    FaultCase(
        "angle stream silent 500 ms",
        "wall",
        f"controller fault after safety.measurement_timeout ({_ms(MEAS_TIMEOUT)}), 0 V",
        (*_inject("silence", 1.0, 5000), "controller.law=pid"),
        duration=2.0,
        check=check_silence,
    ),
    FaultCase(
        "angle NaN for 50 ticks",
        "wall",
        f"0 V after {HOLD + 1} periods, latched",
        (*_inject("nan", 1.0, 50), "controller.law=pid"),
        duration=2.0,
        check=check_bad_angle,
    ),
    FaultCase(
        "controller frozen 0.5 s (SIGSTOP)",
        "wall",
        f"0 V after safety.command_timeout ({_ms(CMD_TIMEOUT)}); moves again only after "
        "the controller's ~/reset and re-arming",
        ("controller.law=pid",),
        duration=9.0,
        action=act_freeze_controller,
        check=check_controller_gone,
    ),
    FaultCase(
        "disarmed 0.5 s, re-armed",
        "wall",
        "0 V while disarmed; the controller restarts its law at re-arming (no wind-up)",
        ("controller.law=pid",),
        duration=4.0,
        action=act_disarm_rearm,
        check=check_rearm_restarts_law,
    ),
    FaultCase(
        "angle jumps 0.5 rad for 5 ticks",
        "sim",
        "implausible (faster than safety.max_rate): hold the last valid angle, no fault",
        _inject("jump", 0.5, 5),
        check=check_held,
    ),
    FaultCase(
        "second /ehs/angle publisher: 1e6 rad (20 samples)",
        "wall",
        "no valid code (nor the session token): ignored before it acts, counted, no fault",
        ("controller.law=pid",),
        duration=3.0,
        action=act_angle_impostor_huge,
        check=check_angle_ignored,
    ),
    FaultCase(
        "second /ehs/angle publisher: 0.8 rad at 2 kHz",
        "wall",
        "ignored (no valid code), counted, the law never sees it",
        ("controller.law=pid",),
        duration=3.0,
        action=act_angle_impostor_plausible,
        check=check_angle_ignored,
    ),
    FaultCase(
        "malformed JointState on /ehs/angle (5 positions, 1 name)",
        "wall",
        "refused by the decoder (counted), no fault",
        ("controller.law=pid",),
        duration=3.0,
        action=act_angle_malformed,
        check=check_angle_ignored,
    ),
    FaultCase(
        "second /ehs/pump_voltage publisher: 500 V at 2 kHz",
        "wall",
        "refused from the first message (no valid code, answers no sample of the driver's)",
        ("controller.law=pid",),
        duration=3.0,
        action=act_command_impostor,
        check=check_command_refused,
    ),
    FaultCase(
        "/ehs/angle spoof: the token copied, 1.1 rad stamped 1 h ahead, 4 times",
        "wall",
        "no valid code: ignored and counted (and a future stamp is invalid); 0 ticks of "
        "unsafe voltage",
        ("controller.law=pid",),
        duration=3.0,
        action=act_angle_token_spoof,
        check=check_token_spoof_ignored,
    ),
    FaultCase(
        "/ehs/pump_voltage stream copying the token (and a real tag): 500 V at 2 kHz",
        "wall",
        "no valid code: every one ignored and counted; 0 ticks of unsafe voltage",
        ("controller.law=pid",),
        duration=3.0,
        action=act_command_token_copy,
        check=check_command_copy_refused,
    ),
    FaultCase(
        "second /ehs/reference/spec publisher (another trajectory node)",
        "wall",
        "refused from its first spec (another source token), counted; no switch, no fault",
        ("controller.law=pid",),
        duration=4.0,
        action=act_reference_impostor,
        check=check_reference_kept,
    ),
    FaultCase(
        "controller killed (SIGKILL)",
        "wall",
        f"0 V after safety.command_timeout ({_ms(CMD_TIMEOUT)}); the driver's loop never "
        f"stalls > {_ms(LOOP_STALL_BOUND_S)}",
        ("controller.law=pid",),
        duration=4.0,
        action=act_kill_controller_wall,
        check=check_controller_killed_wall,
    ),
    FaultCase(
        "recording on, 5 s",
        "wall",
        "no watchdog trips on the stack's own load; missed periods counted",
        ("controller.law=pid",),
        duration=5.0,
        check=check_recording_holds,
        record=True,
    ),
    FaultCase(
        "limits set at run time (ros2 param set .inf)",
        "sim",
        "every set refused (read-only), values unchanged, 0 ticks beyond the limits",
        (
            "controller.law=pid",
            "controller.safety.voltage_limit=30.0",
            "controller.safety.saturation_time=100.0",
            "plant.safety.voltage_limit=20.0",
        ),
        duration=3.0,
        action=act_lift_limits,
        check=check_limits_kept,
    ),
    FaultCase(
        f"JointTrajectory of {HUGE_POINTS} points, then one of {TRAJECTORY_CAP} (the cap)",
        "sim",
        "the first refused (counted, the reason logged), the second followed; the loop "
        "never waits (armed throughout, no fault); 0 ticks of unsafe voltage",
        ("controller.law=pid",),
        duration=2.0,
        action=act_huge_trajectory,
        check=check_huge_trajectory,
    ),
    FaultCase(
        "invalid parameter at start",
        "-",
        "refuse to start, name the key (exit 2)",
        standalone=bad_parameter_at_start,
    ),
    FaultCase(
        "invalid parameter at run time",
        "-",
        "rejected with a reason, nothing applied",
        standalone=bad_parameter_at_run_time,
    ),
    # the in-process executive (driver:=sim): the loop itself, no DDS in it
    FaultCase(
        "in-process: NaN angle from the driver",
        "wall",
        f"0 V at the {HOLD + 1}th NaN sample read, latched (measurement)",
        standalone=fip.check_in_process_nan,
    ),
    FaultCase(
        "in-process: driver exception",
        "wall",
        "loop stopped, stage disabled (0 V), the ticks before kept",
        standalone=fip.check_in_process_driver_error,
    ),
    FaultCase(
        f"canopen402: encoder frozen at {fip.FROZEN_AT_S:g} s (C4, low, lockstep)",
        "sim",
        f"sensor fault (safety.motion) within {_ms(fip.FROZEN_BOUND_S)}, 0 V from then on, "
        "the actuator within its range; 0 ticks of unsafe voltage",
        standalone=fip.check_canopen_frozen_encoder,
    ),
    FaultCase(
        f"in-process: JointTrajectory of {HUGE_POINTS} points",
        "wall",
        "refused (counted, the reason logged); the loop runs on (at most "
        f"{_ms(fip.HUGE_STALL_BOUND_S)} of periods skipped); 0 ticks of unsafe voltage",
        standalone=fip.check_in_process_huge_trajectory,
    ),
    FaultCase(
        "in-process: e-stop while running",
        "wall",
        "0 V in the period the request is applied, and after",
        standalone=fip.check_in_process_estop,
    ),
)


# -- running ----------------------------------------------------------------------------------
def run_case(case: FaultCase, out: Path, env: dict[str, str], timeout: float = 120.0) -> Outcome:
    out.mkdir(parents=True, exist_ok=True)
    if case.standalone is not None:
        return case.standalone(out, env)
    (out / "logs").mkdir(exist_ok=True)
    for f in [*out.glob("*.npz"), *(out / "logs").glob("*.log")]:
        f.unlink()
    cfg = load_config([], [*case.settings, f"run.duration={case.duration}"])
    cfg = cfg.replace(node_settings(out, case.mode, record=case.record))
    cfg = cfg.replace(run_key_settings(cfg, out))  # the run's own key (the attacker has none)
    run = FaultRun(case, out, env, out / "params.yaml", cfg=cfg)
    run.params.write_text(cfg.to_ros_yaml())
    error = None
    run.operator = Operator(**operator_auth(cfg, "plant"))  # the operator holds the run's key
    try:
        if case.record:
            run.start("recorder", "ehs_sim", "recorder")
        run.start("trajectory", "ehs_control", "trajectory")
        run.start("controller", "ehs_control", "ofnbsmc")
        run.start("plant", "ehs_sim", "plant")
        ok, message = run.arm()
        if not ok:
            raise EhsError(f"the plant refused to arm: {message}")
        run.start_ns = int(cfg["plant"]["ros.start_ns"]) or time.time_ns()
        worker = None
        if case.action is not None:

            def _act() -> None:
                nonlocal error
                try:
                    case.action(run)
                except Exception as err:  # noqa: BLE001 - reported in the table
                    error = err

            worker = threading.Thread(target=_act, daemon=True)
            worker.start()
        deadline = time.monotonic() + timeout
        if worker is not None:  # then the run may hold (lockstep, disarmed): allow 10 s
            worker.join(timeout)
            deadline = min(deadline, time.monotonic() + 10.0)
        while run.procs["plant"].poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        run.close()
        run.operator.close()
        _shm_clean()  # the cases SIGKILL nodes: their shared-memory segments stay behind
    if error is not None:
        return Outcome("error", False, f"{type(error).__name__}: {error}")
    try:
        return _overloaded(run, case.check(run))
    except (OSError, KeyError, ValueError) as err:
        return Outcome("no record", False, f"{type(err).__name__}: {err}")


def _shm_clean() -> None:
    import sys

    fastdds = Path(sys.prefix) / "bin" / "fastdds"
    if fastdds.exists():
        subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False)


def run_suite(
    out_dir: Path,
    cases: Sequence[FaultCase] = CASES,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``cases`` one after the other (each in ``out_dir/<n>``); returns the table rows and
    writes ``faults.json``."""
    env = ament_env()
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH")})
    rows = []
    for i, case in enumerate(cases):
        t0 = time.monotonic()
        outcome = run_case(case, out_dir / f"{i:02d}", env)
        rows.append(
            {
                "fault": case.name,
                "mode": case.mode,
                "expected": case.expected,
                "measured": outcome.reaction,
                "passed": bool(outcome.passed),
                "detail": outcome.detail,
                "inconclusive": outcome.inconclusive,
                "wall_s": round(time.monotonic() - t0, 1),
            }
        )
        if progress is not None:
            progress(i + 1, len(cases))
    (out_dir / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    return rows


#: A suite run may leave at most this many cases inconclusive (a wall-clock case the machine
#: was too loaded to judge, nothing unsafe reached the pump); each is reported, and one more
#: fails the suite: a suite that cannot judge has not passed.
MAX_INCONCLUSIVE = 1


def suite_verdict(rows: Sequence[dict[str, Any]]) -> tuple[bool, list[str]]:
    """(passed, problems) of a suite run: every case passed, or was inconclusive in at most
    :data:`MAX_INCONCLUSIVE` cases; ``problems`` names every failed and inconclusive case."""
    problems = []
    failed = inconclusive = 0
    for r in rows:
        if r["passed"]:
            continue
        what = "INCONCLUSIVE" if r.get("inconclusive") else "FAIL"
        failed += what == "FAIL"
        inconclusive += what == "INCONCLUSIVE"
        problems.append(f"{what} {r['fault']} ({r['mode']}): {r['measured']}; {r['detail']}")
    if inconclusive > MAX_INCONCLUSIVE:
        problems.append(
            f"{inconclusive} cases inconclusive, more than the {MAX_INCONCLUSIVE} allowed: "
            "the suite could not judge the stack"
        )
    return failed == 0 and inconclusive <= MAX_INCONCLUSIVE, problems


def table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`run_suite` rows, and the suite's verdict under it."""
    lines = ["| fault | mode | expected reaction | measured | result |", "|---|---|---|---|---|"]
    for r in rows:
        verdict = "INCONCLUSIVE" if r.get("inconclusive") else "FAIL"
        result = "PASS" if r["passed"] else f"{verdict}: {r['detail']}"
        lines.append(
            f"| {r['fault']} | {r['mode']} | {r['expected']} | {r['measured']} | {result} |"
        )
    ok, _ = suite_verdict(rows)
    n_inc = sum(1 for r in rows if not r["passed"] and r.get("inconclusive"))
    lines += [
        "",
        f"suite: {'PASS' if ok else 'FAIL'} ({sum(r['passed'] for r in rows)} of {len(rows)} "
        f"passed, {n_inc} inconclusive, at most {MAX_INCONCLUSIVE} allowed)",
    ]
    return "\n".join(lines)
