"""Two stacks side by side in two namespaces on one ROS domain (issue 14, item 2): relative
names move the whole contract, so neither stack sees the other's angles, commands, clock,
reference or e-stop, and each run still equals the offline engine tick for tick."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.log.reader import read_log  # noqa: E402
from ehs_sim.log.run_log import result_from_log  # noqa: E402
from ehs_sim.stack.launch import up

ROOT = Path(__file__).resolve().parents[2]
EHS = Path(sys.prefix) / "bin" / "ehs"


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def test_two_stacks_in_two_namespaces_share_a_domain(ros_env, tmp_path: Path, reap) -> None:
    a_args = ["--law", "pid", "--trajectory", "low", "--duration", "0.5"]
    b_over = ["controller.law=eso-bsmc", "trajectory.kind=high", "run.duration=0.5"]
    # stack A from the command line, as a user starts it; stack B in this process, meanwhile
    a = subprocess.Popen(
        [str(EHS), "up", *a_args, "--namespace", "ehs_a", "--out", str(tmp_path / "a"),
         "--no-plots", "--quiet"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    reap(a)
    cfg_b = load_config([ROOT / "config" / "ehs.yaml"], b_over)
    res_b = up(cfg_b, tmp_path / "b", mode="sim", plots=False, namespace="/ehs_b")
    out, _ = a.communicate(timeout=540)
    assert a.returncode == 0, out
    cfg_a = load_config(
        [ROOT / "config" / "ehs.yaml"],
        ["controller.law=pid", "trajectory.kind=low", "run.duration=0.5"],
    )
    metrics_a = json.loads((tmp_path / "a" / "metrics.json").read_text())
    for got, cfg in ((metrics_a, cfg_a), (res_b.metrics, cfg_b)):
        offline = simulate(cfg).metrics()
        assert _close(got["rmse_deg"], offline["rmse_deg"]), (got["rmse_deg"], offline["rmse_deg"])
        assert _close(got["max_abs_u_v"], offline["max_abs_u_v"])
    # the log of A names its channels in its namespace (read with rosbags, an independent
    # reader); the project's reader maps them back to the contract and gets the same run
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "a" / "run.mcap"]) as reader:
        topics = {c.topic for c in reader.connections}
    assert {"/ehs_a/ehs/angle", "/ehs_a/ehs/pump_voltage", "/ehs_a/clock"} <= topics
    assert not any(t.startswith("/ehs/") for t in topics)
    data = read_log(tmp_path / "a" / "run.mcap")
    assert data.namespace == "/ehs_a" and data.count("/ehs/angle") >= 5001
    from_log, _ = result_from_log(data)
    assert _close(from_log.metrics()["rmse_deg"], metrics_a["rmse_deg"])
