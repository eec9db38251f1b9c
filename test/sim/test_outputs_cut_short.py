"""Outputs that cannot be mistaken (issue 25): SIGTERM and SIGHUP stop ``ehs simulate`` as
Ctrl-C does (nothing partial left); a run cut short writes ``metrics.partial.json``, never
``metrics.json``; a node's record and the recorder's log never keep a final name when torn."""

from __future__ import annotations

import errno
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_control.ros.record import FlightRecord, load_record
from ehs_sim.core.engine import simulate
from ehs_sim.output.writers import METRICS_PARTIAL, prepare_out_dir, write_run

EHS = Path(sys.prefix) / "bin" / "ehs"


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_sigterm_or_sighup_while_run_mcap_is_written_leaves_nothing(tmp_path: Path, sig, code):
    pytest.importorskip("rclpy")
    out = tmp_path / "run"
    p = subprocess.Popen(
        [str(EHS), "simulate", "--quiet", "--duration", "20", "--no-plots", "--out", str(out)],
        stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGTERM, sig)],
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (out / "run.mcap.partial").exists() and time.monotonic() < deadline:
            assert p.poll() is None, p.stderr.read()
            time.sleep(0.02)
        time.sleep(0.3)  # the writers are at work
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == code, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"interrupted by {signal.Signals(sig).name}" in lines[0] and "no metrics.json" in err
    assert list(out.iterdir()) == []


def test_a_run_cut_short_writes_metrics_partial_json_only(tmp_path: Path) -> None:
    result = simulate(load_config([], ["run.duration=0.05", "plant.noise.enabled=false"]))
    result.stopped_early = "interrupted at t = 0.0500 s"
    out = tmp_path / "run"
    write_run(result, out, plots=False)  # an earlier, complete run in the same directory
    assert (out / "metrics.json").exists()
    metrics = write_run(result, out, plots=False, complete=False)
    assert not (out / "metrics.json").exists()
    on_disk = json.loads((out / METRICS_PARTIAL).read_text())
    assert on_disk == metrics and on_disk["partial"] is True
    assert sorted(p.name for p in out.iterdir()) == [METRICS_PARTIAL, "params.yaml",
                                                     "timeseries.csv"]  # fmt: skip
    prepare_out_dir(out)  # the next run starts without it
    assert not (out / METRICS_PARTIAL).exists()


def test_a_record_that_cannot_be_saved_leaves_no_part_file_and_its_spool(
    tmp_path: Path, monkeypatch
) -> None:
    rec = FlightRecord(("tick", "u"))
    path = tmp_path / "plant.npz"
    rec.spool_to(path, {"n_ticks": 10})
    for k in range(5):
        rec.next_row()[:] = (k, 2.0 * k)
    rec.flush()
    original = np.savez

    def savez(file, **arrays) -> None:  # noqa: ANN001, ANN003 - half written, then a full disk
        original(file, **arrays)
        Path(file).write_bytes(Path(file).read_bytes()[:100])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", savez)
    with pytest.raises(OSError, match="No space"):
        rec.save(path, {"n_ticks": 10, "complete": True})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plant.npz.rows", "plant.npz.rows.json"]
    cols, meta = load_record(path)  # what was recorded is still there, marked incomplete
    assert cols["u"].tolist() == [0.0, 2.0, 4.0, 6.0, 8.0] and meta["complete"] is False


def test_the_recorders_bag_has_its_final_name_only_when_closed_whole(
    tmp_path: Path, monkeypatch
) -> None:
    pytest.importorskip("rclpy")
    from ehs_control.ros.bag import BagWriter, QosYaml, incomplete_path
    from ehs_control.ros.mcap_writer import McapWriter
    from ehs_sim.log.reader import read_log

    msg = b"\0\1\0\0\2\0\0\0a\0\0\0"  # std_msgs/String "a"
    path = tmp_path / "run.mcap"
    assert incomplete_path(path) == tmp_path / "run.incomplete.mcap"
    w = BagWriter(path, recoverable=True)
    w.add_topic("/t", "std_msgs/msg/String", QosYaml())
    w.write("/t", 1, msg)
    assert incomplete_path(path).exists() and not path.exists()
    w.close()
    assert path.exists() and not incomplete_path(path).exists()
    assert read_log(path).complete
    # a full disk at the end: the file keeps the name that says so, and what was flushed reads
    path = tmp_path / "full.mcap"
    w = BagWriter(path, recoverable=True)
    w.add_topic("/t", "std_msgs/msg/String", QosYaml())
    for k in range(10):
        w.write("/t", k, msg)
    w.flush()

    def finish(self) -> None:  # noqa: ANN001
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(McapWriter, "finish", finish)
    with pytest.raises(OSError, match="No space"):
        w.close()
    assert not path.exists()
    data = read_log(incomplete_path(path))
    assert not data.complete and data.count("/t") == 10
