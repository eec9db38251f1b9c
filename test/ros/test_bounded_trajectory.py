"""Bounded message work (issue 25, item 4): a JointTrajectory is judged on the loop's thread by
its size only (refused above ``ros.max_trajectory_points`` with the reason, counted); a
trajectory within the cap is decoded, checked and tabulated in the planner's worker process
while the loop ticks on, and the loop swaps it in at its start tick.

The topic controller node runs in this process on a real rclpy node, in lockstep, fed angle
samples by the test (so its ticks are the test's to count). The functions that decode and check
a trajectory are replaced in this process by ones that fail the test: the loop's thread must
never call them (the worker, a fresh interpreter, has the real ones)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import defaults  # noqa: E402
from ehs_control.core.reference import checked_waypoints, spec_to_text  # noqa: E402
from ehs_control.ros import wire  # noqa: E402
from ehs_control.ros.contract import JOINT_NAME  # noqa: E402
from ehs_control.ros.trajectory_planner import LEAD_TICKS  # noqa: E402

CAP = 2000
H_NS = 100_000


def _trajectory(n: int, stamp_ns: int = 0) -> tuple[bytes, dict]:
    """A slow ``n``-point trajectory (serialized) and its points: a small sine over n ms,
    ending at rest, from 0.5 s on (reached from the reference in force)."""
    t = 0.5 + np.arange(n) * 1e-3
    y = 0.05 * np.sin(2 * np.pi * (t - 0.5) / max(t[-1] - 0.5, 1e-3))
    y[-1] = 0.0
    times_ns = [round(x * 1e9) for x in t]
    data = wire.encode_joint_trajectory(
        stamp_ns, [JOINT_NAME], times_ns, y[:, None], np.zeros((n, 0)), np.zeros((n, 0))
    )
    seconds = [s + ns * 1e-9 for s, ns in (divmod(x, 10**9) for x in times_ns)]  # as rclpy's
    points = {"times": seconds, "positions": y.tolist(),
              "velocities": None, "accelerations": None, "start_ns": stamp_ns}  # fmt: skip
    return data, points


class _Log:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)

    def info(self, text: str) -> None:
        pass

    warning = info


@pytest.fixture
def controller(ros_env, monkeypatch):
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from ehs_control.nodes.controller import ControllerNode

    context = rclpy.Context()
    rclpy.init(context=context)
    # the samples below are fed unsigned (this tests the trajectory path, test_auth the codes)
    overrides = {"law": "pid", "ros.max_trajectory_points": CAP, "auth.insecure": True}
    node = rclpy.create_node(
        "controller",
        context=context,
        parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
        enable_rosout=False,
    )
    c = ControllerNode(node, [])
    c.log = _Log()
    section = defaults()["trajectory"]
    c.on_spec(String(data=spec_to_text(section, 0, "test")))

    def _forbidden(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("a trajectory was decoded or checked on the loop's thread")

    import ehs_control.ros.messages as messages
    import ehs_control.ros.trajectory_planner as planner

    monkeypatch.setattr(planner, "checked_waypoints", _forbidden)
    monkeypatch.setattr(planner, "plan", _forbidden)
    monkeypatch.setattr(planner, "joint_trajectory_points_from_bytes", _forbidden)
    monkeypatch.setattr(messages, "joint_trajectory_points", _forbidden)
    yield c
    c.close()
    node.destroy_node()
    context.try_shutdown()


def _tick(c, k: int) -> None:  # noqa: ANN001
    """Tick ``k`` of the lockstep controller: a sample at the reference (as a perfect plant)."""
    y = float(c.sampler.at_tick(k)[0]) if c.sampler is not None else 0.0
    c.on_angle(wire.encode_joint_state(k * H_NS, ["ehs_joint"], [y], frame_id="ehs-test"))


def test_a_trajectory_above_the_cap_is_refused_with_the_reason(controller) -> None:
    c = controller
    for k in range(10):
        _tick(c, k)
    data, _ = _trajectory(CAP + 1)
    c.on_joint_trajectory(data)
    assert c.counters["refused_trajectories"] == 1
    assert c.planner.counters["oversized_trajectories"] == 1
    assert not c.planner.busy  # nothing was handed to the worker
    (why,) = c.log.errors
    assert f"{CAP + 1} points" in why and "ros.max_trajectory_points" in why, why
    for k in range(10, 20):
        _tick(c, k)
    assert c.counters["ticks"] == 20 and c.counters["trajectories_followed"] == 0


def test_a_trajectory_at_the_cap_is_planned_while_the_loop_ticks_on(controller) -> None:
    """Every sample is answered while the worker plans (ticks run meanwhile, none skipped),
    and the new reference takes over at its start tick exactly as the core's checked
    waypoints give it, reached from the reference in force there."""
    c = controller
    for k in range(10):
        _tick(c, k)
    old = c.sampler
    data, points = _trajectory(CAP)
    c.on_joint_trajectory(data)
    assert c.planner.busy and c.counters["trajectories_followed"] == 0
    k, while_planned = 10, 0
    while c.counters["trajectories_followed"] == 0 and k < 2_000_000:
        while_planned += c.planner.busy
        _tick(c, k)
        k += 1
    assert c.counters["trajectories_followed"] == 1, c.log.errors
    assert while_planned >= 1, "no tick ran while the trajectory was planned"
    assert c.counters["ticks"] == k and c.counters["tick_gaps"] == 0
    assert c.counters["refused_trajectories"] == 0, c.log.errors
    first = k - 1  # the swap is at the start of the tick that took it
    assert first >= 10 + LEAD_TICKS
    want = checked_waypoints(points, old.state_at(first)[:3], 1.2, c.design_speed)
    later = np.arange(first + 3, first + 20_000, 70)  # between knots (one every 10 ticks)
    got = np.array([c.sampler.at_tick(int(j)) for j in later])
    want_rows = want.sample((later - first) * 1e-4)
    np.testing.assert_allclose(got, want_rows, rtol=1e-9, atol=1e-12)
    assert list(c.sampler.at_tick(first + 30_000)) == [0.0, 0.0, 0.0, 0.0]  # the end, held


def test_the_in_process_executive_plans_off_its_loop_and_swaps_at_the_tick(
    ros_env,
    tmp_path,
    reap,  # noqa: ANN001
) -> None:
    """``ofnbsmc -p driver:=sim`` in lockstep, running: a trajectory above the default cap is
    refused (counted, the reason logged); one at the cap is planned in the worker while the
    loop runs on, and the log's rows from its start tick on are the core's checked waypoints
    reached from the reference there; no tick missed, no row lost."""
    from ehs_control.core.params import load_config
    from ehs_control.core.trajectories import Waypoints
    from ehs_sim.log.reader import read_log
    from ehs_sim.stack.operator import Operator, call_trigger
    from ehs_sim.stack.processes import launch

    cap = int(defaults()["controller"]["ros.max_trajectory_points"])
    (tmp_path / "logs").mkdir()
    mcap = tmp_path / "run.mcap"
    cfg = load_config([], ["controller.law=pid", "run.duration=30.0", "controller.driver=sim",
                           f"controller.executive.mcap={mcap}",
                           "controller.executive.ring_size=1048576",
                           # tick by tick (~30,000 ticks/s): the run clock's 20 s, when the
                           # trajectory starts, comes seconds after arming; with compiled
                           # blocks the loop got there in 0.5 s, before the worker's plan
                           "controller.executive.block_ticks=0"])  # fmt: skip
    params = tmp_path / "params.yaml"
    params.write_text(cfg.to_ros_yaml())
    ctl = launch("ehs_control", "ofnbsmc", "controller", params, tmp_path, ros_env)
    reap(ctl)
    reap(launch("ehs_control", "trajectory", "trajectory", params, tmp_path, ros_env))
    op = Operator()
    try:
        ok, message = False, ""
        for _ in range(600):  # the loop exists once the reference has come
            ok, message = call_trigger("controller/arm", timeout=60)
            if ok:
                break
            time.sleep(0.2)
        assert ok, message
        _, too_many = _trajectory(cap + 1)
        _, at_cap = _trajectory(cap)
        start = 20 * 10**9  # the run clock's 20 s: ahead of the loop while it is planned
        assert op.send_trajectory(too_many, start) == 1
        assert op.send_trajectory(at_cap, start) == 1
        ctl.wait(timeout=600)
    finally:
        op.close()
    log = (tmp_path / "logs" / "controller.log").read_text()
    assert f"{cap + 1} points" in log and "ros.max_trajectory_points" in log, log[-3000:]
    data = read_log(mcap)
    counters = data.metadata["ehs_executive"]
    assert counters["trajectories_followed"] == "1" and counters["refused_trajectories"] == "1"
    assert counters["oversized_trajectories"] == "1", counters
    assert counters["missed_deadlines"] == "0" and counters["ring_overflows"] == "0", counters
    rows = np.array([wire.decode_float64_array(m.data)[1][:5]
                     for m in data.messages["/ehs/controller/state"]])  # fmt: skip
    k = np.round(rows[:, 0] / 1e-4).astype(np.int64)
    assert np.array_equal(k, np.arange(k.size)), "a tick is missing from the log"
    said = log.split("following the joint trajectory from tick ")[1:]
    (first,) = [int(w.split(":")[0]) for w in said]
    assert first >= 200_000
    want = Waypoints.continuing(rows[first, 1:4], at_cap["times"], at_cap["positions"])
    later = np.arange(first + 3, min(first + 30_000, k.size), 70)
    np.testing.assert_allclose(rows[later, 1:5], want.sample((later - first) * 1e-4),
                               rtol=1e-9, atol=1e-12)  # fmt: skip


def test_send_trajectory_refuses_a_file_over_the_controllers_cap(spun_node, tmp_path) -> None:
    """``ehs send-trajectory`` reads the controller's ``ros.max_trajectory_points`` first: a
    file over it is refused there (exit 2, the cap named), not sent to be dropped unseen."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    spun_node("controller").declare_parameter("ros.max_trajectory_points", 3)
    csv = tmp_path / "four.csv"
    csv.write_text("t,position\n0,0\n1,0.1\n2,0.2\n3,0\n")
    ehs = Path(sys.prefix) / "bin" / "ehs"
    p = subprocess.run(
        [str(ehs), "send-trajectory", str(csv), "--timeout", "60"],
        env=os.environ.copy(), capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert "4 points" in p.stderr and "ros.max_trajectory_points = 3" in p.stderr, p.stderr
