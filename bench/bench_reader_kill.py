"""Does a reader killed with SIGKILL stall a 10 kHz writer? (issue 11: the plant's loop froze
2-3 s after a controller SIGKILL.)

One process publishes a JointState every 100 us (spin-wait, as the stack's loops do) and times
its own loop; a subscriber process is started, killed with SIGKILL 2-3 s later, and started
again, ``--kills`` times. Prints every loop gap above ``--gap-ms``, with the Fast DDS profile in
use. Compare the stack's profile (``config/fastdds.xml``: UDP locators) with one without the
locator list (``--profile none``: shared memory, Fast DDS's default between local processes).

    .venv/bin/python bench/bench_reader_kill.py --kills 40
    .venv/bin/python bench/bench_reader_kill.py --kills 40 --profile none

Loopback only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a domain of its own).
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_core import plant_only_rate  # noqa: E402

#: the stack's profile without its locator list: what Fast DDS does by default
NO_LOCATORS = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="p" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <leaseDuration><sec>2</sec></leaseDuration>
      <leaseAnnouncement><nanosec>500000000</nanosec></leaseAnnouncement>
    </discovery_config></builtin></rtps>
  </participant>
</profiles>
"""


def _qos():  # noqa: ANN202
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


def writer(seconds: float, gap_ms: float) -> None:
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node("kill_bench_writer")
    pub = node.create_publisher(JointState, "angle", _qos())
    diag = node.create_publisher(Float64, "diag", 10)  # a reliable writer too
    msg, f = JointState(name=["j"], position=[0.0]), Float64()
    last = t0 = time.monotonic_ns()
    end, k = t0 + int(seconds * 1e9), 0
    while last < end:
        now = time.monotonic_ns()
        if now - last > gap_ms * 1e6:
            print(f"gap {(now - last) / 1e6:.1f} ms at {time.time():.3f}", flush=True)
        last = now
        msg.position[0] = k * 1e-6
        pub.publish(msg)
        if k % 100 == 0:
            diag.publish(f)
        k += 1
        while time.monotonic_ns() < now + 100_000:
            pass
    print(f"done {k} periods", flush=True)


def reader() -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node("kill_bench_reader")
    node.create_subscription(JointState, "angle", lambda m: None, _qos())
    node.create_subscription(Float64, "diag", lambda m: None, 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    while True:
        ex.spin_once(timeout_sec=0.001)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--kills", type=int, default=40)
    ap.add_argument("--gap-ms", type=float, default=20.0, help="report loop gaps above this")
    ap.add_argument(
        "--profile", default=str(ROOT / "config" / "fastdds.xml"), help="a Fast DDS XML, or none"
    )
    ap.add_argument("--role", choices=("writer", "reader"), help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=0.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "writer":
        writer(args.seconds, args.gap_ms)
        return 0
    if args.role == "reader":
        reader()
        return 0
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    with tempfile.TemporaryDirectory() as tmp:
        profile = args.profile
        if profile == "none":
            profile = str(Path(tmp) / "no_locators.xml")
            Path(profile).write_text(NO_LOCATORS)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = profile
        me = [sys.executable, __file__, "--gap-ms", str(args.gap_ms)]
        seconds = 3.0 + args.kills * 4.2 + 5.0
        w = subprocess.Popen(
            [*me, "--role", "writer", "--seconds", str(seconds)],
            env=env, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(3.0)
        for i in range(args.kills):
            r = subprocess.Popen([*me, "--role", "reader"], env=env)
            time.sleep(2.0 + random.random())
            r.send_signal(signal.SIGKILL)
            r.wait()
            print(f"kill {i + 1}/{args.kills} at {time.time():.3f}", flush=True)
            time.sleep(1.2)
        out, _ = w.communicate()
    gaps = [line for line in out.splitlines() if line.startswith("gap")]
    print(out, end="")
    print(
        f"profile: {args.profile}; {args.kills} kills; {len(gaps)} writer loop gaps above "
        f"{args.gap_ms:g} ms; baseline, plant only: {plant_only_rate():,.0f} ticks/s"
    )
    fastdds = Path(sys.prefix) / "bin" / "fastdds"  # the killed readers' segments
    if fastdds.exists():
        subprocess.run([str(fastdds), "shm", "clean"], capture_output=True, check=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
