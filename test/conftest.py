"""Fixtures shared by the offline-tool tests, the ROS tests and the README's blocks."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

#: The xdist group of every test that brings up ROS nodes (:func:`pytest_collection_modifyitems`).
ROS_GROUP = "ros"
#: The xdist group of the ROS tests marked ``lockstep`` (``pytest.ini``): their stacks run in
#: lockstep only and they bound nothing on the wall clock, so they run beside the other ROS
#: tests, on the other worker (:func:`pytest_collection_modifyitems`).
LOCKSTEP_GROUP = "ros-lockstep"


#: Fixtures that give a test a ROS domain of its own (it brings up nodes over DDS).
ROS_FIXTURES = frozenset({"ros_env", "ros_domain", "conformance_env"})


def _relative(item: pytest.Item, root: Path) -> Path:
    """The test's file relative to the rootdir (absolute if it lies outside)."""
    path = Path(item.path)
    return path.relative_to(root) if path.is_relative_to(root) else path


def brings_up_nodes(item: pytest.Item, root: Path) -> bool:
    """Whether a test brings up ROS nodes over DDS: those in ``test/ros``, the docs' blocks,
    and any test that takes a domain (:data:`ROS_FIXTURES`)."""
    rel = _relative(item, root)
    in_ros = rel.parts[:2] == ("test", "ros") or rel.name == "test_readme_blocks.py"
    return in_ros or not ROS_FIXTURES.isdisjoint(getattr(item, "fixturenames", ()))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Groups for pytest-xdist's ``--dist loadgroup`` (``scripts/test.sh``): the tests that
    bring up ROS nodes form one group, run one after another on one worker, while each other
    file is a group of its own, on whichever worker is free (as ``--dist loadfile``: module
    fixtures are built once). Beside an offline test a stack runs as under one CPU hog.

    The ROS tests marked ``lockstep`` form a second group, which runs beside the first: a
    lockstep stack's nodes wait for each other, so a busy core slows it but changes no result
    (two lockstep stacks without a recorder ran about as fast at once as one alone, and with
    the recorder 1.6x slower each). Without that group the first one was the suite's long
    pole, the other worker idle for its last 6 min."""
    root = Path(config.rootpath)
    for item in items:
        if not brings_up_nodes(item, root):
            group = _relative(item, root).as_posix()
        elif item.get_closest_marker("lockstep") is not None:
            group = LOCKSTEP_GROUP
        else:
            group = ROS_GROUP
        item.add_marker(pytest.mark.xdist_group(group))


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
    pytest-xdist, 200 + the worker's number after the session's own offset (a crashed earlier
    session's leftovers are on another domain)."""
    from ehs_control.driver.conformance import session_offset

    if os.environ.get("EHS_DOC_DOMAIN"):
        return os.environ["EHS_DOC_DOMAIN"]
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:
        return str(200 + os.getpid() % 30)
    return str(200 + (session_offset(30) + int(worker.removeprefix("gw"))) % 30)


#: A third party's pump driver (its parameter section only), as its own distribution ships it.
ACME_PUMP = '''
"""acme_pump: a third party's pump driver, its parameter section only."""
from ehs_control.core.params import DRIVER_SAFETY, Param, register_section

register_section(
    "acme",
    [
        Param("period", 1.0e-4, "acme loop period", "s", 0.0, 0.1, True),
        Param("gain", 2.0, "acme drive gain", "1/V", 0.0, 10.0),
        *DRIVER_SAFETY,
    ],
)
'''


@pytest.fixture
def acme_pump(tmp_path: Path) -> Path:
    """A directory holding the ``acme_pump`` distribution (a bare .dist-info naming its module
    in the entry-point group ``ehs_control.parameters``): put it on PYTHONPATH."""
    root = tmp_path / "acme_site"
    root.mkdir()
    (root / "acme_pump.py").write_text(ACME_PUMP)
    info = root / "acme_pump-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-pump\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[ehs_control.parameters]\nacme = acme_pump\n")
    return root
