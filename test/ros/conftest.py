"""Fixtures for tests that run real ROS 2 processes over real DDS, on loopback only."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_control.ros.contract import FASTDDS_PROFILE

_DOMAINS = itertools.count(120 + os.getpid() % 40)


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Loopback-only discovery and a ROS_DOMAIN_ID no other test of this session uses."""
    domain = str(next(_DOMAINS) % 230)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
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
