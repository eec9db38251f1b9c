"""Observers: discrete poles against the analytic Euler map, and the DO on a known disturbance."""

import numpy as np
import pytest

from ehs_control.core.observers import (
    disturbance_observer_step,
    eso1_step,
    eso1_zoh_step,
    eso2_step,
)

H = 1e-4


def _linear_map(step, n: int) -> np.ndarray:
    """Columns = next state for each unit initial state, with every input zero."""
    cols = []
    for i in range(n):
        x = np.zeros(n)
        x[i] = 1.0
        cols.append(np.array(step(*x)))
    return np.column_stack(cols)


@pytest.mark.parametrize("alpha", [200.0, 800.0, 3000.0])
def test_eso1_discrete_characteristic_polynomial_is_euler_of_s_plus_alpha_to_the_4(
    alpha: float,
) -> None:
    a_d = _linear_map(
        lambda a, b, c, d: eso1_step(a, b, c, d, 0.0, 0.0, 1836.0, 0.0, 0.0, alpha, H), 4
    )
    # Forward Euler maps s -> (z - 1)/h, so (s + alpha)^4 becomes (z - (1 - alpha h))^4.
    expected = np.poly(np.full(4, 1.0 - alpha * H))
    np.testing.assert_allclose(np.poly(a_d), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("alpha", [200.0, 800.0, 3000.0])
def test_eso1_zoh_poles_are_the_exact_map_of_s_plus_alpha_to_the_4(alpha: float) -> None:
    a_d = _linear_map(
        lambda a, b, c, d: eso1_zoh_step(a, b, c, d, 0.0, 0.0, 1836.0, 0.0, 0.0, alpha, H), 4
    )
    expected = np.poly(np.full(4, np.exp(-alpha * H)))
    np.testing.assert_allclose(np.poly(a_d), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("slope", [0.0, -3.0e4, -1.0e6, 5.0e4])
def test_eso1_zoh_step_solves_the_held_input_observer_exactly(slope: float) -> None:
    """x' = expm of the augmented [[M, b], [0, 0]] h applied to [x, 1] (scipy as reference);
    a positive slope is clipped to 0 (only the damping part is treated implicitly)."""
    from scipy.linalg import expm

    alpha, y, u, g3, f2h = 800.0, 0.02, 1.5, 1836.0, -40.0
    x = np.array([0.01, 0.3, -20.0, 1.0e4])
    sig = min(slope, 0.0)
    m = np.array(
        [
            [-4 * alpha, 1, 0, 0],
            [-6 * alpha**2, sig, 1, 0],
            [-4 * alpha**3, 0, 0, 1],
            [-(alpha**4), 0, 0, 0],
        ]
    )
    b = np.array(
        [
            4 * alpha * y,
            6 * alpha**2 * y + f2h - sig * x[1],
            4 * alpha**3 * y + g3 * u,
            alpha**4 * y,
        ]
    )
    aug = np.zeros((5, 5))
    aug[:4, :4], aug[:4, 4] = m, b
    want = (expm(aug * H) @ np.append(x, 1.0))[:4]
    got = np.array(eso1_zoh_step(*x, y, u, g3, f2h, slope, alpha, H))
    np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("omega", [100.0, 800.0])
def test_eso2_discrete_characteristic_polynomial(omega: float) -> None:
    a_d = _linear_map(lambda a, b, c: eso2_step(a, b, c, 0.0, 0.0, omega, H), 3)
    np.testing.assert_allclose(np.poly(a_d), np.poly(np.full(3, 1.0 - omega * H)), atol=1e-12)


def test_eso1_converges_on_a_known_third_order_chain() -> None:
    """d^3y/dt^3 = g u + d with an unknown constant d: the ESO recovers y', y'' and d."""
    g, d, alpha = 1836.0, -250.0, 800.0
    x = np.array([0.1, 0.0, 0.0])  # true y, y', y''
    est = (0.0, 0.0, 0.0, 0.0)
    for k in range(22500):  # 2.25 s = 1800 ESO time constants
        t = k * H
        u = (40.0 * np.sin(2 * np.pi * t) - d) / g  # keeps the chain bounded; d stays unknown
        est = eso1_step(*est, x[0], u, g, 0.0, 0.0, alpha, H)
        j = g * u + d  # exact integration of the chain over one period, jerk held
        x = np.array(
            [
                x[0] + H * x[1] + H**2 / 2 * x[2] + H**3 / 6 * j,
                x[1] + H * x[2] + H**2 / 2 * j,
                x[2] + H * j,
            ]
        )
    assert abs(x[2]) > 1.0  # the test signal is not trivially zero
    assert est[0] == pytest.approx(x[0], abs=1e-8)
    assert est[1] == pytest.approx(x[1], rel=1e-4)
    assert est[2] == pytest.approx(x[2], rel=1e-3)
    assert est[3] == pytest.approx(d, rel=1e-3)


def test_disturbance_observer_recovers_a_constant_mismatched_disturbance() -> None:
    """Along ds = x3h + f2h + xe1 - ydd + lambda eps2 (paper eq. 31), xe1h -> xe1 at rate omega."""
    omega, lam, xe1 = 50.0, 2.0, -37.0
    v, s = 0.0, 0.0
    rng = np.random.default_rng(1)
    for k in range(int(0.3 / H)):  # 15 time constants
        t = k * H
        x3h, f2h, ydd, eps2 = (
            5 * np.sin(9 * t),
            -3 + np.cos(4 * t),
            2 * np.sin(t),
            rng.normal(0, 0.1),
        )
        v = disturbance_observer_step(v, s, x3h, f2h, ydd, eps2, lam, omega, H)
        s += H * (x3h + f2h + xe1 - ydd + lam * eps2)
    assert v + omega * s == pytest.approx(xe1, rel=1e-3)
