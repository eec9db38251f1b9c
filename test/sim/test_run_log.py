"""run.mcap from the offline engine: read by independent readers, reported, rerun, damaged."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

pytest.importorskip("rclpy")
pytest.importorskip("mcap")

from ehs_control.core.params import load_config  # noqa: E402
from ehs_sim.core.engine import simulate  # noqa: E402
from ehs_sim.log.reader import read_log  # noqa: E402
from ehs_sim.log.rerun import rerun  # noqa: E402
from ehs_sim.log.run_log import result_from_log, write_run_log  # noqa: E402

EHS = Path(sys.prefix) / "bin" / "ehs"
DURATION = 0.5
N = round(DURATION / 1e-4) + 1


@pytest.fixture(scope="module")
def run_and_log(tmp_path_factory: pytest.TempPathFactory):
    cfg = load_config([], [f"run.duration={DURATION}", "plant.noise.seed=3"])
    result = simulate(cfg)
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    counts = write_run_log(result, path, chunk_size=64 * 1024)
    return result, path, counts


def test_rosbags_reads_every_message_with_the_values_of_the_run(run_and_log) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    result, path, _ = run_and_log
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/ehs/angle"] == N and counts["/ehs/pump_voltage"] == N
        assert counts["/ehs/controller/state"] == N and counts["/ehs/sim/truth"] == N
        assert counts["/clock"] == (N + 9) // 10
        got: dict[str, list] = {}
        for c, t, raw in reader.messages():
            got.setdefault(c.topic, []).append((t, reader.deserialize(raw, c.msgtype)))
    angle = got["/ehs/angle"]
    assert [t for t, _ in angle] == [k * 100_000 for k in range(N)]
    assert np.array_equal([m.position[0] for _, m in angle], result.y_meas)
    assert [m.header.stamp.nanosec for _, m in angle[:3]] == [0, 100_000, 200_000]
    assert np.array_equal([m.effort[0] for _, m in got["/ehs/pump_voltage"]], result.u)
    state = np.array([m.data for _, m in got["/ehs/controller/state"]])
    assert got["/ehs/controller/state"][0][1].layout.dim[0].label.startswith("t,yd,yd_dot")
    assert np.array_equal(state[:, 1:5], result.ref)
    assert np.array_equal(state[:, 7:], result.est, equal_nan=True)
    truth = np.array([m.data for _, m in got["/ehs/sim/truth"]])
    assert np.array_equal(truth[:, 1:5], result.x)
    preview = got["/ehs/reference/preview"][0][1]
    assert preview.joint_names == ["ehs_joint"] and len(preview.points) == 6000
    assert "trajectory:" in got["/ehs/reference/spec"][0][1].data


def test_mcap_ros2_decoder_and_the_rosbag2_record(run_and_log) -> None:
    import yaml
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    result, path, counts = run_and_log
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(counts.values())
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        commands = [
            m.effort[0]
            for _, ch, _, m in reader.iter_decoded_messages(topics=["/ehs/pump_voltage"])
        ]
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    assert np.array_equal(commands, result.u)
    info = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["rosbag2_bagfile_information"]
    assert meta["rosbag2"]["ROS_DISTRO"] == "jazzy"
    assert info["storage_identifier"] == "mcap" and info["message_count"] == sum(counts.values())
    per_topic = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    assert per_topic == counts
    assert info["duration"]["nanoseconds"] == (N - 1) * 100_000


def test_the_log_alone_gives_the_run_back(run_and_log) -> None:
    result, path, _ = run_and_log
    back, info = result_from_log(read_log(path))
    assert info["ticks"] == N and info["clock"] == "sim" and not info["problems"]
    a, b = result.columns(), back.columns()
    assert a.keys() == b.keys()
    for name in a:
        assert np.array_equal(a[name], b[name], equal_nan=True), name
    m1, m2 = result.metrics(), back.metrics()
    m1.pop("wall_time_s"), m2.pop("wall_time_s")
    assert m1 == m2


def test_rerun_of_the_recorded_law_reproduces_its_commands(run_and_log) -> None:
    _, path, _ = run_and_log
    run, _ = result_from_log(read_log(path))
    same = rerun(run)
    assert same.summary()["identical"] and same.law == "ofnbsmc"
    other = rerun(run, "pid")
    s = other.summary()
    assert not s["identical"] and s["rms_difference_v"] > 1.0 and s["compared_ticks"] == N


def test_report_and_rerun_commands(run_and_log, tmp_path: Path) -> None:
    result, path, _ = run_and_log
    done = _ehs("report", str(path), "--out", str(tmp_path / "r"), "--no-plots", "--quiet")
    assert done.returncode == 0, done.stderr
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["rmse_deg"] == result.metrics()["rmse_deg"]
    assert metrics["log"]["ticks"] == N
    done = _ehs("rerun", str(path), "--law", "eso-bsmc", "--out", str(tmp_path / "x"), "--quiet")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "x" / "rerun.png").exists()
    summary = json.loads((tmp_path / "x" / "summary.json").read_text())
    assert summary["rerun_law"] == "eso-bsmc" and summary["recorded_law"] == "ofnbsmc"


def _ehs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(EHS), *args], capture_output=True, text=True, timeout=120)


def test_a_truncated_log_reports_what_it_holds(run_and_log, tmp_path: Path) -> None:
    _, path, _ = run_and_log
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.6)])
    data = read_log(cut)
    assert not data.complete and data.problems
    assert "truncated" in data.problems[0] and str(cut) in data.problems[0]
    n = data.count("/ehs/angle")
    assert 0 < n < N
    # what was read is the beginning of the run, without a hole
    stamps = [int.from_bytes(m.data[4:8], "little") * 10**9 + int.from_bytes(m.data[8:12], "little")
              for m in data.messages["/ehs/angle"]]  # fmt: skip
    assert stamps == [k * 100_000 for k in range(n)]
    done = _ehs("report", str(cut), "--out", str(tmp_path / "r"), "--no-plots", "--quiet")
    assert done.returncode == 3, done.stderr
    assert "Traceback" not in done.stderr
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    # the ticks the plant reported (its truth comes first in a tick: a chunk may end after it,
    # before the tick's angle)
    assert metrics["samples"] == data.count("/ehs/sim/truth") in (n, n + 1)
    assert metrics["stopped_early"].startswith("the log holds")
    done = _ehs("info", str(cut))
    assert done.returncode == 3 and "INCOMPLETE" in done.stdout and "truncated" in done.stderr


def test_a_corrupt_chunk_and_a_non_mcap_file_give_clear_errors(run_and_log, tmp_path: Path):
    _, path, _ = run_and_log
    raw = bytearray(path.read_bytes())
    with path.open("rb") as f:  # the middle chunk, by mcap's own reader's summary
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    chunk = chunks[len(chunks) // 2]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    raw[mid : mid + 64] = bytes(64)  # zeros in the middle of a compressed chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    data = read_log(bad)
    assert data.problems and "unreadable from about byte" in data.problems[0]
    assert 0 < data.count("/ehs/angle") < N
    done = _ehs("report", str(bad), "--out", str(tmp_path / "r"), "--no-plots", "--quiet")
    assert done.returncode == 3 and "Traceback" not in done.stderr
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    for cmd in ("report", "info", "rerun"):
        args = [cmd, str(text)] + (["--out", str(tmp_path / "o")] if cmd != "info" else [])
        done = _ehs(*args)
        assert done.returncode == 2, (cmd, done.stderr)
        assert "is not an MCAP file" in done.stderr and "Traceback" not in done.stderr
    done = _ehs("info", str(tmp_path / "missing.mcap"))
    assert done.returncode == 2 and "cannot open" in done.stderr


def test_the_user_overrides_what_the_log_says(run_and_log, tmp_path: Path) -> None:
    _, path, _ = run_and_log
    data = read_log(path)
    run, _ = result_from_log(data)
    assert run.config["plant"]["noise.seed"] == 3  # from the log, not the default 0
    params = tmp_path / "p.yaml"
    params.write_text("run:\n  ros__parameters:\n    metrics:\n      transient: 0.25\n")
    over, _ = result_from_log(data, [params], ["controller.pid.kp=5.0"])
    assert over.config["run"]["metrics.transient"] == 0.25
    assert over.windows["S1"][0] == 0.25 and over.windows != run.windows
    assert over.config["controller"]["pid.kp"] == 5.0 and over.config["plant"]["noise.seed"] == 3
