"""Any reference, the ROS way (issue 14): a running controller takes a
``trajectory_msgs/JointTrajectory`` on ``~/joint_trajectory`` (sent with ``ehs send-trajectory``),
refuses a malformed one with the reason, and follows a good one from its start exactly as the
quintic waypoints of the core give it, reached from the reference in force."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ehs_control.core.trajectories import Waypoints  # noqa: E402
from ehs_control.ros.record import load_record  # noqa: E402
from ehs_sim.core.verdict import EXIT_INVALID_RUN  # noqa: E402

EHS = Path(sys.prefix) / "bin" / "ehs"


def _wait_for(path: Path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not in {path} after {timeout} s")


MOVES = "t,position\n1.0,0.3\n2.5,-0.2\n4.0,0.0\n"


def _run_and_send(
    env: dict[str, str],
    tmp_path: Path,
    reap,  # noqa: ANN001 - the conftest fixture
    up_args: list[str],
    running: str,
    before_send=None,  # noqa: ANN001 - called with the controller's log path
) -> tuple[Path, Path]:
    """A wall-clock ``ehs up`` (pid, 14 s) that is sent ``MOVES`` (4 s long) with ``ehs
    send-trajectory`` 1 s ahead once ``running`` is in the controller's log; returns (csv,
    controller log). The margin is for a loaded machine: under a CPU hog a tool node's start
    and discovery took several seconds."""
    csv = tmp_path / "moves.csv"
    csv.write_text(MOVES)
    stack = subprocess.Popen(
        [str(EHS), "up", *up_args, "--mode", "wall", "--law", "pid", "--duration", "14",
         "--no-plots", "--quiet", "--out", str(tmp_path / "run")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    reap(stack)
    log = tmp_path / "run" / "logs" / "controller.log"
    _wait_for(log, running, 60)
    if before_send is not None:
        before_send(log)
    done = subprocess.run(
        [str(EHS), "send-trajectory", str(csv), "--start-in", "1.0", "--timeout", "30"],
        env=env, capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    out, _ = stack.communicate(timeout=120)
    # 5 = an invalid run: on a loaded machine a wall-clock loop may miss more than 5 % of its
    # periods (what this test checks is the trajectory); any other reason fails it
    assert stack.returncode in (0, EXIT_INVALID_RUN), out
    if stack.returncode:
        reasons = json.loads((tmp_path / "run" / "metrics.json").read_text())["verdict_reasons"]
        if any(r.startswith("missed periods") for r in reasons) and not all(
            r.startswith("missed periods") for r in reasons
        ):
            # a loop that lost its rate then tripped its stale-angle watchdog, as it should:
            # this machine cannot run the test's premise (a 10 kHz wall loop), say so
            pytest.skip(f"the wall loop did not keep its rate here: {reasons}")
        assert all(r.startswith("missed periods") for r in reasons), reasons
    return csv, log


def _send_one_too_fast(log: Path) -> None:
    """Too fast for the law (built for the paper's low sine, 0.82 rad/s) from wherever the
    reference is (1 rad in 0.1 s; a move to one point was once slow enough from the sine's
    crest, and followed): refused."""
    from ehs_sim.stack.operator import Operator

    op = Operator()
    try:
        fast = {"times": [0.1, 0.2, 0.3], "positions": [0.5, -0.5, 0.0], "velocities": None,
                "accelerations": None}  # fmt: skip
        assert op.send_trajectory(fast, 0, timeout=30.0) == 1
    finally:
        op.close()
    _wait_for(log, "refused a joint trajectory", 30)


def test_a_running_controller_follows_a_sent_trajectory(ros_env, tmp_path: Path, reap) -> None:
    csv, log = _run_and_send(
        ros_env, tmp_path, reap, ["--no-record"], "following the actuator side", _send_one_too_fast
    )
    assert "peak speed" in log.read_text()  # the fast one, refused with the reason
    c, meta = load_record(tmp_path / "run" / "controller.npz")
    counters = meta["counters"]
    assert counters["trajectories_followed"] == 1, counters
    assert counters["refused_trajectories"] == 1, counters
    k = c["tick"].astype(np.int64)
    yd = np.c_[c["yd"], c["yd_dot"], c["yd_ddot"], c["yd_dddot"]]
    old = _reference_before(tmp_path / "run", int(meta["epoch_ns"]))
    _assert_is_the_old_reference_at_first(k, yd, old)
    _assert_follows(k, yd, Waypoints.from_csv(csv), old=old)


def _assert_is_the_old_reference_at_first(k: np.ndarray, yd: np.ndarray, old) -> None:  # noqa: ANN001
    """``old``, the test's own reference before the sent one (tried for a switch tick the
    record lacks), is the recorded one on the run's first rows (before anything was sent)."""
    first = slice(0, 1000)
    np.testing.assert_allclose(np.array([old(int(m)) for m in k[first]]), yd[first, :3],
                               atol=1e-9)  # fmt: skip


def _reference_before(run: Path, epoch_ns: int):  # noqa: ANN202
    """The reference in force before the sent one, at tick m (10 kHz; tick 0 at the system
    time ``epoch_ns``, the controller's record says where): the run's trajectory section
    (params.yaml) from the start (system time) the trajectory node logged."""
    import re

    from ehs_control.core.params import load_config
    from ehs_control.core.trajectories import trajectory_from_config

    traj = trajectory_from_config(load_config([run / "params.yaml"])["trajectory"])
    found = re.search(r"starts at (\d+) ns", (run / "logs" / "trajectory.log").read_text())
    assert found, "the trajectory node logged no start"
    start_ns = int(found.group(1))

    def old(m: int) -> np.ndarray:
        t = (epoch_ns + m * 100_000 - start_ns) / 1e9
        row = traj.sample(np.array([max(t, 0.0)]))[0, :3]
        return row if t >= 0 else np.array([row[0], 0.0, 0.0])  # before its start: at rest

    return old


def _assert_follows(
    k: np.ndarray,
    yd: np.ndarray,
    traj: Waypoints,
    h: float = 1e-4,
    old=None,  # noqa: ANN001
) -> None:
    """From some tick on, the recorded reference rows ``yd`` (y_d and its three derivatives at
    ticks ``k``) are the core's waypoints reached from the reference state at the tick the
    trajectory took over, to 1e-9, to the end, where the last point is held. That tick's
    state is its recorded row; or, when the tick itself is not in the record (a missed period
    has no row: a loaded machine missed the very tick once), ``old(m)``, the previous
    reference's state at tick ``m`` (None: only recorded rows are tried)."""
    assert abs(yd[-1, 0] - traj.positions[-1]) < 1e-12 and yd[-1, 1] == 0.0
    for j in range(k.size):
        starts = [(int(k[j]), yd[j, :3])]
        if old is not None and j > 0:
            # every missed tick of the gap (a loaded machine can miss many in a row)
            starts += [(m, old(m)) for m in range(int(k[j - 1]) + 1, int(k[j]))]
        for m, state in starts:
            cand = Waypoints.continuing(state, traj.times, traj.positions, traj.velocities,
                                        traj.accelerations)  # fmt: skip
            later = slice(j, min(j + 50, k.size))
            if np.allclose(cand.sample((k[later] - m) * h), yd[later], atol=1e-9):
                _assert_from(cand, (k[j:] - m) * h, yd[j:], k[j:])
                return
    raise AssertionError("the sent trajectory never shows in the record")


def _assert_from(cand: Waypoints, t: np.ndarray, yd: np.ndarray, k: np.ndarray) -> None:
    want = cand.sample(t)
    np.testing.assert_allclose(want[:, :3], yd[:, :3], atol=1e-9)
    # the jerk jumps at a knot (the segments meet in position, velocity and acceleration
    # only): a tick on a knot, to the rounding of its time, may take either side's value
    sides = (want[:, 3], cand.sample(t - 1e-9)[:, 3], cand.sample(t + 1e-9)[:, 3])
    off = np.min([np.abs(yd[:, 3] - side) for side in sides], axis=0)
    assert np.max(off) < 1e-6, f"jerk off by {np.max(off):g} at tick {k[np.argmax(off)]}"


def test_the_in_process_loop_follows_a_sent_trajectory(ros_env, tmp_path: Path, reap) -> None:
    """The same with the driver in the controller's process (``--driver sim``): the node
    computes the new reference table off the loop and the loop swaps it in."""
    from ehs_control.core.reference import spec_from_text
    from ehs_control.ros import wire
    from ehs_sim.log.reader import read_log

    csv, log = _run_and_send(
        ros_env, tmp_path, reap,
        # a ring that holds the whole run: a streamer starved by a loaded machine (a CPU hog)
        # let one overflow (76,582 of 80,001 ticks logged), which is not what this tests
        # and 1 kHz: at 10 kHz a loaded machine gave the loop 5 % of real time and PID left
        # its range; this tests the trajectory's swap, not the rate
        ["--driver", "sim", "--set", "controller.executive.ring_size=262144",
         "--set", "controller.period=0.001", "--set", "plant.period=0.001"],
        "arm: ", lambda _: time.sleep(1.0),
    )  # fmt: skip
    assert "following the joint trajectory from tick" in log.read_text()
    data = read_log(tmp_path / "run" / "run.mcap")
    msgs = data.messages["/ehs/controller/state"]
    rows = np.array([wire.decode_float64_array(m.data)[1][:5] for m in msgs])
    # the ticks from the exact stamps [ns] (the row's own [s] is a float, 0.24 us apart at
    # today's epoch), counted from the first row's: tick 0 is at the reference's start, in
    # general not on a whole millisecond of the system clock
    stamps = np.array([m.log_time for m in msgs], dtype=np.int64)
    k = (stamps - stamps[0]) // 1_000_000
    (spec_msg,) = data.messages["/ehs/reference/spec"][:1]
    spec = spec_from_text(wire.decode_string(spec_msg.data))

    def old(m: int) -> np.ndarray:  # the reference in force before, at tick m
        t = (int(stamps[0]) + m * 1_000_000 - spec.start_ns) / 1e9
        row = spec.trajectory.sample(np.array([max(t, 0.0)]))[0, :3]
        return row if t >= 0 else np.array([row[0], 0.0, 0.0])  # before its start: at rest

    _assert_is_the_old_reference_at_first(k, rows[:, 1:5], old)
    _assert_follows(k, rows[:, 1:5], Waypoints.from_csv(csv), h=1e-3, old=old)
