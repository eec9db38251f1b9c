"""The run verdict: did the run control what it reports? (docs/verdict.md)

``metrics.json["valid"]`` is true only when every check below holds; ``verdict_reasons`` names
each one that failed, as ``"<code>: <detail>"`` with ``<code>`` one of :data:`REASONS`:

- ``diverged``: the plant left its angle range or went non-finite (``stable`` false);
- ``stopped early``: the run ended before its duration for another reason (interrupted, timed
  out, a node or the driver stopped it);
- ``short``: the record holds fewer ticks than ``run.duration`` asks for;
- ``controller idle``: the controller computed no command at all;
- ``missed periods``: the controller computed no command in more than
  :data:`MAX_MISSED_SHARE` of the run's periods (wall clock) or left a tick unanswered
  (lockstep);
- ``disarmed``: the actuator side was not armed for some tick of the evaluated run;
- ``saturated``: the applied voltage sat at the voltage limit in more than
  :data:`MAX_SATURATED_SHARE` of the ticks (the limit set the command, not the law);
- ``fault``: a watchdog or fault latched during the run (the pump was held at 0 V);
- ``rmse not finite``: the RMSE is missing or not finite.

``stable`` keeps its narrow meaning beside it: the angle never left ``plant.limits.angle`` and
stayed finite (:func:`diverged`). A diverged run is invalid; a study counts it as a result
(:func:`ran`), not as a run that did not run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "EXIT_INVALID_RUN",
    "LoopEvidence",
    "MAX_MISSED_SHARE",
    "REASONS",
    "diverged",
    "ran",
    "record_evidence",
    "saturated_ticks",
    "stack_evidence",
    "summary_line",
    "verdict",
]

#: wall clock: the largest share of the run's periods in which the controller may compute no
#: command (late, skipped, or not running) for the run to be valid
MAX_MISSED_SHARE = 0.05

#: a stack's run: the largest share of ticks the applied |u| may sit at the voltage limit
MAX_SATURATED_SHARE = 0.05

#: exit status of ``ehs up``, ``simulate``, ``report``, ``rerun``, the studies and the benches
#: when a run is invalid (2 = bad input, 3 = damaged files, 4 = ``reproduce --strict`` checks)
EXIT_INVALID_RUN = 5

REASONS = (
    "diverged",
    "stopped early",
    "short",
    "controller idle",
    "missed periods",
    "disarmed",
    "saturated",
    "fault",
    "rmse not finite",
)

#: what the stop messages of a run that left its range say (engine, plant, simulated drive)
_DIVERGED_MARKS = ("left its range", "plant_range", "the loop is unstable")


@dataclass
class LoopEvidence:
    """What a stack's (or a log's) records say about its control loop over the evaluated run.

    ``mode``: ``sim`` (lockstep) or ``wall``. ``periods``: ticks of the evaluated run.
    ``commanded``: of those, the ticks the controller computed a command for. ``disarmed``:
    ticks the actuator side was not armed, ``disarm_reason`` why (the driver's last reason).
    ``fault``: the code of a fault / watchdog latched during the run ('' = none).
    ``saturated``: ticks the applied |u| sat at ``limit_v`` [V] (:func:`saturated_ticks`).
    """

    mode: str
    periods: int
    commanded: int
    disarmed: int = 0
    disarm_reason: str = ""
    fault: str = ""
    saturated: int = 0
    limit_v: float = math.inf


def diverged(stopped_early: str | None, phi: np.ndarray | None, angle_limit: float) -> bool:
    """True when the run left its angle range: a stop message that says so, or a recorded
    true angle with |phi| >= ``angle_limit`` [rad] or infinite (NaN rows are unrecorded)."""
    text = stopped_early or ""
    if any(mark in text for mark in _DIVERGED_MARKS):
        return True
    if phi is None or np.size(phi) == 0:
        return False
    return bool(np.any(np.abs(np.asarray(phi, dtype=float)) >= angle_limit))


def verdict(
    metrics: Mapping[str, Any],
    *,
    is_diverged: bool,
    ticks: int,
    expected: int,
    loop: LoopEvidence | None = None,
) -> dict[str, Any]:
    """``{"valid": bool, "verdict_reasons": [...]}`` of a run (the module's checks).

    ``metrics``: its ``rmse_deg`` and ``stopped_early`` are read. ``ticks`` / ``expected``:
    the run's ticks and the ticks ``run.duration`` asks for. ``loop``: None for the offline
    engine, which runs the law every period by construction (a ``run.miss_*`` schedule is the
    experiment, not a failure).
    """
    reasons: list[str] = []
    stopped = metrics.get("stopped_early")
    if is_diverged:
        reasons.append(f"diverged: {stopped or 'the angle left plant.limits.angle'}")
    elif stopped:
        reasons.append(f"stopped early: {stopped}")
    elif ticks < expected:
        reasons.append(f"short: {ticks} of the {expected} ticks run.duration asks for")
    if loop is not None:
        reasons += _loop_reasons(loop)
    rmse = metrics.get("rmse_deg")
    if rmse is None or not math.isfinite(rmse):
        reasons.append("rmse not finite: the RMSE is missing or not finite")
    return {"valid": not reasons, "verdict_reasons": reasons}


def _loop_reasons(loop: LoopEvidence) -> list[str]:
    """The reasons a stack's loop gives (see :class:`LoopEvidence`)."""
    out: list[str] = []
    n = max(loop.periods, 0)
    missing = max(n - loop.commanded, 0)
    if n and loop.commanded <= 0:
        out.append(f"controller idle: it computed no command in the run's {n} periods")
    elif loop.mode == "wall" and n and missing > MAX_MISSED_SHARE * n:
        out.append(
            f"missed periods: no command computed in {missing} of {n} periods "
            f"({100 * missing / n:.1f} % > {100 * MAX_MISSED_SHARE:g} %)"
        )
    elif loop.mode != "wall" and missing:
        out.append(f"missed periods: {missing} of {n} lockstep ticks had no command")
    if loop.disarmed:
        why = f" (last disarm reason: {loop.disarm_reason})" if loop.disarm_reason else ""
        out.append(
            f"disarmed: the actuator side was not armed for {loop.disarmed} of {n} ticks{why}"
        )
    if n and loop.saturated > MAX_SATURATED_SHARE * n:
        out.append(
            f"saturated: |u| at the {loop.limit_v:g} V limit in {loop.saturated} of {n} ticks "
            f"({100 * loop.saturated / n:.1f} % > {100 * MAX_SATURATED_SHARE:g} %): the limit, "
            "not the law, set the command"
        )
    if loop.fault:
        out.append(f"fault: {loop.fault} latched during the run (pump held at 0 V)")
    return out


def record_evidence(
    mode: str,
    states: np.ndarray,
    commanded: int,
    armed_index: int,
    disarm_reason: str = "",
    fault: str = "",
) -> LoopEvidence:
    """:class:`LoopEvidence` from the actuator side's per-tick safety states (``states``: one
    value per tick of the run, ``armed_index`` = armed; NaN = not known, counted as armed) and
    the number of ticks the controller ``commanded``."""
    s = np.asarray(states, dtype=float)
    disarmed = int(np.count_nonzero(np.isfinite(s) & (s != armed_index)))
    return LoopEvidence(mode, int(s.size), int(commanded), disarmed, disarm_reason, fault)


def stack_evidence(
    mode: str,
    plant: Mapping[str, np.ndarray],
    controller: Mapping[str, np.ndarray] | None,
    plant_counters: Mapping[str, Any],
    controller_counters: Mapping[str, Any],
    armed_index: int,
    period_ns: int,
) -> LoopEvidence:
    """:class:`LoopEvidence` of a topic stack from its nodes' full-rate records (``plant``:
    tick, stamp_ns, state per plant tick; ``controller``: tick, stamp_ns, faulted per computed
    command, or None). A plant tick counts as commanded when the controller computed a command
    for it: the same tick in lockstep; in wall mode, controller rows stamped within the plant's
    span (both on the system clock) count, up to one per plant tick. ``fault``: the controller's
    latched fault code, when a row of the run was computed under it."""
    ptick = np.asarray(plant["tick"], dtype=np.int64)
    n = int(ptick.size)
    commanded, fault = 0, ""
    if controller is not None and np.size(controller["tick"]) and n:
        ctick = np.asarray(controller["tick"], dtype=np.int64)
        if mode == "wall":
            stamps = np.asarray(plant["stamp_ns"], dtype=np.int64)
            cst = np.asarray(controller["stamp_ns"], dtype=np.int64)
            inside = (cst >= stamps[0] - period_ns // 2) & (cst <= stamps[-1] + period_ns // 2)
        else:
            inside = np.isin(ctick, ptick)
        commanded = min(int(np.unique(ctick[inside]).size), n)
        faulted = np.asarray(controller.get("faulted", np.zeros(ctick.size)), dtype=float)
        if np.any(faulted[inside] > 0):
            fault = str(controller_counters.get("fault") or "a controller fault")
    reason = str(plant_counters.get("disarm_reason") or "")
    return record_evidence(mode, plant["state"], commanded, armed_index, reason, fault)


def saturated_ticks(u: np.ndarray, limits: Sequence[float]) -> tuple[int, float]:
    """(ticks whose applied |u| [V] is at the smallest of ``limits``, that limit); (0, inf)
    when no limit is finite."""
    finite = [float(x) for x in limits if math.isfinite(float(x)) and float(x) > 0]
    if not finite or np.size(u) == 0:
        return 0, math.inf
    limit = min(finite)
    a = np.abs(np.asarray(u, dtype=float))
    return int(np.count_nonzero(a >= limit * (1 - 1e-9))), limit


def ran(metrics: Mapping[str, Any]) -> bool:
    """The run ran: valid, or invalid only because it diverged (a study's result, not a run
    that did not run)."""
    reasons: Sequence[str] | str = metrics.get("verdict_reasons") or ()
    if isinstance(reasons, str):  # a study's row: joined with "; "
        reasons = reasons.split("; ")
    if metrics.get("valid", True):
        return True
    return all(r.startswith(("diverged", "rmse not finite")) for r in reasons) and not (
        metrics.get("stable", True)
    )


def summary_line(metrics: Mapping[str, Any]) -> str:
    """One line for a command's output: ``verdict: VALID`` or ``verdict: INVALID (reasons)``."""
    if metrics.get("valid"):
        return f"verdict: VALID (stable {metrics.get('stable')})"
    reasons = "; ".join(metrics.get("verdict_reasons") or ["no verdict"])
    return f"verdict: INVALID ({reasons}); stable {metrics.get('stable')}"
