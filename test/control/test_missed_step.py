"""Missed control periods in the core (issue 12): a period whose output the pump never got,
and the controller node's wall-clock catch-up built on it (its method on a stub, no ROS).

References are independent of ``controller_step``: the observer kernels of
``ehs_control.core.observers`` called directly, the RBF network and the sliding variable written
out from the spec's formulas.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ehs_control.core import laws, model
from ehs_control.core.laws import (
    E_ULAW,
    XS_SIZE,
    XS_V,
    XS_W,
    XS_X1H,
    XS_X2H,
    XS_X3H,
    XS_XE2H,
    XS_YF,
    XS_Z1,
    XS_Z2,
    XS_Z3,
    Controller,
)
from ehs_control.core.observers import disturbance_observer_step, eso1_step, eso2_step
from ehs_control.core.params import defaults
from ehs_control.core.rbf import N_NODES, rbf_features
from ehs_control.core.reference import TickSampler
from ehs_control.core.safety import ControllerSafety
from ehs_control.core.trajectories import MultiSine
from ehs_control.nodes.controller import MAX_CATCH_UP, ControllerNode

TRAJ = MultiSine([0.3, 0.05], [2.0, 0.7], [0.2, 1.0])
H = 1e-4
U_HELD = 37.0  # [V], the voltage the pump held (far from what the law computes below)


def _section(law: str, policy: str = "held") -> dict:
    """The controller section; ``policy`` = ``catch_up.observer_input``; without the default
    weight box (the hand computations below are eq. 32 unprojected; the box: test_estimators)."""
    return defaults()["controller"] | {
        "law": law,
        "catch_up.observer_input": policy,
        "rbf.weight_bound": 0.0,
    }


def _warm(law: str, ticks: int = 300, policy: str = "held") -> Controller:
    """A controller after ``ticks`` normal periods on a measured sine: every estimate non-zero."""
    ctl = Controller(_section(law, policy), TRAJ.peak_speed())
    for k in range(ticks):
        t = k * H
        ctl.step(t, 0.28 * math.sin(2.0 * t) + 0.01, TRAJ.sample(t)[0])
    return ctl


def _twin(ctl: Controller) -> Controller:
    policy = "held" if ctl.cp[laws.CP_CATCH_UP_HELD] else "law"
    other = Controller(_section(ctl.law, policy), TRAJ.peak_speed())
    other.xs[:] = ctl.xs
    return other


@pytest.mark.parametrize("law", ["eso-bsmc", "dual-eso-bsmc", "ofnbsmc"])
def test_a_missed_step_advances_eso1_with_the_applied_voltage(law: str) -> None:
    ctl = _warm(law)
    normal = _twin(ctl)
    xs0 = ctl.xs.copy()
    t = 300 * H
    y, ref = 0.0123, TRAJ.sample(t)[0]
    assert ctl.cp[laws.CP_F2H_MODE] == 0  # 'omit' (default): no f2h in ESO-1
    out = ctl.missed_step(t, y, ref, U_HELD)
    assert out == U_HELD
    u_law = ctl.estimates[E_ULAW]

    # reference: the measurement filter, then one forward-Euler ESO-1 step with u = U_HELD
    yf = xs0[XS_YF] + ctl.cp[laws.CP_FILTER_A] * (y - xs0[XS_YF])
    alpha = ctl.cp[laws.CP_ALPHA]
    g3 = model.g3(yf, ctl.pp)
    x1, x2, x3, xe2 = xs0[XS_X1H], xs0[XS_X2H], xs0[XS_X3H], xs0[XS_XE2H]
    want = eso1_step(x1, x2, x3, xe2, yf, U_HELD, g3, 0.0, 0.0, alpha, H)
    got = ctl.xs[[XS_X1H, XS_X2H, XS_X3H, XS_XE2H]]
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0.0)
    assert ctl.xs[XS_YF] == pytest.approx(yf, rel=1e-15)
    if law == "dual-eso-bsmc":
        z = eso2_step(
            xs0[XS_Z1], xs0[XS_Z2], xs0[XS_Z3], yf, x3, ctl.cp[laws.CP_OMEGA2], H
        )  # fmt: skip
        np.testing.assert_allclose(ctl.xs[[XS_Z1, XS_Z2, XS_Z3]], z, rtol=1e-13)

    # the normal period from the same state: the law computes the same u, and the observers
    # then differ only in the u-driven row, by h g3(y) (u_law - u_held)
    u_normal = normal.step(t, y, ref)
    assert u_normal == u_law
    assert abs(u_law - U_HELD) > 10.0  # the test means something: u really differs
    d = normal.xs - ctl.xs
    assert d[XS_X3H] == pytest.approx(H * g3 * (u_law - U_HELD), rel=1e-9)
    assert abs(d[XS_X3H]) > 1e-3
    others = np.delete(np.arange(XS_SIZE), XS_X3H)
    np.testing.assert_array_equal(normal.xs[others], ctl.xs[others])


def test_a_missed_step_advances_the_do_and_the_rbf_weights_along_the_law() -> None:
    ctl = _warm("ofnbsmc")
    xs0 = ctl.xs.copy()
    t = 300 * H
    y, ref = 0.0123, TRAJ.sample(t)[0]
    ctl.missed_step(t, y, ref, U_HELD)
    c = ctl.cp
    lam, om, gamma, zeta = c[laws.CP_LAM], c[laws.CP_OMEGA_DO], c[laws.CP_GAMMA], c[laws.CP_ZETA]
    x1, x2, x3 = xs0[XS_X1H], xs0[XS_X2H], xs0[XS_X3H]
    w0 = xs0[XS_W : XS_W + N_NODES]
    eps1, eps2 = x1 - ref[0], x2 - ref[1]
    s = eps2 + lam * eps1
    xb = rbf_features(x2)[0]
    phi = np.exp(-np.sum((xb - ctl.centres) ** 2, axis=1) / c[laws.CP_SIGMA] ** 2)
    f2h = float(w0 @ phi)
    v = disturbance_observer_step(xs0[XS_V], s, x3, f2h, ref[2], eps2, lam, om, H)
    assert ctl.xs[XS_V] == pytest.approx(v, rel=1e-12)
    np.testing.assert_allclose(
        ctl.xs[XS_W : XS_W + N_NODES], w0 + H * (gamma * s * phi - zeta * w0), rtol=1e-12
    )
    assert not np.allclose(ctl.xs[XS_W : XS_W + N_NODES], w0, rtol=1e-9, atol=0)  # they moved


def test_a_missed_pid_period_integrates_the_error_and_returns_the_held_voltage() -> None:
    c = defaults()["controller"] | {"law": "pid", "filter.cutoff_hz": 0.0}
    ctl = Controller(c, 0.8)
    yd = np.array([0.02, 0, 0, 0])
    ctl.step(0.0, 0.0, yd)
    assert ctl.missed_step(H, 0.001, yd, -3.5) == -3.5
    # the next normal period sees the integral over both periods and the backward difference
    e0, e1, e2 = 0.02, 0.019, 0.017
    expected = 1000 * e2 + 1000 * H * (e0 + e1 + e2) + 0.01 * (e2 - e1) / H
    assert ctl.step(2 * H, 0.003, yd) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("policy", ["held", "law"])
def test_catch_up_runs_missed_steps_at_the_interpolated_angles(policy: str) -> None:
    """``held``: each missed period advances the observers with the held voltage; ``law``
    (the default): each is a normal period of the law at the interpolated angle."""
    y_prev, y_now, m = 0.0101, 0.0135, 7
    angles = Controller.catch_up_angles(y_prev, y_now, m)
    np.testing.assert_allclose(angles, np.linspace(y_prev, y_now, m + 2)[1:-1], rtol=1e-14)
    assert Controller.catch_up_angles(y_prev, y_now, m, 5) == angles[5:]
    ctl = _warm("ofnbsmc", policy=policy)
    by_hand = _twin(ctl)
    refs = TRAJ.sample(np.arange(300, 300 + m) * H)
    ctl.catch_up(y_prev, y_now, refs, U_HELD)
    rows = []
    for j in range(m):
        y = y_prev + (j + 1.0) / (m + 1.0) * (y_now - y_prev)
        if policy == "held":
            assert by_hand.missed_step(0.0, y, refs[j], U_HELD) == U_HELD
        else:
            assert by_hand.step(0.0, y, refs[j]) != U_HELD
        rows.append(by_hand.estimates.copy())
    np.testing.assert_array_equal(ctl.xs, by_hand.xs)
    np.testing.assert_array_equal(ctl.estimates, by_hand.estimates)
    # the compiled kernel's per-period read-out rows (what the engine records)
    kernel = _twin(_warm("ofnbsmc", policy=policy))
    est_rows = np.zeros((m, laws.N_ESTIMATES))
    laws.controller_catch_up(
        kernel.cp, kernel.pp, kernel.centres, kernel.xs, y_prev, y_now,
        np.ascontiguousarray(refs), U_HELD, np.full(laws.N_TRUTH, np.nan), kernel.estimates,
        np.zeros(laws.RBF_WORK_SHAPE), est_rows,
    )  # fmt: skip
    np.testing.assert_array_equal(est_rows, np.array(rows))


def test_a_missed_step_needs_a_finite_voltage() -> None:
    ctl = Controller(defaults()["controller"] | {"law": "eso-bsmc"}, 0.8)
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="finite"):
            ctl.missed_step(0.0, 0.0, np.zeros(4), bad)
        with pytest.raises(ValueError, match="finite"):
            ctl.catch_up(0.0, 0.0, np.zeros((2, 4)), bad)


def _node_stub(
    law: str, missed_from: int, policy: str = "law"
) -> tuple[SimpleNamespace, Controller]:
    """What :meth:`ControllerNode.catch_up` reads of its node, after a normal period at tick
    ``missed_from - 1`` (angle 0.0101 stamped at that tick) that sent 12.5 V; the newest
    sample is 0.0135."""
    cfg = _section(law, policy)
    ctl = _warm(law, policy=policy)
    sampler = TickSampler(TRAJ, H, 0.0)
    safety = ControllerSafety(cfg, H)
    k0, h_ns = missed_from - 1, 100_000
    safety.step(k0, k0 * h_ns, 0.0101, lambda y: ctl.step(0.0, y, sampler.at_tick(k0)),
                ctl.estimates)  # fmt: skip
    node = SimpleNamespace(
        controller=ctl, safety=safety, sampler=sampler, period=H, period_ns=h_ns, epoch_ns=0,
        y_latest=0.0135, y_stamp=(k0 + 3) * h_ns, y_received=(k0 + 3) * h_ns,
        last_command=(k0 * h_ns, 12.5), pump_follows=True,
        counters={"catch_up_steps": 0, "skipped_periods": 0},
        announce_fault=lambda: None,
    )  # fmt: skip
    return node, _twin(ctl)


@pytest.mark.parametrize(
    ("missed", "policy"), [(5, "held"), (80, "law"), (MAX_CATCH_UP + 7, "law")]
)
def test_the_node_catch_up_interpolates_and_advances_the_observers(
    missed: int, policy: str
) -> None:
    k = 300
    node, by_hand = _node_stub("ofnbsmc", k, policy)
    ControllerNode.catch_up(node, k, missed)
    n = min(missed, MAX_CATCH_UP)
    assert node.counters["catch_up_steps"] == n
    assert node.counters["skipped_periods"] == missed - n
    for j in range(missed - n, missed):  # the last n missed periods (all of them if few)
        y = 0.0101 + (j + 1.0) / (missed + 1.0) * (0.0135 - 0.0101)
        if policy == "held":
            by_hand.missed_step(0.0, y, node.sampler.at_tick(k + j), 12.5)  # the voltage sent
        else:
            by_hand.step(0.0, y, node.sampler.at_tick(k + j))
    np.testing.assert_allclose(node.controller.xs, by_hand.xs, rtol=1e-12, atol=1e-12)
    # the guard is left alone: the period that follows checks the newest sample itself
    assert node.safety.guard.last_valid == 0.0101
    assert not node.safety.latch


def test_the_node_catch_up_holds_the_newest_angle_without_a_previous_one() -> None:
    k, missed = 300, 4
    node, by_hand = _node_stub("eso-bsmc", k, "held")
    node.safety.restart()  # as after re-arming: no last valid sample
    node.last_command = None  # nothing sent yet: 0 V
    ControllerNode.catch_up(node, k, missed)
    for j in range(missed):
        by_hand.missed_step(0.0, 0.0135, node.sampler.at_tick(k + j), 0.0)
    np.testing.assert_array_equal(node.controller.xs, by_hand.xs)
