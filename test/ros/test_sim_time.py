"""Lockstep on sim time as ROS tools see it (issue 31): every node runs with ``use_sim_time``
true, and a tool that follows sim time (a node with ``use_sim_time``, rclpy's own time source)
gets the run's clock from the global ``/clock``."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ehs_control.ros.contract import sim_time_args

EHS = Path(sys.prefix) / "bin" / "ehs"


def test_the_rule_for_the_clock() -> None:
    assert sim_time_args("wall") == ()
    assert sim_time_args("sim") == ("-p", "use_sim_time:=true")
    # a namespaced stack's clock is its own: its nodes' time source follows it there
    assert sim_time_args("sim", "/ehs1") == (
        "-p", "use_sim_time:=true", "-r", "/clock:=/ehs1/clock"
    )  # fmt: skip


def _use_sim_time(node, target: str, timeout: float) -> bool | None:
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    if not client.wait_for_services(timeout_sec=timeout):
        return None
    future = client.get_parameters(["use_sim_time"])
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    values = future.result().values if future.done() else []
    return bool(values[0].bool_value) if values else None


def test_lockstep_nodes_run_on_the_global_clock(ros_env, tmp_path: Path, reap) -> None:
    pytest.importorskip("rclpy")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    up = subprocess.Popen([str(EHS), "up", "--duration", "2", "--no-record", "--no-plots",
                           "--quiet", "--out", str(tmp_path / "up")],
                          env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True)  # fmt: skip
    reap(up)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(
        "sim_time_probe", context=context,
        parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)],
    )  # fmt: skip
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 150
        while node.get_clock().now().nanoseconds == 0 and time.monotonic() < deadline:
            assert up.poll() is None, up.stdout.read()
            time.sleep(0.05)
        assert node.get_clock().now().nanoseconds > 0, "no /clock reached a sim-time node"
        found = {n: _use_sim_time(node, f"/{n}", 30) for n in ("plant", "controller",
                                                               "trajectory")}  # fmt: skip
        assert found == {"plant": True, "controller": True, "trajectory": True}
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    out, _ = up.communicate(timeout=540)
    assert up.returncode == 0, out
