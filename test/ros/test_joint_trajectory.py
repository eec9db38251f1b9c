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

pytestmark = pytest.mark.realtime  # wall-clock loops at 10 kHz, followed tick by tick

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
    while_following=None,  # noqa: ANN001 - the same, once the sent trajectory is followed
) -> tuple[Path, Path]:
    """A wall-clock ``ehs up`` (pid, 14 s) that is sent ``MOVES`` (4 s long) with ``ehs
    send-trajectory`` 1 s ahead once ``running`` is in the controller's log; returns (csv,
    controller log). The margin is for a loaded machine: under a CPU hog a tool node's start
    and discovery took several seconds (two hogs and other jobs, load 7: up to 8 s), so
    nothing else is done between ``running`` and the send but ``before_send``; what
    ``while_following`` does overlaps the sent trajectory's 4 s."""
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
    if while_following is not None:
        _wait_for(log, "following the joint trajectory from tick", 30)
        while_following(log)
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
    crest, and followed): refused, and the trajectory in force (the sent one) kept."""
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
        ros_env, tmp_path, reap, ["--no-record"], "following the actuator side",
        while_following=_send_one_too_fast,
    )  # fmt: skip
    assert "peak speed" in log.read_text()  # the fast one, refused with the reason
    c, meta = load_record(tmp_path / "run" / "controller.npz")
    counters = meta["counters"]
    assert counters["trajectories_followed"] == 1, counters
    assert counters["refused_trajectories"] == 1, counters
    k = c["tick"].astype(np.int64)
    yd = np.c_[c["yd"], c["yd_dot"], c["yd_ddot"], c["yd_dddot"]]
    old = _reference_before(tmp_path / "run", int(meta["epoch_ns"]), 100_000)
    _assert_follows(k, yd, Waypoints.from_csv(csv), old)


def _reference_before(run: Path, tick0_ns: int, h_ns: int):  # noqa: ANN202
    """The reference in force before the sent one: the run's trajectory section (params.yaml)
    from the start (system time) the trajectory node logged; see :func:`_sampled_at_ticks`."""
    import re

    from ehs_control.core.params import load_config
    from ehs_control.core.trajectories import trajectory_from_config

    traj = trajectory_from_config(load_config([run / "params.yaml"])["trajectory"])
    found = re.search(r"starts at (\d+) ns", (run / "logs" / "trajectory.log").read_text())
    assert found, "the trajectory node logged no start"
    return _sampled_at_ticks(traj, int(found.group(1)), tick0_ns, h_ns)


def _sampled_at_ticks(traj, start_ns: int, tick0_ns: int, h_ns: int):  # noqa: ANN001, ANN202
    """(y_d, y_d', y_d'') of ``traj`` started at system time ``start_ns`` [ns], at ticks ``m``
    (an array) of a grid with tick 0 at ``tick0_ns`` and period ``h_ns``; before its start at
    rest at its first position. The offsets in whole ns: a float of today's system time in
    seconds is only good to 0.24 us."""
    y0 = float(traj.sample(np.zeros(1))[0, 0])

    def old(m: np.ndarray) -> np.ndarray:
        t = ((tick0_ns - start_ns) + np.asarray(m, dtype=np.int64) * h_ns) / 1e9
        rows = traj.sample(np.maximum(t, 0.0))[:, :3]
        rows[t < 0.0] = (y0, 0.0, 0.0)
        return rows

    return old


def _assert_follows(
    k: np.ndarray,
    yd: np.ndarray,
    traj: Waypoints,
    old,  # noqa: ANN001 - a function of ticks (_sampled_at_ticks)
    h: float = 1e-4,
) -> None:
    """The recorded reference rows ``yd`` (y_d and its three derivatives at ticks ``k``) are
    ``old`` (the reference in force before, :func:`_sampled_at_ticks`) up to the tick ``m`` the
    trajectory took over at, and from ``m`` to the end the core's waypoints reached from
    ``old``'s state at ``m``, to 1e-9, the last point held. ``m`` is found from the first row
    off ``old``: it is a tick shortly before (a recorded row, or a missed period the record has
    no row for: a loaded machine missed the very tick)."""
    assert abs(yd[-1, 0] - traj.positions[-1]) < 1e-12 and yd[-1, 1] == 0.0, (
        f"the record ends at {yd[-1, :2]}, not held at the last point {traj.positions[-1]}"
    )
    off = np.flatnonzero(np.max(np.abs(yd[:, :3] - old(k)), axis=1) > 1e-9)
    assert off.size and off[0] > 0, "the record is never or always off the old reference"
    d = int(off[0])
    # y_d'' parts from the old one at the first tick after m (a jerk step); 20 rows of margin
    tried = range(int(k[max(d - 20, 0)]), int(k[d]))
    for m in tried:
        cand = Waypoints.continuing(old(np.array([m]))[0], traj.times, traj.positions,
                                    traj.velocities, traj.accelerations)  # fmt: skip
        i = int(np.searchsorted(k, m))
        near = slice(i, min(i + 50, k.size))
        if np.allclose(cand.sample((k[near] - m) * h), yd[near], rtol=0.0, atol=1e-9):
            _assert_from(cand, (k[i:] - m) * h, yd[i:], k[i:])
            return
    raise AssertionError(
        f"the record leaves the old reference at tick {k[d]}, but the sent trajectory taken "
        f"over at none of ticks {tried.start} .. {tried.stop - 1} is what follows"
    )


def _assert_from(cand: Waypoints, t: np.ndarray, yd: np.ndarray, k: np.ndarray) -> None:
    want = cand.sample(t)
    np.testing.assert_allclose(want[:, :3], yd[:, :3], rtol=0.0, atol=1e-9)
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
    old = _sampled_at_ticks(spec.trajectory, spec.start_ns, int(stamps[0]), 1_000_000)
    _assert_follows(k, rows[:, 1:5], Waypoints.from_csv(csv), old, h=1e-3)
