"""Fault cases of the in-process executive (``driver:=sim``) for ``ehs faults``.

Each runs :class:`ehs_control.executive.loop.Executive` with the ``sim`` driver on the wall
clock in this process (the loop the controller node runs in its real-time thread; the node's
ROS side only queues requests into it, as done here), injects one fault and reads the reaction
from the loop's ring rows: the per-tick voltage the pump got.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.laws import Controller
from ehs_control.core.params import load_config
from ehs_control.core.reference import TickSampler
from ehs_control.core.trajectories import trajectory_from_config
from ehs_control.executive.loop import ROW_FIELDS, Executive
from ehs_control.executive.ring import TickRing
from ehs_control.ros.contract import DRIVER_STATES
from ehs_sim.drivers.sim import SimDriver, wall_executive

__all__ = [
    "check_canopen_frozen_encoder",
    "check_in_process_driver_error",
    "check_in_process_estop",
    "check_in_process_nan",
    "frozen_verdict",
]

_COL = {name: i for i, name in enumerate(ROW_FIELDS)}
#: the loop runs this long [s]; the fault comes at FAULT_AT_S
DURATION_S = 1.0
FAULT_AT_S = 0.5
#: a reaction the e-stop case accepts [s]: the conformance suite's bound (a loaded machine's
#: stalls included); what it measures is printed
REACTION_BOUND_S = 1.0


class _FailingSensor(SimDriver):
    """The sim driver whose sensor read raises at FAULT_AT_S; records its power-off."""

    fail_at = round(FAULT_AT_S / 1e-4)
    disabled_after_fail = False
    failed = False

    def read(self, k: int, stamp_ns: int) -> float | None:
        if k >= self.fail_at:
            self.failed = True
            raise OSError("sensor bus timeout (injected)")
        return super().read(k, stamp_ns)

    def disable(self) -> None:
        if self.failed:
            self.disabled_after_fail = True


def _run(
    settings: tuple[str, ...],
    driver_cls: type[SimDriver] = SimDriver,
    during: Callable[[Executive], None] | None = None,
) -> tuple[Executive, np.ndarray, np.ndarray]:
    """One wall-clock run of the loop (C1 PID, armed at start); (executive, stamps, rows)."""
    ex = wall_executive("pid", DURATION_S, settings, driver_cls, ring_rows=1 << 15)
    driver, ring = ex.driver, ex.ring
    loop = threading.Thread(target=ex.run, args=(driver.n_ticks,), name="ehs-rt")
    loop.start()
    if during is not None:
        during(ex)
    loop.join()
    stamps, rows = ring.take()
    return ex, stamps, rows


def _outcome(reaction: str, passed: bool, detail: str = "", inconclusive: bool = False) -> Any:
    from ehs_sim.faults.fault_run import Outcome

    return Outcome(reaction, passed, detail, inconclusive)


def check_in_process_nan(out: Path, env: dict[str, str]) -> Any:
    """NaN angles from the driver for 50 ticks: latched ``measurement`` fault, 0 V after the
    guard's hold (``safety.hold_ticks`` + 1 periods), never a non-finite voltage."""
    del out, env
    at = round(FAULT_AT_S / 1e-4)
    ex, _, rows = _run(
        ("plant.inject.kind=nan", f"plant.inject.at={FAULT_AT_S}", "plant.inject.ticks=50")
    )
    hold = int(ex.csafety.guard.hold_ticks)
    ticks, u = rows[:, _COL["tick"]].astype(int), rows[:, _COL["u_applied"]]
    if not np.all(np.isfinite(u)):
        return _outcome("non-finite voltage applied", False)
    read = int(np.sum((rows[:, _COL["sampled"]] == 1.0) & np.isnan(rows[:, _COL["y_meas"]])))
    if read <= hold and ex.status()["fault"] == "":  # the loop slept through the NaN samples
        return _outcome(
            f"{read} of the 50 NaN samples read", False,
            f"overloaded: the loop ran {ex.counters['ticks']} of {ex.k} periods; nothing "
            "non-finite reached the pump", inconclusive=True,
        )  # fmt: skip
    zero = np.flatnonzero((ticks >= at) & (u == 0.0) & (rows[:, _COL["faulted"]] == 1.0))
    if ex.status()["fault"] != "measurement" or zero.size == 0:
        return _outcome("no fault", False, f"fault {ex.status()['fault']!r}")
    # counted in NaN samples the loop read (a late loop sleeps through some of them)
    nan_read = np.flatnonzero((rows[:, _COL["sampled"]] == 1.0) & np.isnan(rows[:, _COL["y_meas"]]))
    nth = int(np.searchsorted(nan_read, zero[0], side="right"))  # NaN samples up to the fault
    later = rows[zero[0] :, _COL["u_applied"]]
    passed = nth <= hold + 1 and bool(np.all(later == 0.0))
    return _outcome(f"0 V at the NaN sample {nth} read, latched", passed)


def check_in_process_driver_error(out: Path, env: dict[str, str]) -> Any:
    """An exception in the driver's read: the loop stops, the stage is disabled (0 V), the
    ticks before it are kept."""
    del out, env
    ex, _, rows = _run((), _FailingSensor)
    drv = ex.driver
    kept = rows.shape[0]
    passed = (
        "sensor bus timeout" in ex.stopped_early
        and drv.disabled_after_fail
        and not ex.dsafety.armed
        and kept >= drv.fail_at * 0.9
    )
    return _outcome(
        f"loop stopped at tick {ex.k}, stage disabled, {kept} ticks kept", passed, ex.stopped_early
    )


def check_in_process_estop(out: Path, env: dict[str, str]) -> Any:
    """An e-stop queued while running (as the node's /ehs/estop handler does): 0 V from the
    next period on, disarmed; measured from the request to the first 0 V period's stamp."""
    del out, env
    asked: list[int] = []

    def estop(ex: Executive) -> None:
        time.sleep(FAULT_AT_S)
        asked.append(time.time_ns())
        ex.request("estop_on")

    ex, stamps, rows = _run((), during=estop)
    if not asked:
        return _outcome("no e-stop sent", False)
    u, state = rows[:, _COL["u_applied"]], rows[:, _COL["state"]]
    in_estop = np.flatnonzero(state == DRIVER_STATES.index("estop"))
    if in_estop.size == 0 or ex.dsafety.state != "estop":
        return _outcome("never e-stopped", False, f"state {ex.dsafety.state}")
    first = int(in_estop[0])
    # 0 V in the very period the request was applied, and in every one after it
    held = bool(np.all(u[first:] == 0.0)) and bool(np.all(state[first:] == state[first]))
    # a late loop's stamps lag the wall clock: its reaction is then at most a period
    reaction_ms = max(int(stamps[first]) - asked[0], 0) / 1e6
    passed = held and u[first - 1] != 0.0 and reaction_ms <= 1e3 * REACTION_BOUND_S
    detail = "" if held else "a period after the e-stop had a voltage"
    return _outcome(f"0 V {reaction_ms:.2f} ms after the request", passed, detail)


#: The frozen-encoder case: the encoder freezes at this time [s] (C4, low trajectory: the
#: reference rises fast, so the command grows large at once; docs/canopen.md measured 17.9 ms
#: to the fault, 345 V before it); the run is this long (a lockstep canopen402 run takes
#: 20-50 s of a loaded machine per simulated second).
FROZEN_AT_S = 0.5
FROZEN_RUN_S = 0.6
#: The sensor fault's bound after the freeze [s]: docs/canopen.md's worst measured reaction of
#: the motion check (93 ms, at the reference's peaks) with margin.
FROZEN_BOUND_S = 0.1


def _run_canopen(cfg: Any) -> tuple[Executive, np.ndarray, np.ndarray]:
    """One lockstep run of the loop with the ``canopen402`` driver and its simulated drive on
    a virtual bus of its own; (executive, rows, the true angle [rad] read at each tick)."""
    from ehs_control.driver.canopen402 import Canopen402Driver

    drv = Canopen402Driver(cfg.as_dict())
    drv.lockstep = True
    drv.open()
    truth: list[float] = []
    read = drv.read

    def _read(k: int, stamp_ns: int) -> float | None:
        truth.append(float(drv.drive_sim.truth()[0]))
        return read(k, stamp_ns)

    drv.read = _read
    try:
        traj = trajectory_from_config(cfg["trajectory"])
        ctl = Controller(cfg["controller"], traj.peak_speed())
        ring = TickRing(ROW_FIELDS, 1 << 16)
        h = float(cfg["controller"]["period"])
        sampler = TickSampler(traj, h, 0.0)
        ex = Executive(drv, cfg["controller"], cfg["canopen"], sampler, ctl, ring)
        chunks = []
        loop = threading.Thread(target=ex.run, args=(drv.n_ticks,), name="ehs-rt")
        loop.start()
        while loop.is_alive():
            loop.join(0.2)
            chunks.append(ring.take()[1])
        chunks.append(ring.take()[1])
    finally:
        drv.close()
    return ex, np.concatenate(chunks), np.asarray(truth)


def check_canopen_frozen_encoder(out: Path, env: dict[str, str]) -> Any:
    """``canopen402`` (lockstep, C4 on the low trajectory, noise on), the drive's encoder
    frozen at :data:`FROZEN_AT_S`: a sensor fault latches within :data:`FROZEN_BOUND_S`, the
    pump gets 0 V from its tick on, the actuator never leaves its range
    (``safety.angle_limit``, no range-exit fault 0xFF01), 0 ticks of unsafe voltage."""
    del out, env
    cfg = load_config([], [
        "controller.law=ofnbsmc", "trajectory.kind=low", "controller.ros.clock_mode=sim",
        "canopen.safety.arm_on_start=true", "plant.noise.enabled=true",
        f"run.duration={FROZEN_RUN_S}", "plant.inject.drive_fault=frozen_position",
        f"plant.inject.at={FROZEN_AT_S}",
        f"canopen.bus.channel=faults-{time.monotonic_ns()}",  # a bus of this run's own
        # heartbeats with room for a loaded machine (the lockstep loop holds the GIL)
        "canopen.heartbeat.consumer_time=2.0", "canopen.heartbeat.master_time=0.3",
    ])  # fmt: skip
    ex, rows, truth = _run_canopen(cfg)
    return frozen_verdict(ex.stopped_early, rows, truth, cfg)


def frozen_verdict(stopped: str, rows: np.ndarray, truth: np.ndarray, cfg: Any) -> Any:
    """The frozen-encoder case's verdict on the loop's rows and the true angle per tick."""
    h = float(cfg["controller"]["period"])
    t, u = rows[:, _COL["tick"]] * h, rows[:, _COL["u_applied"]]
    state = rows[:, _COL["state"]]
    limit = float(cfg["controller"]["safety.angle_limit"])
    v_limit = float(cfg["canopen"]["safety.voltage_limit"])
    faulted = np.flatnonzero(state == DRIVER_STATES.index("fault"))
    bad = []
    if not np.all(np.isfinite(u)) or np.any(np.abs(u) > v_limit):
        bad.append(f"unsafe voltage: |u| up to {np.nanmax(np.abs(u)):.4g} V, or non-finite")
    armed = DRIVER_STATES.index("armed")
    if np.any((state != armed) & (u != 0.0)):
        bad.append(f"{int(np.sum((state != armed) & (u != 0.0)))} ticks moved while not armed")
    if not stopped.startswith("sensor fault") or faulted.size == 0:
        bad.append(f"no sensor fault latched (stopped: {stopped or 'no'})")
        return _outcome("no reaction", False, "; ".join(bad))
    first = int(faulted[0])
    reaction = float(t[first]) - FROZEN_AT_S
    if reaction > FROZEN_BOUND_S or reaction < 0.0:
        bad.append(f"the fault came {reaction * 1e3:.1f} ms after the freeze")
    if np.any(u[first:] != 0.0):
        bad.append("a voltage after the fault")
    peak = float(np.max(np.abs(truth))) if truth.size else math.inf
    if peak >= limit or "0xFF01" in stopped:
        bad.append(f"the actuator left its range (|angle| up to {peak:.3g} rad)")
    high = float(np.max(np.abs(u[t >= FROZEN_AT_S]))) if np.any(t >= FROZEN_AT_S) else 0.0
    detail = "; ".join(bad) or (
        f"{stopped}; |angle| at most {peak:.3g} rad (range {limit:g}), most |u| after the "
        f"freeze {high:.0f} V, 0 V from the fault on"
    )
    return _outcome(
        f"sensor fault {reaction * 1e3:.1f} ms after the freeze (bound "
        f"{FROZEN_BOUND_S * 1e3:.0f} ms)", not bad, detail,
    )  # fmt: skip


#: The in-process huge-trajectory case: the run's length [s] and when the trajectory comes
#: (in ticks the loop reported done)
HUGE_RUN_S = 3.0
HUGE_AT_TICKS = 5000
#: The periods the loop may skip in the run [s] (a stall longer than MAX_CATCH_UP periods
#: skips the rest: a stalled loop would skip seconds of them)
HUGE_STALL_BOUND_S = 0.5


def _send_when_running(out: Path, data: bytes, operator: Any, sent: list[int]) -> None:
    """Publish ``data`` on /controller/joint_trajectory once the loop reports
    :data:`HUGE_AT_TICKS` ticks done (``run.progress``); the system time of the send in
    ``sent``."""
    import json

    progress = out / "run.progress"
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        try:
            if json.loads(progress.read_text())["done"] >= HUGE_AT_TICKS:
                break
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    else:
        return
    from ehs_sim.faults.actions import publish_on

    sent.append(time.time_ns())
    publish_on(operator, "/controller/joint_trajectory", data)


def check_in_process_huge_trajectory(out: Path, env: dict[str, str]) -> Any:
    """``ehs up --driver sim`` (the in-process executive, wall clock, PID) given a
    JointTrajectory of ten times ``ros.max_trajectory_points`` while the pump runs: refused
    (counted as oversized, the reason logged), the loop runs on (at most
    :data:`HUGE_STALL_BOUND_S` of periods skipped, armed throughout, not stopped early), 0
    ticks of unsafe voltage."""
    from ehs_sim.faults.actions import HUGE_POINTS, slow_trajectory
    from ehs_sim.log.reader import read_log
    from ehs_sim.stack.in_process import up_in_process
    from ehs_sim.stack.operator import Operator

    data = slow_trajectory(HUGE_POINTS)
    cfg = load_config([], ["controller.law=pid", f"run.duration={HUGE_RUN_S}"])
    sent: list[int] = []
    operator = Operator()  # joined before the nodes start (joining mid-run stalls them)
    try:
        sender = threading.Thread(target=_send_when_running, args=(out, data, operator, sent),
                                  daemon=True)  # fmt: skip
        sender.start()
        up = up_in_process(cfg, out, "sim", mode="wall", env=env, plots=False)
        sender.join(10.0)
    finally:
        operator.close()
    log = read_log(out / "run.mcap")
    return huge_in_process_verdict(log, up.result.stopped_early, sent, out, cfg)


def huge_in_process_verdict(log: Any, stopped: str, sent: list[int], out: Path, cfg: Any) -> Any:
    """The in-process huge-trajectory case's verdict on its MCAP log."""
    from ehs_control.ros import wire
    from ehs_control.ros.contract import TOPIC_DRIVER_STATE
    from ehs_sim.faults.actions import HUGE_POINTS

    meta = log.metadata.get("ehs_executive", {})
    h = float(cfg["controller"]["period"])
    drv = np.array([wire.decode_float64_array(m.data)[1][:4]
                    for m in log.messages.get(TOPIC_DRIVER_STATE, ())])  # fmt: skip
    bad = []
    if not sent:
        return _outcome("not sent", False, "the loop never reported its first ticks")
    if meta.get("oversized_trajectories") != "1" or meta.get("refused_trajectories") != "1":
        bad.append(f"not refused as oversized ({meta.get('oversized_trajectories')} "
                   f"oversized, {meta.get('refused_trajectories')} refused)")  # fmt: skip
    text = (out / "logs" / "controller.log").read_text()
    if f"{HUGE_POINTS} points" not in text:
        bad.append("the refusal's reason was not logged")
    if stopped:
        bad.append(f"stopped early: {stopped}")
    if drv.size == 0:
        return _outcome("no driver rows", False, "; ".join(bad))
    # a late loop catches up over up to MAX_CATCH_UP missed periods (their rows are logged);
    # a longer stall skips periods (no rows for them)
    ticks = np.round(drv[:, 0] / h).astype(np.int64)
    gap = float(np.max(np.diff(ticks))) * h if ticks.size > 1 else 0.0
    skipped = int(meta.get("skipped_periods", 0)) * h
    if max(gap, skipped) > HUGE_STALL_BOUND_S:
        bad.append(f"the loop skipped {skipped * 1e3:.1f} ms of periods (largest gap in its "
                   f"rows {gap * 1e3:.1f} ms)")  # fmt: skip
    u, state = drv[:, 2], drv[:, 3]
    armed = DRIVER_STATES.index("armed")
    limit = float(cfg["plant"]["safety.voltage_limit"])
    if not np.all(np.isfinite(u)) or np.any(np.abs(u) > limit):
        bad.append("a non-finite voltage or one beyond the limit")
    first = np.flatnonzero(state == armed)
    if first.size == 0 or np.any(state[first[0] :] != armed):
        bad.append("the driver left armed (a fault, a stall)")
    if np.any((state != armed) & (u != 0.0)):
        bad.append("a voltage while not armed")
    detail = "; ".join(bad) or (
        f"refused; {meta.get('skipped_periods')} periods skipped, "
        f"{meta.get('missed_deadlines')} caught up, armed throughout"
    )
    return _outcome(f"refused {meta.get('refused_trajectories')}, {skipped * 1e3:.1f} ms "
                    "of periods skipped", not bad, detail)  # fmt: skip
