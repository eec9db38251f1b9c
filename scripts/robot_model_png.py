"""Draw the actuator's URDF (``ehs_control.ros.robot``) at three angles: docs/img/robot-model.png.

python scripts/robot_model_png.py [OUT.png]

The arm is posed from the URDF's own joints (origin, axis) as ``ehs view``'s /tf poses it, seen
from in front (the joint axis +x, REP 103's forward, points at the viewer): y (the robot's
left) runs to the right of the picture, z is up.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ehs_control.core.params import defaults  # noqa: E402
from ehs_control.ros.contract import JOINT_NAME  # noqa: E402
from ehs_control.ros.robot import RobotModel, rotation, urdf_joints  # noqa: E402


def _tip(joint, angle: float, length: float) -> np.ndarray:
    """The rod's tip (0, 0, -L in the child frame) in base_link: p = o + R(q) (0, 0, -L)."""
    x, y, z, w = rotation(joint.axis, angle)
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip
    return np.asarray(joint.xyz) + r @ np.array([0.0, 0.0, -length])


def draw(out: Path) -> None:
    cfg = defaults()["controller"]
    model = RobotModel.from_controller(cfg)
    joint = {j.name: j for j in urdf_joints(model.urdf())}[JOINT_NAME]
    pivot = np.asarray(joint.xyz)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.8), sharey=True)
    for ax, angle in zip(axes, (-0.8, 0.0, 0.8), strict=True):
        ax.add_patch(plt.Rectangle((-0.075, 0), 0.15, pivot[2], color="0.85", zorder=0))
        for lim in (-model.limit, model.limit):
            end = _tip(joint, lim, model.length)
            ax.plot([pivot[1], end[1]], [pivot[2], end[2]], "k:", lw=1)
        ghost = _tip(joint, 0.5 * angle + 0.2, model.length)
        ax.plot([pivot[1], ghost[1]], [pivot[2], ghost[2]], color="tab:blue", lw=6, alpha=0.3,
                solid_capstyle="round", label="reference ghost")  # fmt: skip
        tip = _tip(joint, angle, model.length)
        ax.plot([pivot[1], tip[1]], [pivot[2], tip[2]], color="tab:orange", lw=6,
                solid_capstyle="round", label="ehs_link")  # fmt: skip
        ax.plot(pivot[1], pivot[2], "ko", ms=8)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_title(f"ehs_joint = {angle:+.1f} rad ({math.degrees(angle):+.0f} deg)")
        ax.set_xlabel("y [m] (base_link, left)")
        ax.set_aspect("equal")
        ax.set_xlim(-0.7, 0.7)
        ax.set_ylim(-0.05, 0.75)
    axes[0].set_ylabel("z [m] (base_link, up)")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(
        f"URDF of the actuator: L = {model.length} m, M = {model.mass} kg, limits "
        f"+-{model.limit} rad (dotted; safety.angle_limit)"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)


if __name__ == "__main__":
    draw(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/img/robot-model.png"))
