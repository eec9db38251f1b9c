"""The recorder and replay over real DDS: crash safety, and a replay recorded back unchanged."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_control.ros import wire  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.log.reader import read_log  # noqa: E402
from ehs_sim.log.run_log import write_run_log  # noqa: E402
from ehs_sim.stack.ament import resolve_executable

EHS = Path(sys.prefix) / "bin" / "ehs"


def _progress(path: Path) -> int:
    try:
        return int(json.loads(path.read_text())["done"])
    except (OSError, ValueError, KeyError):
        return 0


def _child(parent: int, needle: str, timeout: float = 60) -> int:
    """pid of the child process of ``parent`` whose command line contains ``needle``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid in Path(f"/proc/{parent}/task/{parent}/children").read_text().split():
            try:
                if needle in Path(f"/proc/{pid}/cmdline").read_text():
                    return int(pid)
            except OSError:
                continue
        time.sleep(0.1)
    raise AssertionError(f"no child {needle!r} of {parent}")


def test_a_killed_recorder_leaves_a_readable_incomplete_file(ros_env, tmp_path: Path, reap) -> None:
    """SIGKILL mid-run: everything up to the last closed chunk reads, by our reader and by
    mcap's non-indexed reader; at most ``flush_period`` of messages is lost."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    flush = 0.2
    cmd = [str(EHS), "up", "--duration", "60", "--out", str(tmp_path), "--no-plots", "--quiet",
           "--set", f"recorder.flush_period={flush}",
           "--set", "recorder.chunk_size=4194304"]  # fmt: skip
    p = subprocess.Popen(cmd, env=os.environ.copy(), start_new_session=True, text=True,
                         stderr=subprocess.PIPE)  # fmt: skip
    reap(p)
    recorder = _child(p.pid, "ehs_sim.nodes.recorder")
    progress = tmp_path / "plant.progress"
    deadline = time.monotonic() + 90
    while _progress(progress) < 2000 and time.monotonic() < deadline:
        time.sleep(0.05)
    first, t_first = _progress(progress), time.monotonic()
    while _progress(progress) == first and time.monotonic() < deadline:
        time.sleep(0.01)  # the plant writes the file once a second: catch a fresh value
    done_at_kill = _progress(progress)
    rate = (done_at_kill - first) / (time.monotonic() - t_first)
    os.kill(recorder, signal.SIGKILL)
    _, err = p.communicate(timeout=60)
    assert p.returncode != 0 and "recorder exited" in err

    assert not (tmp_path / "run.mcap").exists()  # the final name is for a file closed whole
    assert not (tmp_path / "metrics.json").exists()
    path = tmp_path / "run.incomplete.mcap"
    data = read_log(path)
    assert not data.complete and data.problems
    n = data.count("/ehs/angle")
    # lost: at most the chunk in progress (flush_period old) and the queue; the plant's
    # progress file is up to a second behind the kill, so it bounds the ticks from below
    assert n >= done_at_kill - 2 * flush * max(rate, 1000), (n, done_at_kill, rate)
    stamps = [wire.header_stamp(m.data) for m in data.messages["/ehs/angle"]]
    assert sorted(set(stamps)) == [k * 100_000 for k in range(len(set(stamps)))]
    # mcap's own reader, without summary or index, reads the same messages
    count = 0
    with path.open("rb") as f:
        try:
            for _schema, channel, _message in NonSeekingReader(f).iter_messages(
                log_time_order=False
            ):
                count += channel.topic == "/ehs/angle"
        except McapError:
            pass
    assert count == n


REPLAY_SECONDS = 0.3


def test_replay_is_recorded_back_unchanged(ros_env, tmp_path: Path, reap) -> None:
    cfg = load_config([], [f"run.duration={REPLAY_SECONDS}"])
    original = tmp_path / "run.mcap"
    write_run_log(simulate(cfg), original)
    copy = tmp_path / "copy.mcap"
    rec = subprocess.Popen(
        [str(resolve_executable("ehs_sim", "recorder")), "--ros-args", "-p", f"path:={copy}"],
        env=ros_env, start_new_session=True, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    reap(rec)
    for line in rec.stderr:  # its subscriptions exist once it says so
        if "recording" in line:
            break
    done = subprocess.run([str(EHS), "replay", str(original), "--quiet", "--delay", "1.0"],
                          env=ros_env, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    time.sleep(0.5)
    rec.send_signal(signal.SIGINT)
    rec.communicate(timeout=30)
    assert rec.returncode == 0
    a, b = read_log(original), read_log(copy)
    assert b.complete and not b.problems
    n = round(REPLAY_SECONDS / 1e-4) + 1
    lost = b.metadata.get("ehs_recorder", {})
    for topic in ("/ehs/angle", "/ehs/pump_voltage", "/ehs/controller/state", "/ehs/sim/truth"):
        sent = [m.data for m in a.messages[topic]]
        got = [m.data for m in b.messages[topic]]
        assert len(sent) == n
        # best effort in real time: order kept and bytes unchanged; a message the recorder
        # missed (a loaded machine) is one it counted, from the publisher's sequence numbers
        rest = iter(enumerate(sent))
        at = [next(i for i, x in rest if x == g) for g in got]  # StopIteration: reordered
        assert len(at) == len(got), (topic, "reordered or altered")
        # every message missing up to the last one taken is counted, from the publisher's
        # sequence numbers: lost in between, or sent before the first one taken (while the
        # recorder's reader was matching the writer). After the last one taken, sequence
        # numbers cannot show a loss (seen once under a CPU hog, over UDP: the last 1,059)
        missed = int(lost.get(f"lost {topic}", 0)) + int(lost.get(f"before first {topic}", 0))
        assert (at[-1] + 1) - len(got) == missed, topic
    # sim-time log: /clock went out with the rest, and the copy's log times follow it
    clock_missed = int(lost.get("lost /clock", 0)) + int(lost.get("before first /clock", 0))
    assert b.count("/clock") + clock_missed == a.count("/clock")
    last = b.messages["/ehs/angle"][-1]
    assert last.log_time == wire.header_stamp(last.data)
    spec = [wire.decode_string(m.data) for m in b.messages["/ehs/reference/spec"]]
    assert spec == [wire.decode_string(a.messages["/ehs/reference/spec"][0].data)]


def test_replay_of_a_damaged_log_replays_what_it_can_and_exits_3(ros_env, tmp_path: Path):
    """As ``ehs report``, ``rerun`` and ``info`` do: the readable part goes out, exit 3."""
    whole = tmp_path / "run.mcap"
    write_run_log(simulate(load_config([], ["run.duration=0.2"])), whole)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])
    args = ["replay", "--delay", "0", "--rate", "100"]
    done = subprocess.run([str(EHS), *args, str(whole)], env=ros_env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    done = subprocess.run([str(EHS), *args, str(cut)], env=ros_env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 3, done.stderr
    assert "warning: " in done.stderr and "Traceback" not in done.stderr
    assert "replayed " in done.stdout and "/ehs/angle" in done.stdout  # the readable part
