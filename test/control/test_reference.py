"""The controller's reference sampler and the spec the trajectory node sends."""

from __future__ import annotations

import numpy as np
import pytest

from ehs_control.core.errors import ConfigError, TrajectoryError
from ehs_control.core.params import defaults
from ehs_control.core.reference import SourceLock, TickSampler, spec_from_text, spec_to_text
from ehs_control.core.trajectories import trajectory_from_config


@pytest.mark.parametrize("kind", ["low", "high", "multisine", "p2p", "chirp", "prbs", "steps"])
def test_blocks_equal_the_engine_grid_bit_for_bit(kind: str) -> None:
    section = defaults().replace({"trajectory.kind": kind})["trajectory"]
    traj = trajectory_from_config(section)
    h, n = 1e-4, 10_000
    whole = traj.sample(np.arange(n) * h)  # what the offline engine feeds its loop
    sampler = TickSampler(traj, h, 0.0, block=777)  # blocks that do not divide n
    got = np.array([sampler.at_tick(k) for k in range(n)])
    assert np.array_equal(got, whole)


def test_offset_and_rest_before_the_start() -> None:
    traj = trajectory_from_config(defaults()["trajectory"])  # 30 deg sine, T = 4 s
    sampler = TickSampler(traj, 1e-3, 0.5)  # the reference starts at tick 500
    assert sampler.at_tick(10).tolist() == [0.0, 0.0, 0.0, 0.0]
    w = 2 * np.pi / 4.0
    row = sampler.at_tick(1500)  # 1 s into the reference: sin = 1, cos = 0
    assert row[0] == pytest.approx(np.radians(30))
    assert row[1] == pytest.approx(0.0, abs=1e-12)
    assert row[2] == pytest.approx(-np.radians(30) * w**2)


def test_spec_round_trip_and_rejections() -> None:
    section = defaults().replace({"trajectory.kind": "p2p"})["trajectory"]
    spec = spec_from_text(spec_to_text(section, 123))
    assert spec.start_ns == 123
    assert spec.trajectory.describe() == trajectory_from_config(section).describe()
    with pytest.raises(TrajectoryError, match="YAML"):
        spec_from_text("{")
    with pytest.raises(TrajectoryError, match="lacks trajectory.sine.period"):
        text = spec_to_text({k: v for k, v in section.items() if k != "sine.period"}, 0)
        spec_from_text(text)
    bad = spec_to_text(dict(section, **{"p2p.move_time": -1.0}), 0)
    with pytest.raises(ConfigError, match="p2p.move_time"):
        spec_from_text(bad)


def test_a_spec_names_its_source_and_a_lock_follows_one() -> None:
    section = dict(defaults()["trajectory"])
    spec = spec_from_text(spec_to_text(section, 5, source="trajectory-a"))
    assert (spec.source, spec.start_ns) == ("trajectory-a", 5)
    assert spec_from_text(spec_to_text(section, 5)).source == ""  # written by hand
    lock = SourceLock()
    assert lock.accept("trajectory-a") and lock.accept("trajectory-a")
    assert not lock.accept("trajectory-b") and not lock.accept("")
    assert lock.refused == 2
    lock.release()
    assert lock.accept("trajectory-b") and not lock.accept("trajectory-a")


def test_a_joint_trajectory_is_checked_from_the_reference_in_force() -> None:
    from ehs_control.core.reference import checked_waypoints

    held = {"times": [0.5, 1.5], "positions": [0.5, 0.5]}  # stay where the reference holds
    traj = checked_waypoints(held, (0.5, 0.0, 0.0), 1.2, 0.8)
    assert traj.peak_speed() == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(TrajectoryError, match="peak speed"):  # from rest at 0: too fast
        checked_waypoints(held, (0.0, 0.0, 0.0), 1.2, 0.1)
    with pytest.raises(TrajectoryError, match="a step"):  # at its start, away from y_d
        checked_waypoints({"times": [0.0, 1.0], "positions": [0.3, 0.0]}, (0.0, 0, 0), 1.2, 0.8)
    with pytest.raises(TrajectoryError, match="safety.angle_limit"):
        checked_waypoints({"times": [1.0, 2.0], "positions": [1.19, 0.0]}, (0.0, 0, 0), 1.0, 5.0)
