"""The reference node (``ros2 run ehs_control trajectory``).

Publishes the reference once, latched (transient local), as its definition: the ``trajectory``
parameter section and the run-clock time of its t = 0 (``/ehs/reference/spec``, YAML in a
``std_msgs/String``). The controller samples it analytically at every tick, the way
joint_trajectory_controller samples the whole trajectory it was given; nothing at 10 kHz waits
for this node. For display and for tools, the node also publishes the reference sampled at
``ros.preview_rate`` as a ``trajectory_msgs/JointTrajectory`` (positions, velocities,
accelerations) on ``/ehs/reference/preview``.

In ``sim`` mode the reference starts at simulated time 0; in ``wall`` mode ``ros.start_delay``
seconds after it is published.
"""

from __future__ import annotations

import secrets
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ehs_control.core.reference import spec_from_text, spec_to_text
from ehs_control.ros.contract import (
    TOPIC_REFERENCE_PREVIEW,
    TOPIC_REFERENCE_SPEC,
    latched_qos,
    node_topic,
)
from ehs_control.ros.loop import WaitLoop, run_node
from ehs_control.ros.messages import reference_preview
from ehs_control.ros.node_params import declare_sections, usage_text

__all__ = ["TrajectoryNode", "main"]

NODE_NAME = "trajectory"


class TrajectoryNode:
    """Publishes the spec and the preview, then serves parameters until stopped."""

    def __init__(self, node: Any, args: Sequence[str]) -> None:
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        self.node = node
        self.log = node.get_logger()
        self.cfg = declare_sections(node, NODE_NAME, args=args)[NODE_NAME]
        mode = self.cfg["ros.clock_mode"]
        if mode == "sim":
            start_ns = 0
        else:
            start_ns = self.cfg["ros.start_ns"] or time.time_ns() + round(
                self.cfg["ros.start_delay"] * 1e9
            )
        section = dict(self.cfg)
        if section["kind"] == "waypoints" and section["file"]:  # the controller reads it too
            section["file"] = str(Path(section["file"]).resolve())
        text = spec_to_text(section, start_ns, source=f"trajectory-{secrets.token_hex(6)}")
        self.spec = spec_from_text(text)  # validates (and builds) exactly what is sent
        qos = latched_qos()
        self.pub_spec = node.create_publisher(String, node_topic(TOPIC_REFERENCE_SPEC), qos)
        self.pub_preview = node.create_publisher(
            JointTrajectory, node_topic(TOPIC_REFERENCE_PREVIEW), qos
        )
        self.spec_msg = String(data=text)
        self.pub_spec.publish(self.spec_msg)
        self.pub_preview.publish(
            reference_preview(self.spec.trajectory, start_ns, self.cfg["ros.preview_rate"])
        )
        self.loop = WaitLoop(node)
        self.loop.install_signal_handlers()
        self.log.info(f"reference {self.spec.trajectory.describe()} starts at {start_ns} ns")

    def run(self) -> None:
        """Serve parameters; re-publish the spec every ``ros.heartbeat_period`` (the same
        text: the controller only notes that the reference is alive)."""
        period = float(self.cfg["ros.heartbeat_period"])
        next_beat = time.monotonic() + period
        while not self.loop.stop_requested:
            self.loop.spin_once(min(0.05, max(next_beat - time.monotonic(), 0.0)))
            if time.monotonic() >= next_beat:
                next_beat += period
                self.pub_spec.publish(self.spec_msg)

    def close(self) -> None:
        pass


USAGE = usage_text(
    "ros2 run ehs_control trajectory [--ros-args --params-file FILE -p name:=value ...]\n\n"
    f"Publishes the reference definition on {TOPIC_REFERENCE_SPEC} (latched) and a preview on\n"
    f"{TOPIC_REFERENCE_PREVIEW}; the controller samples the definition at every tick.",
    NODE_NAME,
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run ehs_control trajectory``."""
    args = list(sys.argv if argv is None else argv)
    return run_node(NODE_NAME, lambda node: TrajectoryNode(node, args), USAGE, args)


if __name__ == "__main__":
    sys.exit(main())
