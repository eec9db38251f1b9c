"""MCAP recording speed: the writer alone, the reader, and the recorder node over DDS.

Prints figures; asserts nothing. Run from an installed environment (``bash scripts/setup.sh``):

    .venv/bin/python bench/bench_recorder.py [--seconds 5] [--rates 40000 80000 0]

Target (issue 4): >= 100,000 messages/s written, enough for 10 kHz x all per-tick topics
(angle, command, controller state, truth: 40,000 messages/s) with margin.

- writer: :class:`ehs_control.ros.bag.BagWriter` on the stack's four per-tick messages (zstd chunks
  of 1 MiB), in this process;
- columns: the same messages encoded and written in bulk
  (:class:`ehs_control.ros.tick_log.TickMessages`: what ``ehs simulate`` and the in-process
  executive's streamer do, no Python call per message), with every message of the contract's
  six per-tick topics and the named-field twins of the three Float64MultiArray streams every
  ``--named-every`` ticks (0: none);
- reader: :func:`ehs_sim.log.reader.read_log` on that file;
- recorder: ``ros2 run ehs_sim recorder`` as its own process; this process publishes the four
  per-tick topics raw at the given total rate (0 = as fast as it can) for ``--seconds``; the
  figures are what the recorder received, lost (publication sequence gaps) and wrote (the
  recorder writes a named-field twin of each controller state and truth message too: counted
  apart).

DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST always; ROS_DOMAIN_ID 91 unless
set).
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehs_control.ros import wire
from ehs_control.ros.bag import BagWriter, QosYaml
from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_STATE,
    TOPIC_TRUTH,
    TOPICS,
    TRUTH_FIELDS,
)
from ehs_sim.log.reader import read_log

PER_TICK = (TOPIC_ANGLE, TOPIC_COMMAND, TOPIC_CONTROLLER_STATE, TOPIC_TRUTH)


def _messages(n_ticks: int) -> list[tuple[str, int, bytes]]:
    angle = wire.JointValueCodec(JOINT_NAME, "position")
    command = wire.JointValueCodec(PUMP_NAME, "effort")
    state = wire.Float64ArrayEncoder(CONTROLLER_STATE_FIELDS)
    truth = wire.Float64ArrayEncoder(TRUTH_FIELDS)
    rng = np.random.default_rng(0)
    s_rows = rng.standard_normal((n_ticks, len(CONTROLLER_STATE_FIELDS)))
    t_rows = rng.standard_normal((n_ticks, len(TRUTH_FIELDS)))
    out = []
    for k in range(n_ticks):
        t = k * 100_000
        out += [
            (TOPIC_ANGLE, t, angle.encode(t, s_rows[k, 0])),
            (TOPIC_COMMAND, t, command.encode(t, s_rows[k, 1])),
            (TOPIC_CONTROLLER_STATE, t, state.encode(s_rows[k])),
            (TOPIC_TRUTH, t, truth.encode(t_rows[k])),
        ]
    return out


def bench_writer(tmp: Path, n_ticks: int) -> Path:
    msgs = _messages(n_ticks)
    path = tmp / "writer.mcap"
    start = time.perf_counter()
    with BagWriter(path) as w:
        for topic in PER_TICK:
            w.add_topic(topic, TOPICS[topic][0], QosYaml.for_kind("stream"))
        for topic, t, data in msgs:
            w.write(topic, t, data)
    dt = time.perf_counter() - start
    raw = sum(len(d) for _, _, d in msgs)
    size = path.stat().st_size
    print(
        f"writer | {len(msgs) / dt:,.0f} msg/s | {raw / dt / 1e6:.1f} MB/s of messages | "
        f"{len(msgs):,} messages, file {size / 1e6:.1f} MB (zstd {raw / size:.1f}x)"
    )
    start = time.perf_counter()
    data = read_log(path)
    dt = time.perf_counter() - start
    print(f"reader | {sum(data.counts().values()) / dt:,.0f} msg/s | read_log of that file")
    return path


def bench_columns(tmp: Path, n_ticks: int, named_every: int) -> None:
    from ehs_control.ros.contract import DRIVER_STATE_FIELDS
    from ehs_control.ros.tick_log import TickMessages, add_log_topics

    rng = np.random.default_rng(0)
    path = tmp / "columns.mcap"
    start = time.perf_counter()
    with BagWriter(path) as w:
        add_log_topics(w)
        ticks = TickMessages(w, clock_every=1, named_every=named_every)
        for k0 in range(0, n_ticks, 20_000):
            n = min(20_000, n_ticks - k0)
            ticks.write(
                (np.arange(k0, k0 + n, dtype=np.int64) * 100_000).tolist(),
                rng.standard_normal(n), rng.standard_normal(n),
                rng.standard_normal((n, len(DRIVER_STATE_FIELDS) - 1)),
                rng.standard_normal((n, len(CONTROLLER_STATE_FIELDS) - 1)),
                rng.standard_normal((n, len(TRUTH_FIELDS) - 1)), k0=k0,
            )  # fmt: skip
        count = sum(w.counts().values())
    dt = time.perf_counter() - start
    size = path.stat().st_size
    print(
        f"columns (named twins every {named_every} ticks, 0 = none) | {count / dt:,.0f} msg/s | "
        f"{n_ticks / dt:,.0f} ticks/s | {count:,} messages, file {size / 1e6:.1f} MB"
    )


def bench_recorder(tmp: Path, rate: float, seconds: float) -> None:
    import rclpy

    from ehs_control.ros.contract import stream_qos
    from ehs_control.ros.messages import message_class
    from ehs_sim.stack.ament import ament_env, resolve_executable

    env = ament_env()
    os.environ.update(env)
    path = tmp / f"recorder_{int(rate)}.mcap"
    rec = subprocess.Popen(
        [str(resolve_executable("ehs_sim", "recorder")), "--ros-args",
         "-p", f"path:={path}", "-p", f"topics:={','.join(PER_TICK)}"],
        env=env, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    for line in rec.stderr:
        if "recording" in line:
            break
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    pubs = {
        t: node.create_publisher(message_class(TOPICS[t][0]), t, stream_qos()) for t in PER_TICK
    }
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        time.sleep(0.05)
    time.sleep(0.5)
    msgs = _messages(20_000)
    sent = 0
    start = time.perf_counter()
    end = start + seconds
    period = 1.0 / rate if rate > 0 else 0.0
    i = 0
    while (now := time.perf_counter()) < end:
        if period:
            due = start + sent * period
            if due > now:
                if due - now > 2e-4:
                    time.sleep(due - now - 1e-4)
                continue
        topic, _, data = msgs[i]
        pubs[topic].publish(data)
        sent += 1
        i = (i + 1) % len(msgs)
    dt = time.perf_counter() - start
    time.sleep(1.0)
    rec.send_signal(signal.SIGINT)
    rec.communicate(timeout=60)
    node.destroy_node()
    rclpy.shutdown()
    log = read_log(path)
    counts = log.counts()
    written = sum(counts.get(t, 0) for t in PER_TICK)
    twins = sum(n for t, n in counts.items() if t.startswith("/ehs/named/"))
    lost = sum(int(v) for k, v in log.metadata.get("ehs_recorder", {}).items() if k == "lost")
    target = f"{rate:,.0f}" if rate > 0 else "max"
    print(
        f"recorder @ {target} msg/s | sent {sent / dt:,.0f} msg/s | written {written:,} of "
        f"{sent:,} ({written / dt:,.0f} msg/s) | lost {sent - written:,} "
        f"(sequence gaps seen {lost:,}) | named twins written {twins:,}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="publishing time per rate")
    ap.add_argument("--ticks", type=int, default=100_000, help="ticks for the writer bench")
    ap.add_argument("--rates", type=float, nargs="+", default=[40_000, 80_000, 0])
    ap.add_argument("--named-every", type=int, nargs="+", default=[1],
                    help="columns bench: named-field twins every N ticks (0 = none)")  # fmt: skip
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # never off this machine
    os.environ.setdefault("ROS_DOMAIN_ID", "91")
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {sys.version.split()[0]}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        bench_writer(Path(tmp), args.ticks)
        for every in args.named_every:
            bench_columns(Path(tmp), args.ticks, every)
        for rate in args.rates:
            bench_recorder(Path(tmp), rate, args.seconds)


if __name__ == "__main__":
    main()
