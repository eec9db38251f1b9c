"""Reference trajectories: analytic derivatives against finite differences, and continuity."""

import math

import numpy as np
import pytest

from ehs_control.core.errors import TrajectoryError
from ehs_control.core.params import defaults
from ehs_control.core.trajectories import MultiSine, PointToPoint, Sine, trajectory_from_config

TRAJECTORIES = [
    Sine(math.radians(30), 4.0),
    Sine(math.radians(30), 2.0, 0.1),
    MultiSine([0.3, 0.1, 0.05], [4.0, 1.3, 0.55], [0.0, 0.7, 1.9]),
    PointToPoint([0.0, 0.4, -0.3, 0.2], 1.5, 0.5),
]


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=lambda t: t.describe()["kind"])
def test_each_derivative_matches_a_central_difference_of_the_previous(traj) -> None:
    t = np.linspace(0.013, 7.9, 3000)
    d = 1e-5
    hi, lo, mid = traj.sample(t + d), traj.sample(t - d), traj.sample(t)
    for k in (1, 2, 3):
        fd = (hi[:, k - 1] - lo[:, k - 1]) / (2 * d)
        scale = max(1.0, np.max(np.abs(mid[:, k])))
        np.testing.assert_allclose(mid[:, k], fd, atol=2e-5 * scale)


def test_point_to_point_is_continuous_to_the_third_derivative_and_reaches_waypoints() -> None:
    traj = PointToPoint([0.0, 0.4, -0.3], 1.0, 0.25)
    knots = np.array([0.25, 1.25, 1.5, 2.5])  # move starts and ends
    eps = 1e-9
    left, right = traj.sample(knots - eps), traj.sample(knots + eps)
    np.testing.assert_allclose(left, right, atol=1e-6)
    np.testing.assert_allclose(traj.sample([1.25, 1.4, 2.5, 9.0])[:, 0], [0.4, 0.4, -0.3, -0.3])
    assert traj.peak_speed() == pytest.approx(
        np.max(np.abs(traj.sample(np.linspace(0, 3, 30001))[:, 1])), rel=1e-4
    )


def test_paper_presets() -> None:
    low = trajectory_from_config(defaults()["trajectory"])
    assert low.describe()["period"] == 4.0
    assert low.peak_speed() == pytest.approx(math.radians(30) * 2 * math.pi / 4)


def test_bad_multisine_is_rejected() -> None:
    with pytest.raises(TrajectoryError, match="same non-zero length"):
        MultiSine([0.1, 0.2], [1.0])
