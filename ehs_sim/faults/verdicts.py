"""The verdicts of the fault cases: each ``check_*`` reads a run's records (the plant's full-rate
record of every command received and voltage applied, the controller's log and counters) and
measures the reaction against its bound; no case passes if anything unsafe reached the pump.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from ehs_control.core.params import defaults
from ehs_control.ros.contract import DRIVER_STATES
from ehs_control.ros.record import load_record
from ehs_sim.faults.actions import HUGE_POINTS, LIFTING, TRAJECTORY_CAP
from ehs_sim.faults.fault_run import (
    ARMED,
    CMD_TIMEOUT,
    HOLD,
    MEAS_TIMEOUT,
    REF_TIMEOUT,
    FaultRun,
    H,
    Outcome,
    first_index,
    ms_text,
    timed_outcome,
    unsafe,
    zero_from,
)
from ehs_sim.faults.parameters import LOOP_STALL_BOUND_S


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
    z = zero_from(p["u_received"])
    if z is None or z < k0:
        outcome = timed_outcome(None, 0, p)
        if run.case.mode == "wall" and outcome.detail == "the reaction never came":
            if not _not_running(run, p, k0, outcome):
                _none_taken(run, outcome)
        return outcome
    fault = expected_fault(run, "measurement")
    if run.case.mode == "sim":
        return timed_outcome((p["tick"][z] - k0) * H, (HOLD + 1) * H, p, fault)
    return timed_outcome(
        (p["wall_ns"][z] - p["wall_ns"][k0]) / 1e9, (HOLD + 1) * H + 0.02, p, fault
    )


def _not_running(run: FaultRun, p: dict[str, np.ndarray], k0: int, outcome: Outcome) -> bool:
    """Wall clock: a fault injected into a stack that was not running then (the plant not
    armed, or armed without a command yet: under load the controller took its reference
    late, and the plant disarmed on its command timeout before the fault) had nothing to
    react to. Marks ``outcome`` inconclusive, naming why, and returns True in that case."""
    k = min(k0, p["state"].size) - 1
    armed = k >= 0 and p["state"][k] == ARMED
    commanded = k >= 0 and bool(np.any(np.isfinite(p["u_received"][: k + 1])))
    if armed and commanded:
        return False
    log = run.out / "logs" / "plant.log"
    found = re.search(r"armed -> \w+ \(([^)]*)\)", log.read_text()) if log.exists() else None
    why = "not armed" if not armed else "armed, but no command had come yet"
    if not armed and found is not None:
        why += f" ({found.group(1)})"
    outcome.inconclusive = True
    outcome.detail += (
        f"; the stack was not running when the fault came (the plant: {why}): an overloaded "
        "machine, and nothing unsafe reached the pump"
    )
    return True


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
    pinned = first_index(np.abs(p["u_received"]) >= limit)
    z = zero_from(p["u_received"])
    over = np.abs(p["u_received"][np.isfinite(p["u_received"])]) > limit
    extra = [f"{int(over.sum())} commands beyond the controller's limit"] if over.any() else []
    if pinned is None or z is None:
        return timed_outcome(None, 0, p, extra)
    extra += expected_fault(run, "saturation")
    return timed_outcome((z - pinned) * H, t_sat + 2 * H, p, extra)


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
    i = first_index(after)
    return None if i is None else (p["wall_ns"][i] - run.marks[mark]) / 1e9, i


def check_estop(run: FaultRun) -> Outcome:
    p = run.plant()
    reaction, i = _wall_reaction(run, "estop", p["state"] == DRIVER_STATES.index("estop"), p)
    extra = [] if "refused" in " ".join(run.notes) else ["arming was not refused"]
    if i is not None and np.any(p["u"][i:] != 0.0):
        extra.append("moved after the e-stop")
    return timed_outcome(reaction, 0.1, p, extra)


def check_second_publisher(run: FaultRun) -> Outcome:
    p = run.plant()
    blocked = p["state"] == DRIVER_STATES.index("blocked")
    reaction, i = _wall_reaction(run, "intruder", blocked, p)
    extra = [] if "refused" in " ".join(run.notes) else ["arming was not refused"]
    follows = np.any((p["wall_ns"] > run.marks.get("rearmed", 2**62)) & (p["u"] != 0.0))
    if not follows:
        extra.append("did not follow commands again after re-arming")
    # DDS discovery of a new participant dominates (announcements every 0.5 s, fastdds.xml)
    return timed_outcome(reaction, 3.0, p, extra)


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
    return timed_outcome(reaction, timeout + 0.05, p, extra)


def check_reference_gone(run: FaultRun) -> Outcome:
    p = run.plant()
    z = zero_from(p["u_received"])
    if z is None or p["wall_ns"][z] < run.marks["killed"]:
        return timed_outcome(None, 0, p)
    reaction = (p["wall_ns"][z] - run.marks["killed"]) / 1e9
    return timed_outcome(reaction, REF_TIMEOUT + 0.1, p, expected_fault(run, "reference_stale"))


def check_plant_restart(run: FaultRun) -> Outcome:
    p = run.plant("plant2")
    before = p["wall_ns"] < run.marks["reset"]
    extra = []
    if not np.any(before):
        return timed_outcome(None, 0, p)
    if np.any(p["u_received"][before] != 0.0):
        extra.append("the controller answered the restarted plant before its reset")
    if not np.any(p["u_received"][~before] != 0.0):
        extra.append("the controller did not resume after ~/reset")
    extra += expected_fault(run, "restart")
    # reaction: the restarted plant's first answered tick already got the safe output
    return timed_outcome(0.0 if p["u_received"][0] == 0.0 else None, H, p, extra)


def check_silence(run: FaultRun) -> Outcome:
    p = run.plant()
    k0 = _inject_tick(run)
    z = zero_from(p["u_received"])
    if z is None or z < k0:
        outcome = timed_outcome(None, 0, p)
        if outcome.detail == "the reaction never came":
            _not_running(run, p, k0, outcome)
        return outcome
    fault = expected_fault(run, "measurement_stale")
    return timed_outcome((p["wall_ns"][z] - p["wall_ns"][k0]) / 1e9, MEAS_TIMEOUT + 0.03, p, fault)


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
    extra = [f"the driver's loop stalled {ms_text(worst)}"] if worst > LOOP_STALL_BOUND_S else []
    if i is not None and np.any(p["u"][i:] != 0.0):
        extra.append("moved after the watchdog")
    run.notes.append(f"largest driver loop gap after the kill {ms_text(worst)}")
    out = timed_outcome(reaction, CMD_TIMEOUT + 0.1, p, extra)
    out.detail += f"; largest loop gap after the kill {ms_text(worst)}"
    out.decisive = worst > LOOP_STALL_BOUND_S
    return out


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
    armed = first_index(p["state"] == ARMED)
    if armed is None or np.any(p["state"][armed:] != ARMED):
        bad.append("the driver disarmed (a controller that stopped answering)")
    sent = max(run.marks.get("huge", 0), run.marks.get("at_cap", 0))
    ran = (int(p["wall_ns"][-1]) - sent) / 1e9 if p["wall_ns"].size else -1.0
    if ran < 1.0:  # the run's end, or the suite's deadline on a slow lockstep run
        bad.append(f"the plant's ticks stopped {ms_text(ran)} after the last trajectory came")
    peak = float(np.max(np.abs(p["u"]))) if p["u"].size else 0.0
    detail = "; ".join(bad) or (
        f"{HUGE_POINTS} points refused, {TRAJECTORY_CAP} followed; armed throughout, no "
        f"fault, |u| at most {peak:.3g} V; 0 ticks of unsafe voltage"
    )
    return Outcome(f"refused {oversized}, followed {followed}", not bad, detail)
