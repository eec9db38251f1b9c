"""Any reference, the ROS way (issue 14): a running controller takes a
``trajectory_msgs/JointTrajectory`` on ``~/joint_trajectory`` (sent with ``ehs send-trajectory``),
refuses a malformed one with the reason, and follows a good one from its start exactly as the
quintic waypoints of the core give it, reached from the reference in force."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ehs_control.core.trajectories import Waypoints  # noqa: E402
from ehs_control.ros.record import load_record  # noqa: E402

EHS = Path(sys.prefix) / "bin" / "ehs"


def _wait_for(path: Path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not in {path} after {timeout} s")


def test_a_running_controller_follows_a_sent_trajectory(ros_env, tmp_path: Path, reap) -> None:
    csv = tmp_path / "moves.csv"
    csv.write_text("t,position\n1.0,0.3\n2.5,-0.2\n4.0,0.0\n")
    stack = subprocess.Popen(
        [str(EHS), "up", "--mode", "wall", "--law", "pid", "--duration", "8", "--no-record",
         "--no-plots", "--quiet", "--out", str(tmp_path / "run")],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    reap(stack)
    log = tmp_path / "run" / "logs" / "controller.log"
    _wait_for(log, "following the actuator side", 60)  # the loop runs
    from ehs_sim.tools.ops import Operator

    op = Operator()
    try:  # too fast for the law (built for the paper's low sine, 0.82 rad/s): refused
        fast = {"times": [0.1, 0.2], "positions": [0.5, 0.5], "velocities": None,
                "accelerations": None}  # fmt: skip
        assert op.send_trajectory(fast, 0) == 1
    finally:
        op.close()
    _wait_for(log, "refused a joint trajectory", 10)
    done = subprocess.run(
        [str(EHS), "send-trajectory", str(csv), "--start-in", "1.0"],
        env=ros_env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    out, _ = stack.communicate(timeout=120)
    assert stack.returncode == 0, out
    body = log.read_text()
    assert "peak speed" in body  # the fast one, refused with the reason
    c, meta = load_record(tmp_path / "run" / "controller.npz")
    counters = meta["counters"]
    assert counters["trajectories_followed"] == 1, counters
    assert counters["refused_trajectories"] == 1, counters
    # from the last switch on, the reference is the core's waypoints from the state in force
    h = 1e-4
    k = c["tick"].astype(np.int64)
    yd = np.c_[c["yd"], c["yd_dot"], c["yd_ddot"], c["yd_dddot"]]
    jumps = np.flatnonzero(np.abs(np.diff(yd[:, 3])) > 0)  # a reference switch shows in y_d'''
    assert jumps.size
    traj = Waypoints.from_csv(csv)
    held = np.flatnonzero(np.isclose(yd[:, 0], 0.0, atol=1e-12) & (yd[:, 1] == 0.0))
    assert held.size and held[-1] == k.size - 1  # it ends holding the last point, 0 rad
    switch = None
    for j in range(k.size):  # the switch tick: where the recorded reference starts our moves
        state = yd[j, :3]
        cand = Waypoints.continuing(state, traj.times, traj.positions, traj.velocities,
                                    traj.accelerations)  # fmt: skip
        later = slice(j, min(j + 50, k.size))
        if np.allclose(cand.sample((k[later] - k[j]) * h), yd[later], atol=1e-9):
            switch = (j, cand)
            break
    assert switch is not None, "the sent trajectory never shows in the controller's record"
    j, cand = switch
    np.testing.assert_allclose(cand.sample((k[j:] - k[j]) * h), yd[j:], atol=1e-9)
