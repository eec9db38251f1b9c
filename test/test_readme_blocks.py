"""Every shell block of the README and of the site's pages (``docs/*.md``) runs: each
```` ```bash ```` block, as written, in one scratch folder with this environment's ``.venv``
(``.venv`` and ``config`` linked there), ROS on loopback and a domain of its own. Durations
are shortened through ONE variable, ``EHS_DOC_DURATION`` [s] (default 1): ``--duration N``,
``run.duration:=N`` and ``duration:=N`` become that value, every other word stays. A block
preceded by ``<!-- doc-test: skip (REASON) -->`` (hardware, a display, the top-level scripts
that would run this test again) is skipped with its reason; one preceded by ``<!-- doc-test:
as written (REASON) -->`` (a run that is ended by Ctrl-C, not by its length) keeps its
durations. Each block runs in its own session, with ``set -euo pipefail``, within a timeout;
whatever it leaves running is stopped. The skipped blocks are counted per file."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: the files whose blocks run: the README, then every page of the site
DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]
#: skipped blocks per file (each marked with its reason): the two top-level commands, the
#: three-process wall-clock run and the in-process wall-clock C4 run (both miss periods on a
#: loaded 2-core machine: verdict invalid, exit 5), a real CAN drive, a drive simulator that
#: serves until Ctrl-C, and a colcon workspace from a placeholder path (test/ros/test_colcon.py
#: runs those steps)
EXPECTED_SKIPS = {
    "README.md": 1,
    "docs/canopen.md": 1,
    "docs/drivers.md": 1,
    "docs/in-process.md": 1,
    "docs/ros-stack.md": 1,
    "docs/ros-user.md": 1,
}
#: the one knob: run lengths in the README's blocks become this many seconds
DURATION = os.environ.get("EHS_DOC_DURATION", "1")
#: per block [s]: a few runs, node start-ups on a loaded 2-core machine
TIMEOUT_S = 420
_MARK = re.compile(r"<!--\s*doc-test:\s*(?P<what>skip|as written)\s*\((?P<why>[^)]*)\)\s*-->$")
_DURATIONS = re.compile(r"(--duration[ =]|run\.duration:=|\bduration:=)[0-9.]+")


def readme_blocks(text: str) -> list[tuple[int, str, str | None]]:
    """(line number, body, skip reason or None) of every ```` ```bash ```` block; the body
    is shortened unless marked ``as written``."""
    lines = text.splitlines()
    out = []
    i = 0
    while i < len(lines):
        if lines[i].strip() == "```bash":
            j = i + 1
            while lines[j].strip() != "```":
                j += 1
            before = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
            mark = _MARK.match(before.strip())
            body = "\n".join(lines[i + 1 : j])
            if not (mark and mark["what"] == "as written"):
                body = shortened(body)
            skip = mark["why"] if mark and mark["what"] == "skip" else None
            out.append((i + 1, body, skip))
            i = j
        i += 1
    return out


def shortened(body: str, duration: str = DURATION) -> str:
    """``body`` with every run length set to ``duration`` seconds."""
    return _DURATIONS.sub(lambda m: m.group(1) + duration, body)


def kill_session(sid: int) -> None:
    """SIGKILL every process of session ``sid``: a block's own process groups too (``set -m``
    gives each background job one, which killing the block's group would miss)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid:  # after "pid (comm)": state, ppid, pgrp, session
            try:
                os.kill(int(stat.parent.name), signal.SIGKILL)
            except ProcessLookupError:
                pass


BLOCKS = [
    (path.relative_to(ROOT).as_posix(), line, body, why)
    for path in DOCS
    for line, body, why in readme_blocks(path.read_text())
]


def test_the_blocks_are_found_and_shortened() -> None:
    assert len(BLOCKS) >= 12
    skips: dict[str, int] = {}
    for name, _, _, why in BLOCKS:
        if why is not None:
            skips[name] = skips.get(name, 0) + 1
    assert skips == EXPECTED_SKIPS, [(n, w) for n, _, _, w in BLOCKS if w is not None]
    bodies = [body for _, _, body, _ in BLOCKS]
    assert len(set(bodies)) == len(bodies), "a block is written twice: keep one, link to it"
    assert shortened("ehs up --duration 20 -p run.duration:=5.0 duration:=10 law:=pid") == (
        f"ehs up --duration {DURATION} -p run.duration:={DURATION} duration:={DURATION} law:=pid"
    )


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One folder for every block, as a user's checkout: ``.venv`` and ``config`` linked."""
    here = tmp_path_factory.mktemp("readme")
    (here / ".venv").symlink_to(Path(sys.prefix))
    (here / "config").symlink_to(Path(sys.prefix) / "share" / "ehs_stack" / "config")
    return here


#: a block that runs the stack on the wall clock (``wall`` in it) keeps periods a second test
#: beside it would take: marked ``realtime``, which ``scripts/test.sh`` runs alone
PARAMS = [
    pytest.param(
        name,
        line,
        body,
        why,
        id=f"{name}:{line}",
        marks=[pytest.mark.realtime] if "wall" in body else [],
    )
    for name, line, body, why in BLOCKS
]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "line", "body", "why"), PARAMS)
def test_readme_block_runs(
    ros_domain: str, scratch: Path, name: str, line: int, body: str, why: str | None
) -> None:
    if why is not None:
        pytest.skip(why)
    env = {
        **os.environ,
        "PATH": f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}",
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": ros_domain,
        "MPLBACKEND": "Agg",
        "PYTHONUNBUFFERED": "1",
    }
    script = "set -euo pipefail\n" + body
    log = scratch / f"block-{Path(name).stem}-{line}.log"  # a file: no pipe a leftover holds
    with log.open("w") as out_file:
        proc = subprocess.Popen(
            ["bash", "-c", script], cwd=scratch, env=env, stdout=out_file,
            stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
    timed_out = False
    try:
        proc.wait(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        timed_out = True
    finally:
        kill_session(proc.pid)  # whatever the block left running (all of it on a timeout)
    proc.wait()
    out = log.read_text()
    if timed_out:
        pytest.fail(f"{name}:{line} did not end within {TIMEOUT_S} s:\n{out[-4000:]}")
    assert proc.returncode == 0, f"{name}:{line} exit {proc.returncode}:\n{out[-4000:]}"
    assert "Traceback" not in out, f"{name}:{line}:\n{out[-4000:]}"
