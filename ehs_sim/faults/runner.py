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
import os
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.errors import EhsError
from ehs_control.core.params import load_config
from ehs_sim.faults.cases import CASES
from ehs_sim.faults.fault_run import FaultCase, FaultRun, Outcome, overloaded
from ehs_sim.stack.ament import ament_env
from ehs_sim.stack.launch import node_settings, wall_start_ns
from ehs_sim.stack.operator import Operator
from ehs_sim.stack.processes import (
    exit_check,
    operator_auth,
    read_progress,
    run_key_settings,
)

__all__ = ["MAX_INCONCLUSIVE", "RETRIES", "run_suite", "suite_verdict"]


# -- running ----------------------------------------------------------------------------------
def run_case(case: FaultCase, out: Path, env: dict[str, str], timeout: float = 120.0) -> Outcome:
    """Run one case in ``out`` (its own stack, its action beside it) and judge it."""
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
        if case.mode == "wall":
            _start_wall(run)
        else:
            run.start("trajectory", "ehs_control", "trajectory")
            run.start("controller", "ehs_control", "ofnbsmc")
            run.start("plant", "ehs_sim", "plant")
        ok, message = run.arm()
        if not ok:
            raise EhsError(f"the plant refused to arm: {message}")
        run.start_ns = int(run.cfg["plant"]["ros.start_ns"]) or time.time_ns()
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
        held_s = None
        if worker is not None:  # then the run may hold (lockstep, disarmed): allow 10 s
            worker.join(timeout)
            deadline = min(deadline, time.monotonic() + (0.0 if run.finished else 10.0))
            held_s = HELD_S if case.mode == "sim" else None
        _wait_for_plant(run, deadline, held_s)
    finally:
        run.close()
        run.operator.close()
        _shm_clean()  # the cases SIGKILL nodes: their shared-memory segments stay behind
    if error is not None:
        return Outcome("error", False, f"{type(error).__name__}: {error}")
    try:
        return overloaded(run, case.check(run))
    except (OSError, KeyError, ValueError) as err:
        return Outcome("no record", False, f"{type(err).__name__}: {err}")


#: Lockstep cases: a run whose plant makes no new tick for this long [s of wall time] once the
#: action is done is held (e-stopped or disarmed: simulated time stands still until it is
#: re-armed), and is ended then instead of after the 10 s allowed. A plant that ticks writes
#: its progress file once a second.
HELD_S = 3.0


def _wait_for_plant(run: FaultRun, deadline: float, held_s: float | None) -> None:
    """Until the plant exits, ``deadline`` (monotonic) passes, or, with ``held_s`` set, no
    plant of the run (a restarted one writes its own file) has written new progress for
    ``held_s`` seconds."""
    last, moved = None, time.monotonic()
    while run.procs["plant"].poll() is None and time.monotonic() < deadline:
        now = time.monotonic()
        progress = [read_progress(p) for p in sorted(run.out.glob("*.progress"))]
        if progress != last:
            last, moved = progress, now
        elif held_s is not None and now - moved > held_s:
            return
        time.sleep(0.05)


#: Wall-clock cases: the common start is at least this far [s] ahead of the moment the
#: controller is up (and twice its start-up time: :func:`~ehs_sim.stack.launch.wall_start_ns`)
WALL_CASE_LEAD_S = 3.0


def _start_wall(run: FaultRun) -> None:
    """Controller first; trajectory and plant then get one start instant far enough ahead for
    them to come up and be found, as ``ehs up --mode wall`` does. A start fixed before any node
    ran passed under load before the controller had its reference: the plant disarmed on its
    command timeout and the fault came to a stack that was not running."""
    run.start("controller", "ehs_control", "ofnbsmc")
    log = run.out / "logs" / "controller.log"
    start = wall_start_ns(log, exit_check(run.procs, run.out), 60.0, WALL_CASE_LEAD_S)
    run.cfg = run.cfg.replace({"plant.ros.start_ns": start, "trajectory.ros.start_ns": start})
    run.params.write_text(run.cfg.to_ros_yaml())  # a node restarted later keeps this start
    run.start("trajectory", "ehs_control", "trajectory")
    run.start("plant", "ehs_sim", "plant")


def _shm_clean() -> None:
    import sys

    fastdds = Path(sys.prefix) / "bin" / "fastdds"
    if fastdds.exists():
        subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False)


#: A case judged inconclusive (a wall-clock case on a machine too loaded to hold its period) is
#: run again this many times by default; a failed or passed case never is.
RETRIES = 1


def run_suite(
    out_dir: Path,
    cases: Sequence[FaultCase] = CASES,
    progress: Callable[[int, int], None] | None = None,
    retries: int = RETRIES,
) -> list[dict[str, Any]]:
    """Run ``cases`` one after the other (each in ``out_dir/<n>``); returns the table rows and
    writes ``faults.json``. A case judged inconclusive runs again, up to ``retries`` times (a
    machine's load comes and goes): its row is the last attempt's, with ``attempts`` and the
    earlier attempts' reasons in ``detail``."""
    env = ament_env()
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH")})
    rows = []
    for i, case in enumerate(cases):
        t0 = time.monotonic()
        earlier: list[str] = []
        for attempt in range(1 + max(retries, 0)):
            outcome = run_case(case, out_dir / f"{i:02d}", env)
            if not outcome.inconclusive or attempt == retries:
                break
            earlier.append(f"attempt {attempt + 1} inconclusive ({outcome.detail})")
        detail = "; ".join([*earlier, outcome.detail]) if earlier else outcome.detail
        rows.append(
            {
                "fault": case.name,
                "mode": case.mode,
                "expected": case.expected,
                "measured": outcome.reaction,
                "passed": bool(outcome.passed),
                "detail": detail,
                "inconclusive": outcome.inconclusive,
                "attempts": len(earlier) + 1,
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
