"""The stack driven the way ROS users drive it: the real ``ros2`` command line and ``ros2
launch`` (issue 14). Skipped, with the reason, where neither ``../shared/ros2-tools`` (installed
by ``scripts/setup.sh``) nor a ROS install gives this environment a ``ros2`` command."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

ROS2 = shutil.which("ros2", path=str(Path(sys.prefix) / "bin")) or shutil.which("ros2")
pytestmark = pytest.mark.skipif(
    ROS2 is None,
    reason="no ros2 command line here (scripts/setup.sh installs it from ../shared/ros2-tools "
    "when present; a full ROS install has it)",
)


def _ros2(env: dict[str, str], *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [ROS2, *args], env=env, capture_output=True, text=True, timeout=timeout, check=False
    )


def _wait_for(path: Path, text: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    body = ""
    while time.monotonic() < deadline:
        body = path.read_text() if path.exists() else ""
        if text in body:
            return body
        time.sleep(0.2)
    raise AssertionError(f"{text!r} not in {path} after {timeout} s; it ends:\n{body[-3000:]}")


def test_executables_are_listed_and_run(ros_env) -> None:
    done = _ros2(ros_env, "pkg", "executables", "ehs_sim")
    assert "ehs_sim plant" in done.stdout and "ehs_sim recorder" in done.stdout, done.stderr
    done = _ros2(ros_env, "pkg", "executables", "ehs_control")
    assert "ehs_control ofnbsmc" in done.stdout and "ehs_control trajectory" in done.stdout
    done = _ros2(ros_env, "run", "ehs_sim", "plant", "--help")  # found and run as ros2 runs it
    assert done.returncode == 0 and "Parameters (--ros-args" in done.stdout, done.stderr


@pytest.mark.parametrize("launch_file", ["ehs.launch.py", "ehs.launch.xml"])
def test_launch_param_service_and_estop_with_default_qos(
    ros_env, tmp_path: Path, reap, launch_file: str
) -> None:
    env = {**ros_env, "PYTHONUNBUFFERED": "1"}
    log = tmp_path / "launch.log"
    with log.open("w") as out:
        launch = subprocess.Popen(
            [ROS2, "launch", "ehs_control", launch_file, "law:=pid", "duration:=30",
             "arm:=false", f"record:={tmp_path / 'run.mcap'}"],
            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    reap(launch)
    try:
        _wait_for(log, "reference: ", 90)  # the controller has its reference
        _wait_for(log, "recording", 30)
        # parameters as rclpy's tools see them: typed, ranged, read-only while the node runs
        done = _ros2(env, "param", "describe", "/controller", "safety.voltage_limit",
                     "--no-daemon")  # fmt: skip
        assert "Type: double" in done.stdout and "Min value: 0.0" in done.stdout, done
        assert "Read only: true" in done.stdout, done
        # what an attacker on the domain sends to lift the limits (issue 25): refused, reason
        for node, name, value in (
            ("/controller", "safety.voltage_limit", ".inf"),
            ("/plant", "safety.voltage_limit", ".inf"),
            ("/plant", "safety.slew_limit", ".inf"),
            ("/controller", "safety.angle_limit", "1000.0"),
            ("/controller", "safety.hold_ticks", "1000000000"),
        ):
            done = _ros2(env, "param", "set", node, name, value, "--no-daemon")
            assert f"read-only parameter: {name}" in done.stdout + done.stderr, done
        done = _ros2(env, "param", "get", "/plant", "safety.voltage_limit", "--no-daemon")
        assert "1000.0" in done.stdout, done  # unchanged
        # the plain Trigger is refused while a key is in use (issue 25: anyone on the domain
        # can call it); the operator's arm is a signed request
        done = _ros2(env, "service", "call", "/plant/arm", "std_srvs/srv/Trigger")
        assert "success=False" in done.stdout and "authenticated request" in done.stdout, done
        ehs = Path(sys.executable).parent / "ehs"
        done = subprocess.run([str(ehs), "arm", "--timeout", "60"], env=env, capture_output=True,
                              text=True, timeout=120)  # fmt: skip
        assert done.returncode == 0, done
        _wait_for(log, "disarmed -> armed", 30)
        # the operator's first e-stop, with the tool's default QoS (volatile durability)
        # --once publishes when -w readers matched: the plant's and the recorder's volatile
        # ones (with -w 1 the recorder alone once got it, and a volatile reader has no history)
        done = _ros2(env, "topic", "pub", "--once", "-w", "2", "/ehs/estop", "std_msgs/msg/Bool",
                     "{data: true}")  # fmt: skip
        assert done.returncode == 0, done
        _wait_for(log, "e-stop ENGAGED", 30)
    finally:
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
        try:
            launch.wait(timeout=30)
        finally:
            _ros2(env, "daemon", "stop", timeout=30)
    body = log.read_text()
    assert "armed -> estop" in body or "-> estop" in body, body[-3000:]


def _node_names(env: dict[str, str]) -> list[str]:
    return _ros2(env, "node", "list", "--no-daemon", "--all").stdout.split()


@pytest.mark.parametrize(
    ("launch_file", "driver"),
    [("ehs.launch.xml", "sim"), ("ehs.launch.py", "topic"), ("ehs.launch.py", "canopen402")],
)
def test_a_launch_arms_runs_and_ends_cleanly_on_ctrl_c(
    ros_env, tmp_path: Path, reap, launch_file: str, driver: str
) -> None:
    """The README's launch line: ``arm`` reaches the process that holds the actuator gate (the
    plant node, or the controller with an in-process driver), so the run goes; every node has
    a name of its own (the in-process streamer is not a second ``controller``); Ctrl-C (SIGINT
    to the whole process group, as a terminal sends it) ends every process cleanly: exit 0, no
    traceback."""
    env = {**ros_env, "PYTHONUNBUFFERED": "1"}
    log = tmp_path / "launch.log"
    with log.open("w") as out:
        launch = subprocess.Popen(
            [ROS2, "launch", "ehs_control", launch_file, f"driver:={driver}", "namespace:=ehs1",
             "duration:=600"],
            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    reap(launch)
    try:
        if driver == "topic":
            _wait_for(log, "clock mode sim, armed", 120)  # the plant node armed on start
            _wait_for(log, "following the actuator side", 60)  # and the controller runs
        else:  # the streamer process starts with the run (once the reference came)
            deadline = time.monotonic() + 120
            # both in one listing (discovery is not atomic: one snapshot may lack either)
            while "/ehs1/ehs_streamer" not in (names := _node_names(env)) or (
                "/ehs1/controller" not in names
            ):
                assert time.monotonic() < deadline, (names, log.read_text()[-3000:])
                assert launch.poll() is None, log.read_text()[-3000:]
                time.sleep(1.0)
            assert names.count("/ehs1/controller") == 1, names
    finally:
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
        try:
            code = launch.wait(timeout=60)
        finally:
            _ros2(env, "daemon", "stop", timeout=30)
    body = log.read_text()
    assert code == 0, body[-3000:]
    assert "Traceback" not in body and "exit code" not in body, body[-3000:]
    # it did not end by itself: every process launch started ended cleanly on the SIGINT.
    # (launch's own "user interrupted with ctrl-c" line is not proof: on a loaded machine its
    # loop saw the nodes exit before its SIGINT handler ran, and ended without printing it)
    started = re.findall(r"\[INFO\] \[([\w-]+)\]: process started with pid", body)
    assert started, body[-3000:]
    for name in started:
        assert f"[{name}]: process has finished cleanly" in body, body[-3000:]
        assert re.search(rf"^\[{name}\] .*: SIGINT: stopping$", body, re.M), body[-3000:]
    if driver != "topic":  # the in-process loop armed on start and ran ticks
        stopped = next(line for line in body.splitlines() if "stopped: {" in line)
        assert "'arms': 1" in stopped and "'ticks': 0," not in stopped, stopped
