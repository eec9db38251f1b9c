"""A node that goes away first lets its reliable readers take everything it sent
(:func:`ehs_control.ros.loop.flush_publishers`, called by every node's process runner).

Found under a CPU hog: the plant of a lockstep run ends up to ``recorder_window`` ticks ahead
of the recorder, and exited while the last samples still waited for a repair that its
destroyed writer could no longer send; the log lacked the run's last ticks. Here the reader is
frozen (SIGSTOP) while the writer sends more than a shared-memory port holds and then exits."""

from __future__ import annotations

import select
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

N = 3000  # messages sent while the reader is frozen (Fast DDS's shm port holds 512)

_QOS = """
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                 reliability=ReliabilityPolicy.RELIABLE)
"""

READER = (
    _QOS
    + """
import time, rclpy
from std_msgs.msg import Int64
rclpy.init()
node = rclpy.create_node("flush_reader")
got = []
node.create_subscription(Int64, "/flush_test", lambda m: got.append(m.data), QOS)
print("ready", flush=True)
seen, since = 0, None
while since is None or time.monotonic() - since < 3.0:  # until 3 s without a message
    rclpy.spin_once(node, timeout_sec=0.05)
    if len(got) != seen:
        if since is None:
            print("first", flush=True)
        seen, since = len(got), time.monotonic()
print(len(got), len(set(got)), flush=True)
"""
)

WRITER = (
    _QOS
    + """
import sys, rclpy
from std_msgs.msg import Int64
from ehs_control.ros.loop import flush_publishers
rclpy.init()
node = rclpy.create_node("flush_writer")
pub = node.create_publisher(Int64, "/flush_test", QOS)
while pub.get_subscription_count() < 1:
    rclpy.spin_once(node, timeout_sec=0.05)
# message 0 on every line until "go" (the test sends "go" once the reader has it)
while sys.stdin.readline().strip() != "go":
    pub.publish(Int64(data=0))
for i in range(1, int(sys.argv[1]) + 1):
    pub.publish(Int64(data=i))
print("sent", flush=True)
print("flushed", flush_publishers(node, timeout_s=30.0), flush=True)
node.destroy_node()
rclpy.shutdown()
"""
)


def _line(proc: subprocess.Popen, timeout: float = 60.0) -> str:
    """The next line ``proc`` prints, waiting at most ``timeout`` s for it."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if select.select([proc.stdout], [], [], 0.1)[0]:
            line = proc.stdout.readline()
            if line:
                return line.strip()
        if proc.poll() is not None:
            raise AssertionError(f"exited with {proc.returncode}: {proc.stderr.read()}")
    raise AssertionError(f"no line within {timeout:g} s")


def test_a_writer_that_goes_away_waits_for_its_frozen_reader(ros_env, reap) -> None:
    kw = dict(stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    reader = subprocess.Popen([sys.executable, "-c", READER], **kw)
    reap(reader)
    assert _line(reader) == "ready"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(N)], **kw)
    reap(writer)
    while not select.select([reader.stdout], [], [], 0.05)[0]:  # until the reader has 0
        writer.stdin.write("again\n")
        writer.stdin.flush()
    assert _line(reader) == "first"
    reader.send_signal(signal.SIGSTOP)
    writer.stdin.write("go\n")
    writer.stdin.flush()
    assert _line(writer) == "sent"
    time.sleep(1.0)  # the writer is now waiting for the frozen reader
    assert writer.poll() is None
    reader.send_signal(signal.SIGCONT)
    assert _line(writer) == "flushed True"
    assert writer.wait(timeout=30) == 0
    total, distinct = map(int, _line(reader).split())
    assert distinct == N + 1 and total >= distinct  # 0 (maybe several times) and 1..N
