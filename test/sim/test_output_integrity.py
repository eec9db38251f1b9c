"""Interrupted or failed output never looks complete.

Every output is written under ``<name>.partial`` and renamed when complete, ``metrics.json``
last; a full disk or Ctrl-C leaves no partial file, no ``metrics.json`` and one line naming the
file (exit 2 for a write error, 130 for Ctrl-C).
"""

from __future__ import annotations

import errno
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ehs_control.core.errors import OutputError
from ehs_control.core.params import load_config
from ehs_sim.cli.main import main
from ehs_sim.core.engine import simulate
from ehs_sim.core.verdict import EXIT_INVALID_RUN
from ehs_sim.output import writers as output
from ehs_sim.output.writers import write_run

EHS = Path(sys.prefix) / "bin" / "ehs"
SHORT = ["--duration", "0.3", "--quiet"]
TICKS = 3001


def _one_error_line(err: str, *names: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for name in names:
        assert name in lines[0], (name, err)
    return lines[0]


def _assert_nothing_looks_complete(out: Path, missing: str) -> None:
    """No metrics.json, no ``missing``, no partial file; what is there is whole."""
    names = sorted(p.name for p in out.iterdir())
    assert "metrics.json" not in names and missing not in names, names
    assert not [n for n in names if "partial" in n], names
    if "params.yaml" in names:
        assert load_config([out / "params.yaml"]).get("run.duration") == 0.3
    if "timeseries.csv" in names:
        assert len(pd.read_csv(out / "timeseries.csv")) == TICKS // 10 + 1


def _fault(kind: str) -> BaseException:
    """What a fake write raises half way: a full disk or Ctrl-C."""
    if kind == "enospc":
        return OSError(errno.ENOSPC, "No space left on device")
    return KeyboardInterrupt()


def _inject(monkeypatch: pytest.MonkeyPatch, stage: str, kind: str) -> None:
    """Make the writer of ``stage`` write part of its file, then fail with ``_fault(kind)``."""
    if stage in ("params.yaml", "metrics.json"):
        original = Path.write_text

        def write_text(self: Path, data: str, *args, **kwargs) -> int:  # noqa: ANN002, ANN003
            if self.name.startswith(stage):
                original(self, data[: len(data) // 2], *args, **kwargs)
                raise _fault(kind)
            return original(self, data, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", write_text)
    elif stage == "timeseries.csv":  # (its header is written, then the rows fail)

        def csv_rows(data: np.ndarray) -> str:
            raise _fault(kind)

        monkeypatch.setattr(output, "csv_rows", csv_rows)
    elif stage == "tracking.png":
        import ehs_sim.output.plots as plots

        def draw(self, out_dir: Path) -> list[Path]:  # noqa: ANN001
            (out_dir / "tracking.png").write_bytes(b"\x89PNG half")
            raise _fault(kind)

        monkeypatch.setattr(plots.RunPlots, "draw", draw)
    else:  # run.mcap: fail after a chunk is on disk
        pytest.importorskip("rclpy")
        from ehs_control.ros.mcap_writer import McapWriter

        original_finish = McapWriter.finish_chunk
        chunks = []

        def finish_chunk(self) -> None:  # noqa: ANN001
            if chunks:
                raise _fault(kind)
            chunks.append(self._stream.tell())
            original_finish(self)

        monkeypatch.setattr(McapWriter, "finish_chunk", finish_chunk)


@pytest.mark.parametrize("kind", ["enospc", "sigint"])
@pytest.mark.parametrize(
    "stage", ["params.yaml", "timeseries.csv", "tracking.png", "run.mcap", "metrics.json"]
)
def test_a_write_that_fails_half_way_leaves_nothing_that_looks_complete(
    tmp_path: Path, capsys, monkeypatch, stage: str, kind: str
) -> None:
    out = tmp_path / "run"
    # an earlier complete run in the same directory must not survive as "complete"
    assert main(["simulate", *SHORT, "--no-plots", "--no-mcap", "--out", str(out)]) == 0
    assert (out / "metrics.json").exists()
    _inject(monkeypatch, stage, kind)
    extra = [] if stage == "tracking.png" else ["--no-plots"]
    extra += [] if stage in ("run.mcap", "metrics.json") else ["--no-mcap"]
    status = main(["simulate", *SHORT, *extra, "--out", str(out)])
    err = capsys.readouterr().err
    if kind == "enospc":
        assert status == 2
        line = _one_error_line(err, "No space left on device", "no metrics.json")
    else:
        assert status == 130
        line = _one_error_line(err, "interrupted", "no metrics.json")
    named = "the plots" if stage == "tracking.png" else str(out / stage)
    assert named in line
    _assert_nothing_looks_complete(out, stage)


def test_ctrl_c_during_the_simulation_writes_nothing(tmp_path: Path, capsys, monkeypatch) -> None:
    import ehs_sim.core.engine as engine

    def interrupted(cfg, *, voltage_profile=None, progress=None, **kw):  # noqa: ANN001, ANN003
        progress(5000, 10001)
        raise KeyboardInterrupt

    monkeypatch.setattr(engine, "simulate", interrupted)
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "1", "--quiet", "--out", str(out)]) == 130
    line = _one_error_line(capsys.readouterr().err, "during the simulation", "nothing written")
    assert "t = 0.5000 s of 1 s" in line
    assert list(out.iterdir()) == []


def _ehs_until(out: Path, ready: Path, *args: str) -> subprocess.CompletedProcess:
    """Start ``ehs simulate``, send SIGINT once ``ready`` exists, and collect the result."""
    p = subprocess.Popen(
        [str(EHS), "simulate", "--quiet", "--out", str(out), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a test runner started in the background may ignore SIGINT; the child must not
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while not ready.exists() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert p.poll() is None, "the run ended before it could be interrupted"
        time.sleep(0.3)
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    return subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)


def test_sigint_while_run_mcap_is_written_leaves_nothing(tmp_path: Path) -> None:
    """run.mcap (and timeseries.csv) are written along the run: a SIGINT while they are being
    written leaves no partial file, no metrics.json, and one line saying so."""
    pytest.importorskip("rclpy")
    out = tmp_path / "run"
    done = _ehs_until(out, out / "run.mcap.partial", "--duration", "20", "--no-plots")
    assert done.returncode == 130, done.stderr
    # it lands in the engine ("during the simulation") or in a writer ("while writing ...")
    _one_error_line(done.stderr, "interrupted", "no metrics.json")
    assert list(out.iterdir()) == []


def test_sigint_during_the_simulation_leaves_an_empty_directory(tmp_path: Path) -> None:
    # compile and cache the kernels first: in a fresh clone a SIGINT 0.3 s in lands in numba's
    # compilation (its ctypes callbacks swallow the KeyboardInterrupt), not in the simulation
    warm = [str(EHS), "simulate", "--quiet", "--duration", "0.01", "--no-plots", "--no-mcap"]
    subprocess.run([*warm, "--out", str(tmp_path / "warm")], check=True, timeout=300)
    out = tmp_path / "run"
    done = _ehs_until(out, out, "--duration", "60", "--no-plots", "--no-mcap")
    assert done.returncode == 130, done.stderr
    _one_error_line(done.stderr, "interrupted during the simulation", "nothing written")
    assert list(out.iterdir()) == []


@pytest.fixture
def small_disk(tmpfs):  # noqa: ANN001, ANN201
    """A 2 MB tmpfs (needs mount rights: skipped without them)."""
    return tmpfs("disk", "size=2m")


@pytest.mark.parametrize(
    ("args", "full_at"),
    [(["--every", "1", "--no-mcap"], "timeseries.csv"), ([], "run.mcap")],
)
def test_a_full_disk_gives_one_line_and_no_metrics(small_disk: Path, capsys, args, full_at):
    if full_at == "run.mcap":
        pytest.importorskip("rclpy")
    out = small_disk / "run"
    argv = ["simulate", "--duration", "1", "--no-plots", "--quiet", *args, "--out", str(out)]
    assert main(argv) == 2
    _one_error_line(capsys.readouterr().err, str(out / full_at), "No space left on device")
    names = sorted(p.name for p in out.iterdir())
    assert "metrics.json" not in names and full_at not in names, names
    assert not [n for n in names if "partial" in n], names


def test_metrics_say_partial_when_the_record_ends_early(tmp_path: Path) -> None:
    result = simulate(load_config([], ["run.duration=0.2", "plant.noise.enabled=false"]))
    whole = write_run(result, tmp_path / "whole", plots=False)
    assert whole["partial"] is False and whole["requested_duration_s"] == 0.2
    result.stopped_early = "interrupted at t = 0.2000 s"
    metrics = write_run(result, tmp_path / "cut", plots=False)
    on_disk = json.loads((tmp_path / "cut" / "metrics.json").read_text())
    assert on_disk == metrics
    assert on_disk["partial"] is True and on_disk["stopped_early"].startswith("interrupted")


def test_an_unstable_run_is_marked_partial(tmp_path: Path) -> None:
    out = tmp_path / "run"
    csv = tmp_path / "u.csv"
    csv.write_text("t,u\n0,300\n")  # full speed into the end stop
    argv = ["simulate", *SHORT, "--no-plots", "--no-mcap", "--voltage-profile", str(csv)]
    assert main([*argv, "--out", str(out)]) == EXIT_INVALID_RUN
    m = json.loads((out / "metrics.json").read_text())
    assert m["partial"] is True and "left its range" in m["stopped_early"]
    assert m["stable"] is False and m["valid"] is False
    assert [r.split(":")[0] for r in m["verdict_reasons"]] == ["diverged"]
    assert m["duration_s"] < m["requested_duration_s"] == 0.3


def test_the_atomic_bag_writer_shows_its_file_only_when_complete(tmp_path: Path) -> None:
    pytest.importorskip("rclpy")
    from ehs_control.ros.bag import BagWriter, QosYaml, partial_path
    from ehs_sim.log.reader import read_log

    path = tmp_path / "a.mcap"
    with BagWriter(path, atomic=True) as w:
        w.add_topic("/t", "std_msgs/msg/String", QosYaml())
        w.write("/t", 1, b"\0\1\0\0\2\0\0\0a\0\0\0")
        assert partial_path(path).exists() and not path.exists()
    assert path.exists() and not partial_path(path).exists()
    data = read_log(path)
    assert data.complete and data.count("/t") == 1
    info = data.metadata["rosbag2"]["serialized_metadata"]
    assert f"- {path.name}" in info and "partial" not in info  # the final name, not the temporary
    with pytest.raises(KeyboardInterrupt), BagWriter(tmp_path / "b.mcap", atomic=True) as w:
        w.add_topic("/t", "std_msgs/msg/String", QosYaml())
        raise KeyboardInterrupt
    assert list(tmp_path.glob("b.mcap*")) == []


def test_the_default_bag_writer_is_unchanged_for_the_recorder(tmp_path: Path) -> None:
    pytest.importorskip("rclpy")
    from ehs_control.ros.bag import BagWriter, QosYaml
    from ehs_sim.log.reader import read_log

    path = tmp_path / "r.mcap"
    w = BagWriter(path)
    w.add_topic("/t", "std_msgs/msg/String", QosYaml())
    assert path.exists()  # written under its final name from the start (crash safety)
    w.close()
    with pytest.raises(RuntimeError), BagWriter(tmp_path / "s.mcap") as w:
        raise RuntimeError
    assert read_log(tmp_path / "s.mcap").complete  # finished on the way out, as before


def test_writing_names_the_file_in_an_os_error(tmp_path: Path) -> None:
    target = tmp_path / "x.json"
    with pytest.raises(OutputError, match=r"cannot write .*x\.json: No space left"):
        with output.atomic_path(target) as tmp:
            tmp.write_text("{")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_the_background_writers_see_every_piece_whole_and_their_error_reaches_the_caller():
    """``ehs simulate`` feeds its writers from a thread: each piece is a copy (the engine
    reuses its window at once), all arrive in order, and a writer's failure is raised in the
    engine's thread (at the next piece or at close); ``stop`` abandons what is queued."""
    from ehs_control.core.params import load_config
    from ehs_sim.core.engine import simulate
    from ehs_sim.output.writers import BackgroundSink

    cfg = load_config([], ["run.duration=2"])
    seen: list = []
    writers = BackgroundSink(seen.append)
    simulate(cfg, sink=writers, keep=False)
    writers.close()
    whole = simulate(cfg)
    assert sum(p.t.size for p in seen) == whole.t.size
    np.testing.assert_array_equal(np.concatenate([p.x for p in seen]), whole.x)
    np.testing.assert_array_equal(np.concatenate([p.u for p in seen]), whole.u)

    def full_disk(part) -> None:
        raise OSError(28, "No space left on device")

    failing = BackgroundSink(full_disk)
    with pytest.raises(OSError, match="No space left"):
        simulate(cfg, sink=failing, keep=False)
        failing.close()
    slow = BackgroundSink(lambda part: time.sleep(0.05), depth=2)
    for part in seen[:3]:
        slow(part)
    slow.stop()  # returns once the piece in hand is done; the queued ones are dropped
    assert not slow._thread.is_alive()


def test_csv_rows_are_what_numpy_savetxt_writes(tmp_path: Path) -> None:
    """timeseries.csv's rows are formatted in one call, not by ``np.savetxt``: the same text
    (%.9g, nan, inf, -0, tiny and huge values), and pandas reads back the same numbers."""
    rng = np.random.default_rng(7)
    data = rng.normal(0.0, 1.0, (500, 7)) * 10.0 ** rng.integers(-300, 300, (500, 7))
    data[3, 2], data[4, 1], data[5, 0], data[6, 6] = np.nan, np.inf, -np.inf, -0.0
    ref = tmp_path / "ref.csv"
    np.savetxt(ref, data, delimiter=",", fmt="%.9g")
    assert output.csv_rows(data) == ref.read_text()
    assert output.csv_rows(np.zeros((0, 3))) == ""
    path = tmp_path / "t.csv"
    cols = {f"c{i}": data[:, i] for i in range(data.shape[1])}
    assert output.write_csv(path, cols, every=3) == 167
    back = pd.read_csv(path)
    assert list(back.columns) == list(cols)
    np.testing.assert_allclose(back.to_numpy(), data[::3], rtol=1e-8)


def test_run_mcap_written_on_its_own_thread_fails_like_any_write(tmp_path: Path, monkeypatch):
    """run.mcap is written on a thread of its own: its writer's error reaches the caller as an
    OutputError naming run.mcap, and no partial file or metrics.json is left."""
    from ehs_sim.output.writers import RunOutputs, finish_run

    cfg = load_config([], ["run.duration=0.3"])
    run = simulate(cfg)

    class Failing:
        def __init__(self, path: Path, part) -> None:
            self.path = Path(str(path) + ".partial")
            self.path.write_bytes(b"x")

        def add(self, part) -> None:
            raise OSError(28, "No space left on device")

        def abort(self) -> None:
            self.path.unlink()

    outs = RunOutputs(tmp_path, run.t.size, plots=False, mcap=Failing)
    with pytest.raises(OutputError, match="run.mcap: No space left"):
        finish_run(outs, run, lambda: outs.add(run))
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    assert outs._mcap_thread is None


def test_run_mcap_written_piece_by_piece_holds_every_message_of_the_run(tmp_path: Path):
    """run.mcap fed piece by piece to its writer thread (as ``ehs simulate`` feeds it) holds
    the very messages ``write_run_log`` writes of the whole result, in the same order."""
    pytest.importorskip("rclpy")
    from mcap.reader import make_reader

    from ehs_sim.cli.simulate import _mcap_writer
    from ehs_sim.log.run_log import write_run_log
    from ehs_sim.output.writers import RunOutputs, finish_run, prepare_out_dir

    cfg = load_config([], ["run.duration=0.3", "plant.noise.seed=5"])
    run = simulate(cfg)
    out = prepare_out_dir(tmp_path / "run")
    outs = RunOutputs(out, run.t.size, plots=False, mcap=_mcap_writer(cfg))

    def feed() -> None:
        for lo in range(0, run.t.size, 700):
            outs.add(run.rows(lo, min(lo + 700, run.t.size)))

    finish_run(outs, run, feed)
    write_run_log(run, tmp_path / "whole.mcap")

    def messages(path: Path) -> list[tuple[str, int, bytes]]:
        with path.open("rb") as f:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]

    want = messages(tmp_path / "whole.mcap")
    assert len(want) > 8 * run.t.size
    assert messages(out / "run.mcap") == want
