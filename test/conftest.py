"""Fixtures shared by the offline-tool and the ROS tests."""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Callable[[str, str], Path]]:
    """``tmpfs(name, options)``: a tmpfs mounted at ``tmp_path/name`` with mount ``options``
    (e.g. ``size=2m``, ``size=1m,ro``); skips the test without mount rights; unmounted after."""
    mounted: list[Path] = []

    def _mount(name: str, options: str) -> Path:
        mnt = tmp_path / name
        mnt.mkdir()
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(mnt)], capture_output=True
        )
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
        mounted.append(mnt)
        return mnt

    yield _mount
    for mnt in mounted:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
