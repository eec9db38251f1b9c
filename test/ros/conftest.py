"""Fixtures for tests that run real ROS 2 processes over real DDS, on loopback only."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest

from ehs_control.driver.conformance import domain_ids
from ehs_control.ros.contract import FASTDDS_PROFILE

# each test's ROS_DOMAIN_ID: 10..179 (the conformance kit uses 180..199, the README blocks 200+)
_DOMAINS = domain_ids(10, 179)


def installed_prefix() -> Path:
    """The install prefix of the ``ehs_control`` these tests import: the first parent of the
    module holding its ament index marker (a venv's ``sys.prefix`` after ``pip install .``, a
    colcon workspace's ``install/ehs_stack`` after ``colcon build``); else the first entry of
    a sourced ``AMENT_PREFIX_PATH`` that has it; else this interpreter's prefix."""
    import ehs_control

    marker = Path("share") / "ament_index" / "resource_index" / "packages" / "ehs_control"
    here = Path(ehs_control.__file__).resolve().parents
    sourced = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in (*here, *sourced):
        if (prefix / marker).is_file():
            return prefix
    return Path(sys.prefix)


def ament_prefix_path(current: str) -> str:
    """``AMENT_PREFIX_PATH`` with the tested package's prefix first: a sourced workspace's
    entries are kept (after it), and this interpreter's prefix (the ROS wheels) is added last
    when missing."""
    paths = [str(installed_prefix()), *current.split(os.pathsep), sys.prefix]
    return os.pathsep.join(dict.fromkeys(p for p in paths if p))


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by mark
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The driver conformance kit's tests (``test_driver_conformance``, ``test_canopen402_ros``
    import them) bound reactions on the system clock: marked ``realtime``."""
    for item in items:
        function = getattr(item, "function", None)
        if getattr(function, "__module__", "") == "ehs_control.driver.conformance":
            item.add_marker(pytest.mark.realtime)


@pytest.fixture
def package_prefix() -> Path:
    """:func:`installed_prefix`."""
    return installed_prefix()


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Loopback-only discovery, a ROS_DOMAIN_ID no other test of this session uses, and the
    ament index of the environment (a sourced workspace is respected) with the package under
    test first."""
    domain = str(next(_DOMAINS))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    monkeypatch.setenv(
        "AMENT_PREFIX_PATH", ament_prefix_path(os.environ.get("AMENT_PREFIX_PATH", ""))
    )
    profile = installed_prefix() / "share" / "ehs_stack" / "config" / "fastdds.xml"
    monkeypatch.setenv(
        "FASTRTPS_DEFAULT_PROFILES_FILE", str(profile if profile.is_file() else FASTDDS_PROFILE)
    )
    return dict(os.environ)


@pytest.fixture
def reap():
    """Register Popen objects; they are killed (with their process groups) after the test."""
    procs: list[subprocess.Popen] = []
    yield procs.append
    killed = False
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, 9)
            except (ProcessLookupError, PermissionError):
                p.kill()
            p.wait()
            killed = True
    if killed:
        fastdds = Path(sys.prefix) / "bin" / "fastdds"
        if fastdds.exists():
            subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False)


@pytest.fixture
def spun_node(ros_env):  # noqa: ARG001 - the node must live in the test's domain
    """A factory of probe nodes: ``spun_node(name)`` gives an rclpy node spun by a thread of
    its own (its own context); every one is shut down after the test."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    made: list[tuple[Any, Any, Any, threading.Thread, list[bool]]] = []

    def make(name: str) -> Any:
        context = rclpy.Context()
        rclpy.init(context=context)
        node = rclpy.create_node(name, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        running = [True]

        def spin() -> None:
            while running[0]:
                executor.spin_once(timeout_sec=0.01)

        thread = threading.Thread(target=spin, daemon=True)
        thread.start()
        made.append((context, node, executor, thread, running))
        return node

    yield make
    for context, node, executor, thread, running in made:
        running[0] = False
        thread.join(timeout=2)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()


@pytest.fixture
def ehs_view(ros_env, reap):
    """A factory: ``ehs_view(duration)`` starts ``ehs view`` on a free loopback port (20 Hz)
    for ``duration`` s, waits until it serves, and returns the port."""
    import socket

    def start(duration: float) -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        view = subprocess.Popen(
            [str(Path(sys.prefix) / "bin" / "ehs"), "view", "--port", str(port), "--rate", "20",
             "--duration", f"{duration:g}"], env=ros_env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        reap(view)
        line = view.stdout.readline()
        assert "serving the stack" in line, line
        return port

    return start


@pytest.fixture(scope="session")
def npm_modules(request: pytest.FixtureRequest) -> Callable[..., Path]:
    """:func:`install_npm_modules` with this session's pytest cache."""
    return functools.partial(install_npm_modules, request.config)


def install_npm_modules(
    config: pytest.Config, cache: str, name: str, packages: Sequence[str], script: Path
) -> Path:
    """A folder of pytest's cache (``cache``) where npm installed ``packages`` (once: again only
    when the list changes), with a copy of ``script``: Foxglove's own client libraries for the
    tests that read our files and streams with them. Skips when node/npm are missing or the
    install fails (no registry)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are needed for Foxglove's own libraries")
    where = Path(config.cache.mkdir(cache))
    stamp = where / "installed.txt"
    if not stamp.is_file() or stamp.read_text() != "\n".join(packages):
        (where / "package.json").write_text(f'{{"name": "{name}", "private": true}}\n')
        done = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--no-save",
                               *packages], cwd=where, capture_output=True, text=True,
                              timeout=600)  # fmt: skip
        if done.returncode != 0:
            pytest.skip(f"npm install failed: {done.stderr.strip()[-400:]}")
        stamp.write_text("\n".join(packages))
    shutil.copy(script, where / script.name)
    return where
