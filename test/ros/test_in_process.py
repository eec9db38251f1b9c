"""The controller node with its driver in-process (``driver:=sim``), as ``ehs up --driver sim``
brings it up: the trajectory node and the controller node over real DDS (issue 12)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.stack.ament import resolve_executable
from ehs_sim.stack.launch import up

ROOT = Path(__file__).resolve().parents[2]


def _rosbags_ticks(log: Path) -> dict[str, int]:
    """Distinct tick stamps per per-tick topic, read with rosbags (an independent reader)."""
    from rosbags.highlevel import AnyReader

    topics = ("/ehs/angle", "/ehs/pump_voltage", "/ehs/controller/state", "/ehs/driver/state")
    seen: dict[str, set[int]] = {t: set() for t in topics}
    with AnyReader([log]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic.endswith("/state"):
                seen[conn.topic].add(round(msg.data[0] * 1e4))  # t [s] on the 100 us grid
            else:
                seen[conn.topic].add(
                    round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) * 1e4)
                )
    return {t: len(s) for t, s in seen.items()}


@pytest.mark.parametrize("miss", ["", "run.miss_rate=0.02"])
def test_in_process_lockstep_equals_the_offline_engine(ros_env, tmp_path: Path, miss: str) -> None:
    overrides = ["controller.law=ofnbsmc", "run.duration=1.0", *([miss] if miss else [])]
    cfg = load_config([ROOT / "config" / "ehs.yaml"], overrides)
    res = up(cfg, tmp_path, mode="sim", driver="sim", plots=False)
    offline = simulate(cfg).metrics()
    assert res.result.stopped_early is None
    assert res.metrics["rmse_deg"] == offline["rmse_deg"]  # bit for bit, through the log
    assert res.metrics["max_abs_u_v"] == offline["max_abs_u_v"]
    ros = res.nodes
    assert ros["plant"]["ticks"] == 10001 and ros["driver"] == "sim"
    ctl = ros["controller"]
    assert ctl["ticks"] + ctl["missed_deadlines"] == 10001 and ctl["ring_overflows"] == 0
    counts = _rosbags_ticks(tmp_path / "run.mcap")
    assert counts["/ehs/driver/state"] == 10001  # every tick, the missed ones too
    ran = ctl["ticks"]
    assert counts["/ehs/angle"] == counts["/ehs/pump_voltage"] == ran
    assert counts["/ehs/controller/state"] == ran
    if miss:
        assert ctl["missed_deadlines"] == offline["missed_periods"] > 100


@pytest.mark.realtime
def test_in_process_wall_clock_run_logs_every_tick(ros_env, tmp_path: Path) -> None:
    """Timing is not judged (bench/ does); what ran and what was missed are all in the log."""
    cfg = load_config([ROOT / "config" / "ehs.yaml"], ["controller.law=pid", "run.duration=2.0"])
    res = up(cfg, tmp_path, mode="wall", driver="sim", plots=False, timeout=300)
    ctl = res.nodes["controller"]
    assert res.result.stopped_early is None, res.result.stopped_early  # PID holds whatever misses
    assert ctl["ticks"] + ctl["missed_deadlines"] == 20001
    assert ctl["ticks"] > 1000 and ctl["ring_overflows"] == 0
    assert ctl["catch_up_steps"] + ctl["skipped_periods"] == ctl["missed_deadlines"]
    for key in ("wake_p50_us", "wake_p99_us", "work_p99_us", "on_time_fraction"):
        assert ctl[key] >= 0, key
    counts = _rosbags_ticks(tmp_path / "run.mcap")
    assert counts["/ehs/driver/state"] == 20001
    assert counts["/ehs/angle"] == counts["/ehs/pump_voltage"] == ctl["ticks"]
    assert res.metrics["samples"] == 20001


def test_an_unknown_driver_is_refused_at_start_with_the_known_ones_named(ros_env) -> None:
    exe = resolve_executable("ehs_control", "ofnbsmc")
    done = subprocess.run(
        [str(exe), "--ros-args", "-p", "driver:=no_such_driver"],
        capture_output=True, text=True, timeout=120, env=ros_env,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr[-2000:]
    assert "no_such_driver" in done.stderr and "sim" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_in_process_node_help_names_the_driver_parameter(ros_env) -> None:
    exe = resolve_executable("ehs_control", "ofnbsmc")
    done = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "driver:=" in done.stdout and "executive.mcap" in done.stdout


def test_a_killed_in_process_controller_leaves_its_log(ros_env, tmp_path: Path, reap) -> None:
    """SIGKILL of the loop's process: the streamer finishes the log with what the ring held.
    Lockstep (a wall-clock C4 run once left its range on a loaded machine before the kill, and
    the run ended by itself), killed once the loop has run 10,000 ticks."""
    import json
    import os
    import signal
    import time

    from ehs_sim.log.reader import read_log

    cfg = load_config([ROOT / "config" / "ehs.yaml"], ["run.duration=600.0"])
    params = tmp_path / "params.yaml"
    log = tmp_path / "run.mcap"
    settings = {"controller.driver": "sim", "controller.executive.mcap": str(log),
                "controller.ros.clock_mode": "sim", "trajectory.ros.clock_mode": "sim",
                "plant.safety.arm_on_start": True}  # fmt: skip
    params.write_text(cfg.replace(settings).to_ros_yaml())
    procs = []
    for package, exe in (("ehs_control", "trajectory"), ("ehs_control", "ofnbsmc")):
        cmd = [str(resolve_executable(package, exe)), "--ros-args", "--params-file", str(params)]
        p = subprocess.Popen(cmd, env=ros_env, start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        reap(p)
        procs.append(p)
    progress = log.with_suffix(".progress")
    deadline = time.monotonic() + 120
    done = 0
    while done < 10_000:  # a second of ticks in the ring and the log
        assert time.monotonic() < deadline and procs[1].poll() is None, done
        try:
            done = int(json.loads(progress.read_text())["done"])
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.1)
    os.kill(procs[1].pid, signal.SIGKILL)
    procs[1].wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the streamer finishes the file on its own
        if log.exists() and read_log(log).complete:
            break
        time.sleep(0.5)
    data = read_log(log)
    assert data.complete and not data.problems
    assert data.count("/ehs/driver/state") > 5000  # at least half a second of ticks
    assert "died" in data.metadata["ehs_executive"]["stopped_early"]


def test_a_controller_without_reference_says_what_it_waits_for(ros_env, reap) -> None:
    """``ros2 run ehs_control ofnbsmc --ros-args -p driver:=canopen402`` alone: it names the
    topic it waits on, and the node to start, every few seconds (it once waited silently);
    Ctrl-C then ends it cleanly."""
    import os
    import signal
    import time

    exe = resolve_executable("ehs_control", "ofnbsmc")
    node = subprocess.Popen(
        [str(exe), "--ros-args", "-p", "driver:=canopen402", "-r", "__ns:=/lonely"],
        env={**ros_env, "PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    reap(node)
    deadline = time.monotonic() + 90
    seen = []
    for line in node.stdout:
        seen.append(line)
        if "still no reference on /lonely/ehs/reference/spec" in line:
            assert "ros2 run ehs_control trajectory" in line
            break
        assert time.monotonic() < deadline, "".join(seen)
    os.killpg(node.pid, signal.SIGINT)
    rest = node.communicate(timeout=60)[0]
    assert node.returncode == 0, "".join(seen) + rest
    assert "Traceback" not in rest, rest
