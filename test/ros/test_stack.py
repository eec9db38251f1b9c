"""The three-node stack as separate processes over real DDS (loopback, a domain per test)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import LAW_NAMES, load_config  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.core.verdict import EXIT_INVALID_RUN  # noqa: E402
from ehs_sim.log.reader import read_log  # noqa: E402
from ehs_sim.log.run_log import result_from_log  # noqa: E402
from ehs_sim.stack.ament import resolve_executable
from ehs_sim.stack.launch import up
from ehs_sim.stack.processes import NODES

ROOT = Path(__file__).resolve().parents[2]
EHS = Path(sys.prefix) / "bin" / "ehs"
SKIP_KEYS = {"wall_time_s", "timeseries_every", "ros"}


def _flatten(obj, prefix=""):
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if k not in SKIP_KEYS:
                out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: obj}


def _assert_same_metrics(ros: dict, offline: dict, rel: float = 1e-9) -> None:
    a, b = _flatten(ros), _flatten(offline)
    assert a.keys() == b.keys()
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, float) and isinstance(y, float) and math.isfinite(y):
            assert x == pytest.approx(y, rel=rel, abs=1e-300), key
        else:
            assert x == y, key


def test_executables_resolve_through_the_ament_index(ros_env, package_prefix: Path) -> None:
    from ament_index_python.packages import get_package_prefix, get_resource

    for package, exe, _ in NODES:
        assert get_resource("packages", package) is not None
        path = resolve_executable(package, exe)
        assert path == Path(get_package_prefix(package)) / "lib" / package / exe
        # the copy these tests import (a venv, or a colcon workspace's install/ehs_stack)
        assert Path(get_package_prefix(package)) == package_prefix
        # a non-editable install: the installed copy, not a link into the work tree
        assert path.resolve() != (ROOT / "executables" / package / exe).resolve()
        done = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        assert "Parameters (--ros-args" in done.stdout


def test_the_tests_use_the_installed_package(package_prefix: Path) -> None:
    import ehs_control

    assert Path(ehs_control.__file__).resolve().is_relative_to(package_prefix.resolve())
    assert not Path(ehs_control.__file__).resolve().is_relative_to(ROOT.resolve() / "ehs_control")


def test_a_bad_parameter_stops_the_node_naming_the_key(ros_env) -> None:
    plant = resolve_executable("ehs_sim", "plant")
    for arg, words in [
        ("noise.power:=-1.0", "noise.power = -1 is outside"),
        ("bogus:=1", "unknown parameter plant.bogus"),
        ("integrator.substeps:=2.5", "integrator.substeps must be an integer"),
    ]:
        done = subprocess.run(
            [str(plant), "--ros-args", "-p", arg], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 2, done.stdout + done.stderr
        assert words in done.stderr


@pytest.mark.parametrize("law", LAW_NAMES)
def test_lockstep_run_equals_the_offline_engine(law: str, ros_env, tmp_path: Path) -> None:
    cfg = load_config(
        [ROOT / "config" / "ehs.yaml"],
        [f"controller.law={law}", "run.duration=1.0", "plant.noise.seed=7"],
    )
    res = up(cfg, tmp_path, mode="sim", plots=False)
    offline = simulate(cfg).metrics()
    n = round(1.0 / 1e-4) + 1
    plant, ctl = res.nodes["plant"], res.nodes["controller"]
    # every tick accounted for: stepped once, answered once, none missing or repeated
    assert plant["ticks"] == n and ctl["ticks"] == n
    assert ctl["tick_gaps"] == 0 and ctl["stale_samples"] == 0 and ctl["off_grid_samples"] == 0
    assert res.nodes["unmatched_ticks"] == 0
    assert ctl["duplicates_answered"] <= plant["resends"]
    _assert_same_metrics(res.metrics, offline)
    # the recorder's log holds every tick, and the log alone gives the same metrics
    data = read_log(tmp_path / "run.mcap")
    assert data.complete and not data.problems
    assert data.count("/clock") >= (n + 9) // 10
    from_log, info = result_from_log(data)
    assert info["ticks"] == n and info["ticks_without_angle"] == 0
    assert info["ticks_without_command"] == 0 and info["ticks_without_controller_state"] == 0
    # tick by tick: the log's angle, applied voltage and truth at every tick are the plant's
    # (a re-sent sample is the same sample, counted once)
    np.testing.assert_array_equal(from_log.t, res.result.t)
    np.testing.assert_array_equal(from_log.y_meas, res.result.y_meas)
    np.testing.assert_array_equal(from_log.u, res.result.u)
    np.testing.assert_array_equal(from_log.x, res.result.x)
    assert res.metrics["valid"] and from_log.metrics()["valid"], res.metrics["verdict_reasons"]
    _assert_same_metrics(from_log.metrics(), res.metrics)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["rmse_deg"] == res.metrics["rmse_deg"]
    assert (tmp_path / "timeseries.csv").exists() and (tmp_path / "params.yaml").exists()


LISTENER = """
import json, sys, time, rclpy
from diagnostic_msgs.msg import DiagnosticArray
rclpy.init()
node = rclpy.create_node("diagnostics_listener")
seen = {}
def on(msg):
    for s in msg.status:
        seen[s.name] = {kv.key: kv.value for kv in s.values}
node.create_subscription(DiagnosticArray, "/diagnostics", on, 10)
end = time.monotonic() + float(sys.argv[1])
keys = sys.argv[2].split(",")
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
    c = seen.get("ehs: controller", {})
    # every figure has a value (the age needs a measured tick, which can come later than one)
    if c.get("ticks", "0") not in ("0", "") and all(c.get(k, "n/a") != "n/a" for k in keys):
        break
print(json.dumps(seen))
"""
DIAGNOSED = ("rate_hz", "period_p50_us", "period_p99_us", "period_max_us",
             "missed_deadlines", "age_p50_us", "age_p99_us", "work_p99_us")  # fmt: skip


@pytest.mark.realtime
def test_wall_clock_loop_runs_and_reports_diagnostics(ros_env, tmp_path: Path, reap) -> None:
    listener = subprocess.Popen(
        [sys.executable, "-c", LISTENER, "40", ",".join(DIAGNOSED)],
        stdout=subprocess.PIPE,
        text=True,
        env=ros_env,
    )
    reap(listener)
    # 1 kHz: three processes at 10 kHz on a loaded 2-core machine fall behind (plant at 0.26 x
    # real time, angles 173 ms old when used: the stale-angle watchdog rightly ends such a run);
    # this test is about the wall loop's figures, at a rate a loaded machine keeps
    cfg = load_config(
        [ROOT / "config" / "ehs.yaml"],
        ["controller.law=pid", "run.duration=3.0", "plant.period=0.001",
         "controller.period=0.001"],
    )  # fmt: skip
    res = up(cfg, tmp_path, mode="wall", plots=False, timeout=120)
    # what the controller published on /diagnostics while it ran
    # (the controller publishes its final figures at exit too, so a short or overloaded run
    # has a complete set even if no 1 Hz message came after the first measured tick)
    published = json.loads(listener.communicate(timeout=60)[0])["ehs: controller"]
    for key in DIAGNOSED:
        assert float(published[key]) >= 0, (key, published[key])
    assert int(published["ticks"]) > 0
    ctl = res.nodes["controller"]
    assert res.result.stopped_early is None  # PID stays stable whatever the jitter
    assert res.nodes["plant"]["ticks"] == 3001  # the plant keeps simulated = wall time
    # the loop ran (measured on a loaded machine: 1,031 of 3,001 periods computed, the rest
    # caught up; at 10 kHz it was 0 to 294 of 30,001)
    assert ctl["ticks"] > 100
    # the timer honours its 1 ms period (never a busy loop); how late it runs on a loaded
    # machine is the verdict's business and a benchmark's, not this test's
    assert ctl["period_p50_us"] > 200
    assert ctl["period_p50_us"] <= ctl["period_p99_us"] <= ctl["period_max_us"]
    assert ctl["work_p99_us"] > 0 and ctl["age_p50_us"] > 0
    assert ctl["missed_deadlines"] >= 0


def _ticks_done(progress: Path) -> int:
    """The plant's ticks so far, from its progress file (written about once a second)."""
    try:
        return int(json.loads(progress.read_text())["done"])
    except (OSError, ValueError, KeyError):
        return 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGHUP])
def test_interrupted_run_keeps_what_it_recorded(ros_env, tmp_path: Path, reap, sig) -> None:
    """Interrupted, the run is reported as invalid (exit 5) with its metrics in
    metrics.partial.json: metrics.json means a complete run."""
    cmd = [str(EHS), "up", "--duration", "60", "--out", str(tmp_path), "--no-plots", "--quiet"]
    p = subprocess.Popen(cmd, env=os.environ.copy(), start_new_session=True, text=True,
                         stderr=subprocess.PIPE)  # fmt: skip
    reap(p)
    progress = tmp_path / "plant.progress"
    deadline = time.monotonic() + 120
    while _ticks_done(progress) < 2000 and time.monotonic() < deadline:  # 0.2 s simulated
        assert p.poll() is None, p.stderr.read()
        time.sleep(0.1)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == EXIT_INVALID_RUN, err
    assert "interrupted at t =" in err
    assert not (tmp_path / "metrics.json").exists()
    metrics = json.loads((tmp_path / "metrics.partial.json").read_text())
    assert metrics["partial"] is True
    # stable (it never left its range), but not a valid run: it stopped early
    assert metrics["stable"] is True and metrics["stopped_early"].startswith("interrupted")
    assert metrics["valid"] is False and metrics["verdict_reasons"][0].startswith("stopped early")
    assert 0.1 < metrics["duration_s"] < 60  # it ran a while, and stopped long before the end
    # the recorder was stopped with SIGINT too: its file is finished, and holds the run
    data = read_log(tmp_path / "run.mcap")
    assert data.complete and not data.problems
    assert data.count("/ehs/angle") >= metrics["samples"]
