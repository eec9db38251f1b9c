"""Fixtures shared by the offline-tool tests, the ROS tests and the README's blocks."""

from __future__ import annotations

import os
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


@pytest.fixture(scope="session")
def reproduction(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The paper's study as ``ehs reproduce`` runs it (C0-C4, both trajectories, noise off and
    on, the full 20 s, no figures), once per session: ``summary`` (the checks, invalid runs),
    ``runs`` (tables.json's metrics by "noise/trajectory/law") and the ``report`` text.
    Shared by the golden regression test and the engine's per-law bounds."""
    import json

    from ehs_control.core.params import load_config
    from ehs_sim.studies.reproduce import reproduce

    out = tmp_path_factory.mktemp("reproduction")
    summary = reproduce(
        load_config([], []), out, jobs=2, noise_modes=("noise-off", "noise-on"), figures=False
    )
    runs = json.loads((out / "tables.json").read_text())["runs"]
    return {"summary": summary, "runs": runs, "report": (out / "report.md").read_text()}


@pytest.fixture(scope="session")
def ros_domain() -> str:
    """The README blocks' ROS_DOMAIN_ID (they run one after another, each stopping what it
    started): EHS_DOC_DOMAIN if set, else 200 + this process's id modulo 30; under
    pytest-xdist, 200 + the worker's number."""
    if os.environ.get("EHS_DOC_DOMAIN"):
        return os.environ["EHS_DOC_DOMAIN"]
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    return str(200 + (int(worker.removeprefix("gw")) if worker else os.getpid() % 30))
