"""A lockstep run of the in-process executive on any driver, written as ``run.mcap``, without
ROS: the per-tick angle, command and driver state, the reference spec and the controller's
settings, as the executive's streamer writes them (:mod:`ehs_control.executive.streamer`).

For a log recorded through a real driver's code path (``canopen402`` and the simulated CiA
402 drive on the virtual bus) where a test or a bench cannot afford the ROS stack; the
simulator's truth is not written (a drive gives none)."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ehs_control.core.laws import Controller
from ehs_control.core.params import Config, sections_to_text
from ehs_control.core.reference import TickSampler, spec_to_text
from ehs_control.core.trajectories import trajectory_from_config
from ehs_control.driver.interface import ActuatorDriver
from ehs_control.executive.loop import ROW_FIELDS, Executive
from ehs_control.executive.ring import TickRing
from ehs_control.ros import wire
from ehs_control.ros.bag import BagWriter
from ehs_control.ros.contract import (
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_DIAGNOSTICS,
    TOPIC_REFERENCE_SPEC,
)
from ehs_control.ros.tick_log import TickMessages, add_log_topics

__all__ = ["run_lockstep_log"]


def run_lockstep_log(
    cfg: Config, driver: ActuatorDriver, section: str, path: str | Path, n_ticks: int
) -> tuple[Executive, np.ndarray]:
    """Open ``driver`` (its settings the ``section`` of ``cfg``), run ``n_ticks`` in lockstep
    under ``controller.*`` and the reference from tick 0, close it, and write the log to
    ``path``; returns the executive (``stopped_early``, counters) and its rows (ROW_FIELDS)."""
    driver.lockstep = True
    driver.open()
    traj = trajectory_from_config(cfg["trajectory"])
    h = float(cfg["controller"]["period"])
    ex = Executive(driver, cfg["controller"], cfg[section], TickSampler(traj, h, 0.0),
                   Controller(cfg["controller"], traj.peak_speed()),
                   TickRing(ROW_FIELDS, 1 << 18))  # fmt: skip
    chunks = []
    try:
        thread = threading.Thread(target=ex.run, args=(n_ticks,))
        thread.start()
        while thread.is_alive():
            thread.join(0.2)
            chunks.append(ex.ring.take())
        chunks.append(ex.ring.take())
    finally:
        driver.close()
    stamps = np.concatenate([c[0] for c in chunks])
    rows = np.concatenate([c[1] for c in chunks])
    _write(path, cfg, stamps, rows, type(driver).__name__)
    return ex, rows


def _write(path: str | Path, cfg: Config, stamps: np.ndarray, rows: np.ndarray, name: str) -> None:
    i = {field: j for j, field in enumerate(ROW_FIELDS)}
    w = BagWriter(path)
    try:
        w.add_metadata("ehs_run", {"source": f"in-process executive ({name})", "clock": "sim"})
        add_log_topics(w, skip=(TOPIC_DIAGNOSTICS,))
        w.write(TOPIC_REFERENCE_SPEC, 0, wire.encode_string(spec_to_text(cfg["trajectory"], 0)))
        text = sections_to_text({"controller": cfg["controller"]})
        w.write(TOPIC_CONTROLLER_CONFIG, 0, wire.encode_string(text))
        TickMessages(w).write(stamps.tolist(), rows[:, i["y_meas"]], rows[:, i["u_cmd"]],
                              rows[:, [i["u_cmd"], i["u_applied"], i["state"]]],
                              k0=int(rows[0, i["tick"]]), sampled=rows[:, i["sampled"]] > 0,
                              ran=rows[:, i["ran"]] > 0)  # fmt: skip
    except BaseException:
        w.abort()
        raise
    w.close()
