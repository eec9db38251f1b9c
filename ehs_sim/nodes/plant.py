"""The simulated EHPS node (``ros2 run ehs_sim plant``).

Publishes the noisy measured angle (``/ehs/angle``) and, as a simulation-only extra, the true
state and disturbances (``/ehs/sim/truth``); subscribes to the pump voltage
(``/ehs/pump_voltage``). The plant is :class:`ehs_sim.core.plant.Plant` and the noise
:class:`ehs_sim.core.noise.NoiseSource`, the objects the offline engine's loop mirrors.

Clock modes (``ros.clock_mode``):

- ``sim`` (lockstep, the default): the plant owns time. At tick k it publishes ``/clock``
  (every ``ros.clock_every`` ticks), the truth and the angle stamped t_k = k h, then waits for
  the command stamped t_k, and only then advances one period. If no answer comes within
  ``ros.resend_timeout`` it sends the same sample again (discovery races, a late controller);
  the controller answers repeats without stepping twice. The run ends after ``run.duration``.
- ``wall``: a deadline loop at the plant period on the system clock; each period applies the
  newest command (zero-order hold), advances and publishes. A late period is caught up by
  stepping the missed periods, so simulated time stays equal to wall time.

On exit (end of run, SIGINT, SIGTERM) the full-rate record goes to ``ros.record`` (.npz).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.params import sections_to_text
from ehs_control.ros import wire
from ehs_control.ros.contract import (
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_CLOCK,
    TOPIC_COMMAND,
    TOPIC_DIAGNOSTICS,
    TOPIC_SIM_CONFIG,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
    latched_qos,
    period_ns,
    stream_qos,
)
from ehs_control.ros.diagnostics import TimingStats, diagnostic_array
from ehs_control.ros.loop import SubscriberGate, WaitLoop, run_node, wait_for_subscribers
from ehs_control.ros.node_params import declare_sections, usage_text
from ehs_control.ros.record import FlightRecord
from ehs_sim.core.noise import NoiseSource
from ehs_sim.core.plant import Plant

__all__ = ["PlantNode", "main"]

NODE_NAME = "plant"
RECORD_FIELDS = ("tick", "stamp_ns", "phi", "w", "p1", "p2", "y_meas", "u", "ct", "tau_load")


class PlantNode:
    """State and loops of the plant process (built by :func:`main`)."""

    def __init__(self, node: Any, args: Sequence[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        self.node = node
        self.log = node.get_logger()
        sections = declare_sections(node, NODE_NAME, extra=("run",), args=args)
        self.cfg, self.run_cfg = sections[NODE_NAME], sections["run"]
        self.mode = self.cfg["ros.clock_mode"]
        self.plant = Plant(self.cfg)
        Plant(self.cfg).step(0.0)  # load the compiled integrator before the first period
        self.period_ns = period_ns(self.plant.period)
        duration = float(self.run_cfg["duration"])
        self.n_ticks = int(round(duration / self.plant.period)) + 1
        c = self.cfg
        self.noise = NoiseSource(
            c["noise.enabled"],
            c["noise.power"],
            c["noise.sample_time"],
            c["noise.seed"],
            self.plant.period,
            self.n_ticks,
        )
        self.publish_truth = bool(c["ros.publish_truth"])
        self.clock_every = int(c["ros.clock_every"])
        self.resend_timeout = float(c["ros.resend_timeout"])
        qos = stream_qos()
        self.pub_angle = node.create_publisher(JointState, TOPIC_ANGLE, qos)
        self.pub_truth = node.create_publisher(Float64MultiArray, TOPIC_TRUTH, qos)
        self.pub_clock = node.create_publisher(Clock, TOPIC_CLOCK, 10)
        self.pub_diag = node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
        # the simulation's settings, latched, so that a log of the run describes it fully
        self.pub_config = node.create_publisher(String, TOPIC_SIM_CONFIG, latched_qos())
        text = sections_to_text({NODE_NAME: self.cfg, "run": self.run_cfg})
        self.pub_config.publish(String(data=text))
        self.loop = WaitLoop(node)
        self.loop.install_signal_handlers()
        self.sub_cmd = node.create_subscription(JointState, TOPIC_COMMAND, _noop, qos, raw=True)
        self.loop.add(self.sub_cmd, self.on_command)
        self.truth_encoder = wire.Float64ArrayEncoder(TRUTH_FIELDS)
        self.angle_codec = wire.JointValueCodec(JOINT_NAME, "position")
        self.command_codec = wire.JointValueCodec(PUMP_NAME, "effort")
        self.truth_listened = SubscriberGate(self.pub_truth)
        self.clock_listened = SubscriberGate(self.pub_clock)
        self.record = FlightRecord(RECORD_FIELDS)
        self.counters = {
            "ticks": 0,
            "resends": 0,
            "stale_commands": 0,
            "future_commands": 0,
            "undecodable": 0,
            "catch_up_steps": 0,
        }
        self.u_latest = 0.0
        self.u_stamp = -1
        self.waiting_for = -1
        self.answered = False
        self.stopped_early: str | None = None
        self.jitter = TimingStats()
        self.started_wall = time.monotonic()
        self.first_tick_wall: float | None = None  # when tick 0 was answered (lockstep)
        record = c["ros.record"]
        self.progress_path = Path(record).with_suffix(".progress") if record else None
        self.log.info(
            f"{self.n_ticks} ticks of {self.plant.period * 1e3:g} ms, clock mode {self.mode}"
        )

    def on_command(self, data: bytes) -> None:
        try:
            stamp, u = self.command_codec.decode(data)
        except wire.WireError:
            self.counters["undecodable"] += 1
            return
        if self.mode == "wall":
            self.u_latest, self.u_stamp = u, stamp
            return
        if stamp == self.waiting_for:
            self.u_latest, self.answered = u, True
        elif stamp < self.waiting_for:
            self.counters["stale_commands"] += 1  # an answer to a re-sent sample
        else:
            self.counters["future_commands"] += 1

    def publish_sample(self, k: int, stamp: int) -> float:
        """Publish /clock (every clock_every ticks), truth and the measured angle of tick k."""
        phi, w, p1, p2 = self.plant.x.tolist()
        y = phi + self.noise.at_tick(k)
        if self.mode == "sim" and k % self.clock_every == 0 and self.clock_listened:
            self.pub_clock.publish(wire.encode_clock(stamp))
        if self.publish_truth and self.truth_listened:
            ct, tau = self.plant.scenario.at_tick(k)
            self.pub_truth.publish(
                self.truth_encoder.encode((stamp / 1e9, phi, w, p1, p2, ct, tau))
            )
        self.pub_angle.publish(self.angle_codec.encode(stamp, y))
        return y

    def advance(self, k: int, stamp: int, y: float, u: float) -> bool:
        """Record tick k and hold ``u`` over it; False once the plant has left its range."""
        phi, w, p1, p2 = self.plant.x.tolist()
        ct, tau = self.plant.scenario.at_tick(k)
        row = self.record.next_row()
        row[:] = (k, stamp, phi, w, p1, p2, y, u, ct, tau)
        self.counters["ticks"] += 1
        try:
            self.plant.step(u)
        except FloatingPointError as err:
            self.stopped_early = f"{err}: the loop is unstable"
            self.log.error(self.stopped_early)
            return False
        return True

    def run(self) -> None:
        if self.mode == "sim":
            self.run_lockstep()
        else:
            self.run_wall()

    def run_lockstep(self) -> None:
        h = self.period_ns
        recorders = int(self.cfg["ros.wait_for_recorders"])
        if recorders:  # a recorder that joins late would miss the first ticks
            needs = [(self.pub_angle, 1 + recorders), (self.pub_clock, recorders)]
            if self.publish_truth:
                needs.append((self.pub_truth, recorders))
            if not wait_for_subscribers(self.loop, needs, f"{recorders} recorder(s)"):
                return
            self.truth_listened.refresh()
            self.clock_listened.refresh()
        next_note = time.monotonic() + 1.0
        for k in range(self.n_ticks):
            stamp = k * h
            self.waiting_for, self.answered = stamp, False
            y = self.publish_sample(k, stamp)
            sent = time.monotonic()
            while not self.answered:
                if self.loop.stop_requested:
                    return
                left = self.resend_timeout - (time.monotonic() - sent)
                if left <= 0:
                    self.counters["resends"] += 1
                    self.publish_sample(k, stamp)
                    sent = time.monotonic()
                    continue
                self.loop.spin_once(left)
            if self.first_tick_wall is None:
                self.first_tick_wall = time.monotonic()
            if not self.advance(k, stamp, y, self.u_latest):
                return
            if time.monotonic() >= next_note:
                next_note += 1.0
                self.note_progress(k + 1, stamp)

    def run_wall(self) -> None:
        h = self.period_ns
        epoch = self.cfg["ros.start_ns"] or (time.time_ns() // h + 1) * h
        if epoch < time.time_ns():
            self.log.warning("ros.start_ns has passed: catching up from tick 0 with u = 0 V")
        k = 0
        last = None
        next_note = time.monotonic() + 1.0
        while k < self.n_ticks and not self.loop.stop_requested:
            deadline = epoch + k * h
            now = self.loop.sleep_until(deadline)
            if self.loop.stop_requested:
                break
            if last is not None:
                self.jitter.add(now - last)
            else:
                self.first_tick_wall = time.monotonic()
            last = now
            self.loop.drain()
            behind = min((now - deadline) // h, self.n_ticks - 1 - k)
            for _ in range(behind):  # catch up: simulated time follows the wall clock
                self.counters["catch_up_steps"] += 1
                y = float(self.plant.x[0]) + self.noise.at_tick(k)
                if not self.advance(k, epoch + k * h, y, self.u_latest):
                    return
                k += 1
            stamp = epoch + k * h
            y = self.publish_sample(k, stamp)
            if not self.advance(k, stamp, y, self.u_latest):
                return
            k += 1
            if time.monotonic() >= next_note:
                next_note += 1.0
                self.note_progress(k, stamp)

    def note_progress(self, done: int, stamp: int) -> None:
        """1 Hz: diagnostics, and the progress file ``ehs up`` follows."""
        values: dict[str, Any] = dict(self.counters)
        values["rate_hz"] = done / max(time.monotonic() - self.started_wall, 1e-9)
        values.update({f"period_{k}_us": v for k, v in self.jitter.summary_us().items()})
        self.pub_diag.publish(diagnostic_array(stamp, "ehs: plant", "sim", 0, "running", values))
        if self.progress_path is not None:
            self.progress_path.write_text(json.dumps({"done": done, "total": self.n_ticks}))

    def close(self) -> None:
        path = self.cfg["ros.record"]
        if path:
            meta = {
                "node": NODE_NAME,
                "mode": self.mode,
                "period": self.plant.period,
                "n_ticks": self.n_ticks,
                "stopped_early": self.stopped_early,
                "wall_time_s": time.monotonic() - self.started_wall,
                # ticks after the first over the wall time they took (start-up excluded)
                "loop_wall_s": time.monotonic() - (self.first_tick_wall or self.started_wall),
                "counters": self.counters,
                "complete": self.counters["ticks"] == self.n_ticks
                or self.stopped_early is not None,
            }
            self.record.save(path, meta)
        self.log.info(f"stopped after {self.counters['ticks']} ticks: {self.counters}")


def _noop(_: Any) -> None:
    """Placeholder callback: the wait loop dispatches messages itself."""


USAGE = usage_text(
    "ros2 run ehs_sim plant [--ros-args --params-file FILE -p name:=value ...]\n\n"
    f"The simulated EHPS: publishes {TOPIC_ANGLE} (and {TOPIC_TRUTH}, {TOPIC_CLOCK}), applies\n"
    f"{TOPIC_COMMAND}. Runs run.duration seconds of simulated time, then exits.",
    NODE_NAME,
    extra=("run",),
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ehs_sim plant``."""
    args = list(sys.argv if argv is None else argv)
    return run_node(NODE_NAME, lambda node: PlantNode(node, args), USAGE, args)


if __name__ == "__main__":
    sys.exit(main())
