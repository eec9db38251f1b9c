"""The ROS user's way (issue 26): a colcon workspace ``ws/src/<this checkout>``, ``colcon build``,
the workspace sourced, ``ros2 run``, ``colcon test`` on a few tests and ``colcon test-result``.
colcon comes from PyPI (``colcon-common-extensions``, the test extra); skipped with the reason
where neither it nor a ``ros2`` command is here. About a minute: one build, three tests."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.prefix) / "bin"
COLCON = shutil.which("colcon", path=str(BIN))
ROS2 = shutil.which("ros2", path=str(BIN)) or shutil.which("ros2")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        COLCON is None or ROS2 is None,
        reason="colcon (pip install colcon-common-extensions) or the ros2 command line missing",
    ),
]
#: what `colcon test` runs inside the workspace (not this module: it would recurse)
SUBSET = (
    "test/ros/test_stack.py test/ros/test_ros2_cli.py -k 'test_executables_are_listed_and_run "
    "or test_executables_resolve_through or test_the_tests_use_the_installed'"
)
#: what a workspace copy leaves out: this tree's own builds and outputs (at its top) and caches
_TOP = {".git", ".venv", "build", "install", "log", "out", "results"}
_ANYWHERE = shutil.ignore_patterns("__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache")


def _ignore(folder: str, names: list[str]) -> set[str]:
    top = _TOP.intersection(names) if Path(folder) == ROOT else set()
    return top | _ANYWHERE(folder, names)


def test_colcon_build_ros2_run_colcon_test(ros_env, tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    shutil.copytree(ROOT, ws / "src" / "ehs_stack", ignore=_ignore, symlinks=True)
    # the inner pytest is not a worker of this one's pytest-xdist: it counts from the base
    env = {
        k: v
        for k, v in ros_env.items()
        if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH") and not k.startswith("PYTEST_XDIST")
    }
    env |= {"PATH": f"{BIN}{os.pathsep}{env.get('PATH', '')}", "MPLBACKEND": "Agg",
            "EHS_TEST_DOMAIN_BASE": ros_env["ROS_DOMAIN_ID"]}  # fmt: skip
    build = subprocess.run(
        [COLCON, "build"], cwd=ws, env=env, capture_output=True, text=True, timeout=600
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    assert "doesn't explicitly install the 'package.xml'" not in build.stdout + build.stderr
    prefix = ws / "install" / "ehs_stack"
    script = f"""
        set -e
        source install/setup.bash
        ros2 pkg prefix ehs_sim
        ros2 run ehs_sim plant --help > plant-help.txt
        colcon test --packages-select ehs_stack --pytest-args {SUBSET} -p no:cacheprovider
        colcon test-result --verbose
    """
    done = subprocess.run(
        ["bash", "-c", script], cwd=ws, env=env, capture_output=True, text=True, timeout=900
    )
    out = done.stdout + done.stderr
    assert done.returncode == 0, out[-4000:]
    assert out.splitlines()[0] == str(prefix), out[:1000]  # the workspace's, not the venv's
    assert "Parameters (--ros-args" in (ws / "plant-help.txt").read_text()
    assert "3 tests, 0 errors, 0 failures, 0 skipped" in out, out[-4000:]


def test_the_subset_names_real_tests() -> None:
    """The names ``colcon test`` selects exist (a renamed test would leave it testing nothing)."""
    words = shlex.split(SUBSET)
    files = [w for w in words if w.endswith(".py")]
    names = words[words.index("-k") + 1].split(" or ")
    text = "".join((ROOT / f).read_text() for f in files)
    assert all(f"def {name}" in text for name in names), names
