"""Reference trajectories: analytic derivatives against finite differences, and continuity."""

import math

import numpy as np
import pytest

from ehs_control.core.errors import TrajectoryError
from ehs_control.core.params import defaults
from ehs_control.core.trajectories import (
    Chirp,
    MultiSine,
    PointToPoint,
    Prbs,
    Sine,
    Steps,
    Waypoints,
    prbs_bits,
    trajectory_from_config,
)

TRAJECTORIES = [
    Sine(math.radians(30), 4.0),
    Sine(math.radians(30), 2.0, 0.1),
    MultiSine([0.3, 0.1, 0.05], [4.0, 1.3, 0.55], [0.0, 0.7, 1.9]),
    PointToPoint([0.0, 0.4, -0.3, 0.2], 1.5, 0.5),
    Chirp(0.2, 0.3, 4.0, 7.0, 0.8, 0.1),
    Prbs(0.1, -0.05, 0.25, 0.1, 5, 3),
    Steps([0.05, 0.2], 0.1, 0.3, 0.2),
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


def _quintic_at_rest_at(end: float) -> np.poly1d:
    """A quintic with p'(end) = p''(end) = 0: (t - end)^3 (a + b t + c t^2) + d."""
    return np.poly1d([1.0, -end]) ** 3 * np.poly1d([0.004, -0.01, 0.02]) + np.poly1d([0.1])


def test_waypoints_reproduce_a_quintic_exactly() -> None:
    """Given a quintic's own position, velocity and acceleration at the points, the quintic
    Hermite segments are that quintic: every derivative up to the third, between the points
    too (an independent reference: numpy's polynomial derivatives)."""
    poly = _quintic_at_rest_at(3.0)
    knots = np.array([0.0, 0.7, 1.5, 2.2, 3.0])
    traj = Waypoints(knots, poly(knots), np.polyder(poly, 1)(knots), np.polyder(poly, 2)(knots))
    t = np.linspace(0.0, 3.0, 997)[:-1]  # from 3.0 on the hold: the jerk drops to 0 there
    got = traj.sample(t)
    for k in range(4):
        np.testing.assert_allclose(got[:, k], np.polyder(poly, k)(t), rtol=0, atol=1e-12)
    after = traj.sample(np.array([3.5, 10.0]))  # a trajectory that ends holds its last point
    np.testing.assert_allclose(after, [[poly(3.0), 0, 0, 0]] * 2, atol=1e-15)
    assert traj.peak_speed() == pytest.approx(np.max(np.abs(np.polyder(poly, 1)(t))), rel=1e-3)


def test_waypoints_without_derivatives_are_c2_through_the_points() -> None:
    knots = np.array([0.0, 1.0, 1.8, 3.0, 4.0])
    traj = Waypoints(knots, [0.0, 0.4, -0.2, 0.3, 0.3])
    eps = 1e-9
    for tk in knots[1:-1]:
        left, right = traj.sample(np.array([tk - eps, tk + eps]))
        np.testing.assert_allclose(left[:3], right[:3], atol=1e-6)  # p, p', p'' continuous
    np.testing.assert_allclose(traj.sample(knots)[:, 0], [0.0, 0.4, -0.2, 0.3, 0.3], atol=1e-15)


@pytest.mark.parametrize(
    ("times", "positions", "velocities", "message"),
    [
        ([0.0, 1.0, 1.0], [0, 0.1, 0.2], None, "increase strictly"),
        ([0.0, 1.0], [0, float("nan")], None, "finite"),
        ([0.0, 1.0], [0, 0.1], [0.0, 0.5], "at rest"),
        ([0.0], [0.1], None, "at least two points"),
    ],
)
def test_bad_waypoints_are_refused_with_the_reason(times, positions, velocities, message) -> None:
    with pytest.raises(TrajectoryError, match=message):
        Waypoints(times, positions, velocities)


def test_waypoints_from_csv_and_its_errors(tmp_path) -> None:
    good = tmp_path / "w.csv"
    good.write_text("t,position\n0,0\n1.5,0.4\n3,0.0\n")
    section = defaults().replace({"trajectory.kind": "waypoints", "trajectory.file": str(good)})
    traj = trajectory_from_config(section["trajectory"])
    assert traj.sample(np.array([1.5]))[0, 0] == pytest.approx(0.4)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,position\n0,0\n1.5,0.4,9\n")
    with pytest.raises(TrajectoryError, match=r"bad\.csv: line 3: 3 fields"):
        Waypoints.from_csv(bad)
    bad.write_text("time,pos\n0,0\n")
    with pytest.raises(TrajectoryError, match="line 1: the header must name t and position"):
        Waypoints.from_csv(bad)


def test_a_joint_trajectory_message_is_read_or_refused_with_the_reason() -> None:
    from types import SimpleNamespace as NS

    from ehs_control.ros.messages import joint_trajectory_points

    def point(t: float, *values: list[float]) -> NS:
        pos, vel, acc = (list(v) for v in values)
        sec, ns = divmod(round(t * 1e9), 10**9)
        return NS(positions=pos, velocities=vel, accelerations=acc,
                  time_from_start=NS(sec=sec, nanosec=ns))  # fmt: skip

    def msg(names: list[str], points: list[NS]) -> NS:
        return NS(joint_names=names, points=points, header=NS(stamp=NS(sec=2, nanosec=5)))

    good = joint_trajectory_points(msg(["ehs_joint"], [point(0.5, [0.1], [], []),
                                                       point(1.25, [0.0], [], [])]))  # fmt: skip
    assert good["start_ns"] == 2_000_000_005 and good["times"] == [0.5, 1.25]
    assert good["positions"] == [0.1, 0.0] and good["velocities"] is None
    with pytest.raises(TrajectoryError, match="joint_names must be"):
        joint_trajectory_points(msg(["a", "b"], [point(0.5, [0.1, 0.2], [], [])]))
    with pytest.raises(TrajectoryError, match="velocities"):
        joint_trajectory_points(msg(["ehs_joint"], [point(0.5, [0.1], [1.0], []),
                                                    point(1.0, [0.0], [], [])]))  # fmt: skip
    with pytest.raises(TrajectoryError, match="no point"):
        joint_trajectory_points(msg(["ehs_joint"], []))


def test_continuing_from_the_state_in_force_is_c2() -> None:
    state = (0.2, 0.5, -1.0)
    traj = Waypoints.continuing(state, [1.0, 2.0], [0.4, 0.1])
    np.testing.assert_allclose(traj.sample(np.array([0.0]))[0, :3], state, atol=1e-15)
    assert traj.sample(np.array([2.0]))[0, 0] == pytest.approx(0.1)


@pytest.mark.parametrize("kind", ["chirp", "prbs", "steps"])
def test_excitation_kinds_from_the_schema_start_at_rest_and_stay_in_the_envelope(kind) -> None:
    section = defaults().replace({"trajectory.kind": kind})["trajectory"]
    traj = trajectory_from_config(section)
    assert traj.describe()["kind"] == kind
    rows = traj.sample(np.arange(0, 20.0, 1e-3))
    assert np.all(np.isfinite(rows))
    assert np.max(np.abs(rows[:, 0])) <= 1.2
    assert traj.sample(0.0)[0, 1] == pytest.approx(0.0, abs=1e-12)  # no velocity step at t = 0
    assert np.max(np.abs(rows[:, 1])) <= traj.peak_speed() * (1 + 1e-9)


def test_chirp_sweeps_from_f0_to_f1_and_ends_at_rest() -> None:
    traj = Chirp(0.2, 1.0, 3.0, 10.0, 1.0, 0.0)
    # zero crossings of a linear chirp: theta(t) = 2 pi (t + 0.1 t^2) = k pi
    t = np.linspace(2.0, 8.0, 600001)
    y = traj.sample(t)[:, 0]
    cross = t[:-1][np.sign(y[:-1]) != np.sign(y[1:])]
    k = np.round(2 * (cross + 0.1 * cross**2))
    np.testing.assert_allclose(2 * (cross + 0.1 * cross**2), k, atol=1e-4)
    assert np.max(np.abs(y)) == pytest.approx(0.2, rel=1e-3)
    np.testing.assert_allclose(traj.sample([10.0, 12.0]), 0.0, atol=1e-12)


def test_prbs_is_maximal_length_and_balanced() -> None:
    for order in (3, 7, 10):
        bits = prbs_bits(order, 1)
        assert bits.size == 2**order - 1
        assert int(bits.sum()) == 2 ** (order - 1)  # one more 1 than 0s
        # maximal length: no shorter period
        assert not any(np.array_equal(bits, np.roll(bits, p)) for p in range(1, bits.size))
    traj = Prbs(0.1, 0.2, 0.5, 0.2, 4, 1)
    levels = traj.sample(np.arange(15) * 0.5 + 0.4)[:, 0]  # after each move
    np.testing.assert_allclose(levels, 0.2 + 0.1 * (2 * prbs_bits(4, 1) - 1))
    assert traj.sample(-1.0)[0].tolist() == [0.2, 0.0, 0.0, 0.0]


def test_steps_go_both_ways_around_the_offset() -> None:
    traj = Steps([0.1, 0.3], 0.2, 0.5, 0.5)
    ends = traj.sample(1.2 + np.arange(9) * 1.0)[:, 0]  # at rest after each move
    np.testing.assert_allclose(ends, [0.3, 0.2, 0.1, 0.2, 0.5, 0.2, -0.1, 0.2, 0.2])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Chirp(1.0, 0.5, 2.0, 10.0, 1.0, 0.3), "envelope"),
        (lambda: Chirp(0.2, 0.5, 2.0, 1.0, 0.6, 0.0), "tapers"),
        (lambda: Prbs(0.9, -0.5, 0.2, 0.1, 7, 1), "envelope"),
        (lambda: Prbs(0.1, 0.0, 0.2, 0.3, 7, 1), "move_time"),
        (lambda: Prbs(0.1, 0.0, 0.2, 0.1, 4, 16), "lock-up"),
        (lambda: Steps([0.1, 1.1], 0.2, 0.3, 0.1), "envelope"),
    ],
)
def test_excitation_outside_its_envelope_is_refused(make, match) -> None:
    with pytest.raises(TrajectoryError, match=match):
        make()
