"""A live controller node (lockstep, real DDS on loopback) against forged angle samples
(issue 25, finding 1): the test plays the actuator side with the run's key. Samples that copy
the session token but carry no valid code, a wrong key's code, a replay of a signed sample,
or a validly signed stamp an hour ahead are never answered, never reach the law, and are
counted; a stream of unsigned ones raises an ERROR diagnostic. The command side (forged,
token-copying and replayed command streams against a driver) is the conformance suite's
``test_commands_must_answer_the_drivers_own_samples``."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ehs_control.core.params import defaults  # noqa: E402
from ehs_control.core.reference import spec_to_text  # noqa: E402
from ehs_control.ros import wire  # noqa: E402
from ehs_control.ros.auth import StreamReceiver, create_key, load_key  # noqa: E402
from ehs_control.ros.contract import JOINT_NAME, PUMP_NAME  # noqa: E402
from ehs_control.ros.record import load_record  # noqa: E402

H_NS = 100_000
TOKEN = "ehs-feedc0ffee00"
WAIT_S = 30.0


class FakeDriver:
    """The actuator side in lockstep: signed samples out, the controller's answers in."""

    def __init__(self, key: bytes) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from ehs_control.ros.contract import latched_qos, stream_qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("fake_driver", context=self.context)
        self.pub_angle = self.node.create_publisher(JointState, "ehs/angle", stream_qos(True))
        self.pub_spec = self.node.create_publisher(String, "ehs/reference/spec", latched_qos())
        section = dict(defaults()["trajectory"])
        self.pub_spec.publish(String(data=spec_to_text(section, 0, source="test-trajectory")))
        self.signer = wire.SignedValueCodec(JOINT_NAME, "position", key, TOKEN, time.time_ns())
        self.commands = StreamReceiver(PUMP_NAME, "effort", key)
        self.answers: dict[int, float] = {}
        self.status: list[Any] = []
        self.lock = threading.Lock()
        self.node.create_subscription(
            JointState, "ehs/pump_voltage", self._on_command, stream_qos(), raw=True
        )
        self.node.create_subscription(
            DiagnosticArray, "/diagnostics", lambda m: self.status.extend(m.status), 10
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.running:
            self.executor.spin_once(timeout_sec=0.01)

    def _on_command(self, data: bytes) -> None:
        taken = self.commands.take(data)  # the controller's commands are signed too
        if taken is not None and taken[2] == TOKEN:
            with self.lock:
                self.answers[taken[0]] = taken[1]

    def answered(self, stamp: int) -> bool:
        with self.lock:
            return stamp in self.answers

    def tick(self, k: int, y: float = 0.0) -> bytes:
        """Sample k (signed), re-sent until answered; returns the bytes of the last one."""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            data = self.signer.encode(k * H_NS, y)
            self.pub_angle.publish(data)
            until = time.monotonic() + 0.2
            while time.monotonic() < until:
                if self.answered(k * H_NS):
                    return data
                time.sleep(0.001)
        raise AssertionError(f"tick {k} was never answered")

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=2)
        self.node.destroy_node()
        self.context.try_shutdown()


def _values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _wait_status(fake: FakeDriver, pred: Any) -> Any:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        for st in list(fake.status):
            if st.name == "ehs: controller" and pred(st):
                return st
        time.sleep(0.05)
    return None


def test_forged_and_replayed_angles_never_reach_the_law(ros_env, reap, tmp_path) -> None:  # noqa: ANN001
    import subprocess

    key_path = create_key(tmp_path / "stack.key")
    key = load_key(key_path)
    record = tmp_path / "controller.npz"
    exe = Path(sys.prefix) / "lib" / "ehs_control" / "ofnbsmc"
    args = ("law:=pid", f"auth.key_file:={key_path}", f"ros.record:={record}",
            "safety.reference_timeout:=1000.0")  # fmt: skip
    log = (tmp_path / "controller.log").open("w")
    proc = subprocess.Popen(
        [str(exe), "--ros-args", *[a for p in args for a in ("-p", p)]],
        env=ros_env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    reap(proc)
    fake = FakeDriver(key)
    try:
        captured = [fake.tick(k) for k in range(20)]
        k = 20
        plain = wire.JointValueCodec(JOINT_NAME, "position", TOKEN)
        wrong = wire.SignedValueCodec(JOINT_NAME, "position", bytes(32), TOKEN, 2**62)
        forged = [
            plain.encode(k * H_NS, 1.1),  # the token copied, no code (the report's attack)
            wrong.encode(k * H_NS, 1.1),  # the token copied, another key
            captured[-1],  # a signed sample replayed (its sequence number is used up)
            fake.signer.encode(k * H_NS + 3600 * 10**9, 1.1),  # signed, an hour ahead
        ]
        for data in forged:
            fake.pub_angle.publish(data)
        time.sleep(1.0)
        assert not fake.answered(k * H_NS), "a forged sample was answered"
        for j in range(k, k + 20):  # the real stream is followed on
            fake.tick(j)
        st = _wait_status(fake, lambda s: int(_values(s).get("future_samples", 0)) >= 1)
        assert st is not None, "no diagnostics with the forged samples counted"
        v = _values(st)
        assert int(v["unauthenticated_samples"]) == 2, v
        assert int(v["replayed_samples"]) >= 1, v
        assert v["fault"] in ("", "n/a"), v
        for _ in range(50):  # a stream of them
            fake.pub_angle.publish(plain.encode(k * H_NS, 1.1))
            time.sleep(0.002)
        alarm = _wait_status(fake, lambda s: s.level == b"\x02" and "unauthenticated" in s.message)
        assert alarm is not None, "no ERROR diagnostic for a stream of unauthenticated samples"
    finally:
        fake.close()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    rec, _ = load_record(record)
    y = np.asarray(rec["y_meas"])
    assert y.size >= 40 and np.all(y == 0.0), "the law saw a forged angle"
    assert "Traceback" not in (tmp_path / "controller.log").read_text()
