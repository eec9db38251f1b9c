"""The simulated EHPS node (``ros2 run ehs_sim plant``).

Publishes the noisy measured angle (``/ehs/angle``) and, as a simulation-only extra, the true
state and disturbances (``/ehs/sim/truth``); subscribes to the pump voltage
(``/ehs/pump_voltage``). It is the topic shell
(:class:`ehs_control.driver.node.ActuatorDriverNode`) around the ``sim`` driver plugin
(:class:`ehs_sim.drivers.sim.SimDriver`: plant, noise, fault injection), the driver the
controller can also host in its own process (``driver:=sim``).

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
from ehs_control.driver.node import ActuatorDriverNode
from ehs_control.ros import wire
from ehs_control.ros.contract import (
    LOCKSTEP_DEPTH,
    TOPIC_ANGLE,
    TOPIC_CLOCK,
    TOPIC_COMMAND,
    TOPIC_SIM_CONFIG,
    TOPIC_TRUTH,
    TRUTH_FIELDS,
    latched_qos,
    node_topic,
    qos_for,
)
from ehs_control.ros.loop import SubscriberGate, run_node
from ehs_control.ros.node_params import usage_text
from ehs_sim.drivers.sim import SimDriver

__all__ = ["PlantNode", "main"]

NODE_NAME = "plant"


class PlantNode(ActuatorDriverNode):
    """The ``sim`` driver on the topic contract, with the simulation's own topics."""

    def __init__(self, node: Any, args: Sequence[str]) -> None:
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String

        super().__init__(node, SimDriver, args)
        self.run_cfg = self.sections["run"]
        c = self.cfg
        self.plant = self.driver.plant
        self.publish_truth = bool(c["ros.publish_truth"])
        self.clock_every = int(c["ros.clock_every"])
        self.pub_truth = node.create_publisher(
            Float64MultiArray, node_topic(TOPIC_TRUTH), self.stream_out
        )
        # lockstep: as deep as the per-tick writers (the plant runs up to recorder_window
        # ticks ahead of the recorder; a depth of 10 lost a /clock now and then under load)
        self.pub_clock = node.create_publisher(
            Clock,
            node_topic(TOPIC_CLOCK),
            qos_for("reliable", LOCKSTEP_DEPTH if self.mode == "sim" else 10),
        )
        # the simulation's settings, latched, so that a log of the run describes it fully
        self.pub_config = node.create_publisher(String, node_topic(TOPIC_SIM_CONFIG), latched_qos())
        text = sections_to_text({NODE_NAME: c, "run": self.run_cfg})
        self.pub_config.publish(String(data=text))
        self.truth_encoder = wire.Float64ArrayEncoder(TRUTH_FIELDS)
        self.truth_listened = SubscriberGate(self.pub_truth)
        self.clock_listened = SubscriberGate(self.pub_clock)
        h = self.plant.period
        record = c["ros.record"]
        self.progress_path = Path(record).with_suffix(".progress") if record else None
        self.log.info(
            f"{self.n_ticks} ticks of {h * 1e3:g} ms, clock mode {self.mode}, {self.safety.state}"
        )

    # -- the simulation's topics ----------------------------------------------------------
    def publish_extras(self, k: int, stamp_ns: int) -> None:
        """/clock (lockstep, every clock_every ticks) and the truth, while listened to."""
        if self.mode == "sim" and k % self.clock_every == 0 and self.clock_listened:
            self.pub_clock.publish(wire.encode_clock(stamp_ns))
        every = self.state_every
        if self.publish_truth and every and k % every == 0 and self.truth_listened:
            phi, w, p1, p2 = self.plant.x.tolist()
            ct, tau = self.plant.scenario.at_tick(k)
            values = (stamp_ns / 1e9, phi, w, p1, p2, ct, tau)
            self.pub_truth.publish(self.truth_encoder.encode(values))

    def extra_needs(self, recorders: int) -> list[tuple[Any, int]]:
        needs = [(self.pub_clock, recorders)]
        if self.publish_truth:
            needs.append((self.pub_truth, recorders))
        self.truth_listened.refresh()
        self.clock_listened.refresh()
        return needs

    # -- reporting ------------------------------------------------------------------------
    def note_progress(self, done: int, stamp: int) -> None:
        """1 Hz: diagnostics, and the progress file ``ehs up`` follows."""
        super().note_progress(done, stamp)
        if self.progress_path is not None:
            self.progress_path.write_text(json.dumps({"done": done, "total": self.n_ticks}))

    def close(self) -> None:
        self.shutdown()
        stopped = self.driver.stopped_early or None
        path = self.cfg["ros.record"]
        if path:
            meta = {
                "node": NODE_NAME,
                "mode": self.mode,
                "period": self.plant.period,
                "n_ticks": self.n_ticks,
                "stopped_early": stopped,
                "wall_time_s": time.monotonic() - self.started_wall,
                # ticks after the first over the wall time they took (start-up excluded)
                "loop_wall_s": time.monotonic() - (self.first_tick_wall or self.started_wall),
                "counters": self.status(),
                "complete": self.counters["ticks"] == self.n_ticks or stopped is not None,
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
