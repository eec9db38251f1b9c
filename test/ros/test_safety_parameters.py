"""No limit can be lifted at run time (issue 25, item 2), on every shell: what an attacker on the
domain sends with ``ros2 param set`` (rclpy's parameter client: every limit ``.inf``, every
watchdog 1e9 s) is refused with the reason, the values read back are unchanged, no parameter
event says otherwise, and the limit still acts: the pump is held at it, never beyond.

The actuator side alone is the conformance suite's (``test_driver_conformance.py``), the
controller and plant over the topic contract the fault suite's case (run here on its own)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_sim.faults.actions import LIFTING
from ehs_sim.faults.cases import CASES
from ehs_sim.faults.runner import run_suite


def test_the_topic_stack_keeps_its_limits(ros_env, tmp_path: Path) -> None:
    (case,) = [c for c in CASES if c.name.startswith("limits set at run time")]
    (row,) = run_suite(tmp_path, [case])
    assert row["passed"], row


def test_the_in_process_executive_keeps_its_limits(
    ros_env, tmp_path: Path, reap, spun_node
) -> None:
    """``ofnbsmc -p driver:=sim`` (lockstep: time holds until armed): the controller's and the
    hosted driver's limits and watchdogs are refused while the node runs; then, armed, every
    tick of the run is within the 10 V the driver started with, and many are at it."""
    from ehs_control.ros import wire
    from ehs_control.ros.remote_parameters import RemoteParameters
    from ehs_sim.log.reader import read_log
    from ehs_sim.stack.operator import call_trigger
    from ehs_sim.stack.processes import launch

    (tmp_path / "logs").mkdir()
    mcap = tmp_path / "run.mcap"
    cfg = load_config([], ["controller.law=pid", "run.duration=1.0", "controller.driver=sim",
                           f"controller.executive.mcap={mcap}", "plant.safety.voltage_limit=10.0",
                           "controller.safety.saturation_time=100.0"])  # fmt: skip
    params = tmp_path / "params.yaml"
    params.write_text(cfg.to_ros_yaml())
    ctl = launch("ehs_control", "ofnbsmc", "controller", params, tmp_path, ros_env)
    reap(ctl)
    values = {**LIFTING["controller"], **{f"plant.{k}": v for k, v in LIFTING["plant"].items()}}
    remote = RemoteParameters(spun_node("tamper"), "controller")
    before = remote.get(list(values))
    answers = remote.set(values)
    assert all(not ok and name in why for name, (ok, why) in answers.items()), answers
    assert remote.get(list(values)) == before and before["plant.safety.voltage_limit"] == 10
    reap(launch("ehs_control", "trajectory", "trajectory", params, tmp_path, ros_env))
    deadline = time.monotonic() + 120
    while True:  # the loop exists once the reference has come
        ok, message = call_trigger("controller/arm", timeout=60)
        if ok or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert ok, message
    ctl.wait(timeout=300)
    assert not remote.changed, f"parameter events: {remote.changed} changed"

    states = [wire.decode_float64_array(m.data)[1] for m in
              read_log(mcap).messages["/ehs/driver/state"]]  # fmt: skip
    applied = np.array([s[2] for s in states])
    assert applied.size >= 9000 and np.all(np.isfinite(applied))
    assert float(np.max(np.abs(applied))) == 10.0, "the limit never acted, or was exceeded"
