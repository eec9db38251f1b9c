"""What ``ehs identify`` writes: identification.json, identified.yaml (``controller.nominal.*``,
a ROS 2 parameter file), fit.png (held-out comparison) and residuals.png."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ehs_control.core.params import SCHEMA, Config  # noqa: E402
from ehs_control.core.safety import motion_figures  # noqa: E402
from ehs_sim.identify.run import Identification, report  # noqa: E402
from ehs_sim.output.writers import write_json, write_text  # noqa: E402

__all__ = ["FILES", "motion_sections", "param_file", "write_identification"]

FILES = ("identification.json", "identified.yaml", "fit.png", "residuals.png")


def motion_sections(estimate: dict[str, float]) -> dict[str, dict[str, float]]:
    """``safety.motion.speed_per_volt``, ``hold_speed`` and ``leak_ratio`` of the identified
    plant (:func:`ehs_control.core.safety.motion_figures`) for every driver section that has
    the motion check: a pump leakier than the nominal one would trip the nominal figures."""
    figures = {f"safety.motion.{k}": v for k, v in motion_figures(estimate).items()}
    return {name: dict(figures) for name, keys in SCHEMA.items()
            if all(k in keys for k in figures)}  # fmt: skip


def param_file(ident: Identification) -> str:
    """The identified nominal model as a ROS 2 parameter file: every ``controller.nominal.*``
    key, and each driver section's ``safety.motion.*`` figures of that model."""
    values = {f"nominal.{k}": v for k, v in ident.estimate.items()}
    head = ("# ehs identify: the controller's nominal model identified from "
            f"{', '.join(r.path for r in ident.records)}, and the actuator side's motion "
            "check from it\n"
            "# use: ehs simulate --params FILE | ros2 run ehs_control controller --ros-args "
            "--params-file FILE\n")  # fmt: skip
    return head + Config({"controller": values, **motion_sections(ident.estimate)}).to_ros_yaml()


def write_identification(ident: Identification, out: Path) -> dict[str, Any]:
    """Every output into ``out``; returns the report."""
    rep = report(ident)
    write_text(out / "identified.yaml", param_file(ident))
    _plot_fit(ident, out / "fit.png")
    _plot_residuals(ident, out / "residuals.png")
    write_json(out / "identification.json", rep)
    return rep


def _plot_fit(ident: Identification, path: Path) -> None:
    """Measured and simulated angle on each held-out span, with the NRMSE fit."""
    spans = ident.holdout or ident.train[:1]
    fig, axes = plt.subplots(len(spans), 1, figsize=(9, 3 * len(spans)), squeeze=False)
    h, y = ident.series.h, ident.series.y
    for ax, (lo, hi), fit in zip(axes[:, 0], spans, ident.nrmse or [float("nan")], strict=False):
        t = np.arange(lo, hi) * h
        ax.plot(t, np.degrees(y[lo:hi]), lw=1.0, label="measured")
        ax.plot(t, np.degrees(ident.simulated_holdout[lo:hi]), "--", lw=1.0, label="model")
        ax.set_title(f"held-out comparison: fit {fit:.2f} % (NRMSE)")
        ax.set_xlabel("t [s] (logs end to end)")
        ax.set_ylabel("angle [deg]")
        ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_residuals(ident: Identification, path: Path) -> None:
    """Training residuals (multiple shooting) over time and their histogram."""
    s = ident.series
    ok = np.isfinite(s.y) & (ident.train_angles != 0.0)
    t = np.flatnonzero(ok) * s.h
    r = (ident.train_angles - s.y)[ok]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.2), gridspec_kw={"width_ratios": [3, 1]})
    a.plot(t, r * 1e6, lw=0.5)
    a.set_xlabel("t [s]")
    a.set_ylabel("residual [urad]")
    a.set_title(f"output error on the training data (RMS {ident.result.rms * 1e6:.3g} urad)")
    b.hist(r * 1e6, bins=60)
    b.set_xlabel("residual [urad]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
