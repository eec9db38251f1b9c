"""The laws' exact discretisation (controller.discretisation): observer poles, the model's
prediction, matched gains and the auto rule, each against an independent reference."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from ehs_control.core.laws import (
    CP_ESO_CURRENT,
    CP_ETA,
    CP_K,
    Controller,
    matched_gain,
    resolve_discretisation,
)
from ehs_control.core.observers import (
    chain_current_gains,
    disturbance_observer_step,
    eso1_correct,
    eso1_predict,
    eso2_correct,
    eso2_predict,
)
from ehs_control.core.params import defaults


def _chain(n: int, h: float) -> np.ndarray:
    """Phi = expm(A h) of an n-integrator chain, by scipy (not the closed form under test)."""
    return expm(np.diag(np.ones(n - 1), 1) * h)


@pytest.mark.parametrize("h", [1e-4, 5e-4, 1e-3, 2e-3])
@pytest.mark.parametrize(("n", "bandwidth"), [(4, 800.0), (3, 800.0), (4, 3000.0)])
def test_current_estimator_error_poles_are_exp_of_minus_bandwidth_h(
    n: int, bandwidth: float, h: float
) -> None:
    """e[k+1] = (I - Lc C) Phi e[k]: its characteristic polynomial is (z - exp(-bw h))^n."""
    lc = chain_current_gains(n, bandwidth, h)
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    err = (np.eye(n) - np.outer(lc, c)) @ _chain(n, h)
    want = np.poly(np.full(n, math.exp(-bandwidth * h)))
    np.testing.assert_allclose(np.poly(err), want, rtol=0, atol=1e-9)


def test_current_gains_tend_to_the_continuous_esos_times_h() -> None:
    """At h -> 0 the discrete design is the paper's eq. 8: Lc / h -> (4a, 6a^2, 4a^3, a^4)."""
    a, h = 800.0, 1e-8
    np.testing.assert_allclose(
        chain_current_gains(4, a, h) / h, [4 * a, 6 * a**2, 4 * a**3, a**4], rtol=1e-4
    )
    np.testing.assert_allclose(chain_current_gains(3, a, h) / h, [3 * a, 3 * a**2, a**3], rtol=1e-4)


def test_the_estimation_error_of_eso1_decays_at_its_placed_rate() -> None:
    """On the exact chain (the observer's own model, u held), the error after k periods is
    exp(-alpha h k) times a cubic in k (alpha = 800 at 1 kHz: z = 0.45)."""
    h, a, g3, u = 1e-3, 800.0, 1836.0, 0.3
    lc = chain_current_gains(4, a, h)
    phi = _chain(4, h)
    gamma = np.array([h**3 / 6, h**2 / 2, h, 0.0]) * g3 * u
    x = np.array([0.1, -0.2, 30.0, 50.0])  # truth (x4 = xe2, a constant disturbance)
    xh = np.zeros(4)
    errors = []
    for _ in range(40):
        xh = np.array(eso1_correct(*xh, x[0], *lc))
        errors.append(np.abs(x - xh) / np.abs(x))
        xh = np.array(eso1_predict(*xh, u, g3, 0.0, h))
        x = phi @ x + gamma
    assert errors[0].max() > 0.5
    # a quadruple pole z: the error is z^k times a cubic in k; from k = 20 to 40 it shrinks
    # by z^20 = 1.1e-7 times the cubic's growth (measured 20), and ends small in every state
    assert (errors[-1] / errors[20]).max() < 100 * math.exp(-a * h * 20)
    assert errors[-1].max() < 1e-4


def test_predictions_are_the_exact_held_input_steps() -> None:
    """eso1_predict / eso2_predict equal expm of the augmented [[A, b], [0, 0]] h (scipy)."""
    h, g3, u, f2h, x3h = 2e-3, 1836.0, 1.7, -30.0, 12.0
    aug = np.zeros((6, 6))
    aug[:4, :4] = np.diag(np.ones(3), 1)
    aug[1, 4] = 1.0  # f2h into dx2
    aug[2, 5] = g3  # u into dx3
    x = np.array([0.2, -0.5, 40.0, -7.0])
    want = (expm(aug * h) @ np.r_[x, f2h, u])[:4]
    np.testing.assert_allclose(eso1_predict(*x, u, g3, f2h, h), want, rtol=1e-12, atol=1e-12)
    aug3 = np.zeros((5, 5))  # [z1, z2, z3, x3h, dx3h]: x3h a ramp over the period
    aug3[:3, :3] = np.diag(np.ones(2), 1)
    aug3[1, 3] = 1.0  # x3h into dz2
    aug3[3, 4] = 1.0  # dx3h into dx3h
    z, dx3h = np.array([0.1, 0.4, -3.0]), 2.5e3
    want3 = (expm(aug3 * h) @ np.r_[z, x3h, dx3h])[:3]
    np.testing.assert_allclose(eso2_predict(*z, x3h, dx3h, h), want3, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        eso2_correct(*z, 0.3, 1.0, 2.0, 3.0), z + 0.2 * np.array([1.0, 2.0, 3.0])
    )


def test_exact_do_sees_no_disturbance_along_the_esos_own_prediction() -> None:
    """No disturbance, no innovation: along ESO-1's exact prediction with a large x3h and u, the
    exact DO (matched omega; x3h and eps2 averaged over the period) keeps xe1h at 0; the
    continuous form's omega with held inputs leaks x3h into it."""
    h, om, lam, g3, u = 2e-3, 50.0, 2.0, 1836.0, 3000.0

    def run(omega: float, average: bool) -> float:
        x1, x2, x3, xe2 = 0.0, 0.0, 1.3e4, 0.0
        s = x2 + lam * x1  # zero reference
        v = 0.0 - omega * s  # xe1h = 0 at the start
        for _ in range(5):
            b = g3 * u + xe2
            x3_do = x3 + 0.5 * h * b if average else x3
            eps2 = x2 + 0.5 * h * x3 + h * h / 6.0 * b if average else x2
            v = disturbance_observer_step(v, s, x3_do, 0.0, 0.0, eps2, lam, omega, h)
            x1, x2, x3, xe2 = eso1_predict(x1, x2, x3, xe2, u, g3, 0.0, h)
            s = x2 + lam * x1
        return v + omega * s

    assert abs(run(matched_gain(om, h), True)) < 1e-6
    assert abs(run(om, False)) > 100.0  # rad/s^2: the leak the exact form removes


def test_matched_gain_gives_the_continuous_decay_per_period() -> None:
    for gain, h in ((1500.0, 1e-3), (300.0, 2e-3), (1500.0, 1e-4)):
        assert 1.0 - matched_gain(gain, h) * h == pytest.approx(math.exp(-gain * h), rel=1e-12)
    assert matched_gain(1500.0, 1e-9) == pytest.approx(1500.0, rel=1e-5)


def test_auto_keeps_the_papers_euler_form_at_10_khz_and_is_exact_below() -> None:
    base = defaults()["controller"]
    assert resolve_discretisation(base) == "euler"
    assert resolve_discretisation({**base, "period": 2e-4}) == "exact"
    assert resolve_discretisation({**base, "period": 1e-3}) == "exact"
    # explicit values win over the rule
    assert resolve_discretisation({**base, "period": 1e-3, "discretisation": "euler"}) == "euler"
    assert resolve_discretisation({**base, "discretisation": "exact"}) == "exact"
    # auto at 10 kHz is the Euler controller bit for bit (the reproduction does not move)
    auto = Controller(base, 0.5)
    euler = Controller({**base, "discretisation": "euler"}, 0.5)
    np.testing.assert_array_equal(auto.cp, euler.cp)
    slow = Controller({**base, "period": 1e-3}, 0.5)
    assert slow.cp[CP_ESO_CURRENT] == 1.0
    assert slow.cp[CP_ETA] == pytest.approx(matched_gain(1500.0, 1e-3))
    assert slow.cp[CP_K] == pytest.approx(matched_gain(300.0, 1e-3))
