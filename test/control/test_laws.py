"""Laws: analytic dx3d against a finite difference, the common interface, and the clip."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_control.core import laws
from ehs_control.core.laws import (
    E_DX3D,
    E_X3D,
    ESTIMATE_NAMES,
    LAW_IDS,
    XS_SIZE,
    XS_V,
    XS_W,
    XS_X1H,
    XS_X2H,
    XS_X3H,
    XS_Z3,
    Controller,
)
from ehs_control.core.params import defaults
from ehs_control.core.rbf import N_NODES
from ehs_control.core.trajectories import MultiSine

TRAJ = MultiSine([0.3, 0.05], [2.0, 0.7], [0.2, 1.0])


@pytest.mark.parametrize("law", ["eso-bsmc", "dual-eso-bsmc", "ofnbsmc"])
def test_analytic_dx3d_matches_a_finite_difference_along_the_observer_model(law: str) -> None:
    """Integrate the innovation-free observer model (spec section 4) and differentiate x3d."""
    # the spec's full derivative, slope term included (off by default: README, "Noise"), without
    # the default weight box (its projection makes dxi, hence dx3d, switch where a weight hits it)
    section = defaults()["controller"] | {
        "law": law,
        "rbf.slope_in_dx3d": True,
        "rbf.weight_bound": 0.0,
    }
    ctl = Controller(section, TRAJ.peak_speed())
    lam, om = ctl.cp[laws.CP_LAM], ctl.cp[laws.CP_OMEGA_DO]
    gamma, zeta = ctl.cp[laws.CP_GAMMA], ctl.cp[laws.CP_ZETA]
    xe1 = -12.0  # constant lumped disturbance estimate (DO for C4, z3 for C3)
    work = np.zeros(laws.RBF_WORK_SHAPE)
    phi = work[0]  # RBF activations, written by the law
    est = np.zeros(len(ESTIMATE_NAMES))

    def x3h(t: float) -> float:
        return 30.0 * math.sin(5.0 * t) + 4.0

    def pack(t: float, z: np.ndarray) -> np.ndarray:
        xs = np.zeros(XS_SIZE)
        xs[XS_X1H], xs[XS_X2H], xs[XS_X3H] = z[0], z[1], x3h(t)
        xs[XS_W : XS_W + N_NODES] = z[2:]
        ref = TRAJ.sample(t)[0]
        s = (z[1] - ref[1]) + lam * (z[0] - ref[0])
        xs[XS_V] = xe1 - om * s  # so that xe1h = v + omega s = xe1
        xs[XS_Z3] = xe1
        return xs

    def evaluate(t: float, z: np.ndarray) -> tuple[np.ndarray, float]:
        xs = pack(t, z)
        ref = np.ascontiguousarray(TRAJ.sample(t)[0])
        laws._observer_bsmc(LAW_IDS[law], ctl.cp, ctl.pp, ctl.centres, xs, 0.0, ref, est, work)
        return est.copy(), float(np.dot(z[2:], phi))

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        e, f2h = evaluate(t, z)
        ref = TRAJ.sample(t)[0]
        s = (z[1] - ref[1]) + lam * (z[0] - ref[0])
        lumped = f2h + xe1 if law == "ofnbsmc" else (xe1 if law == "dual-eso-bsmc" else 0.0)
        dw = gamma * s * phi - zeta * z[2:] if law == "ofnbsmc" else np.zeros(N_NODES)
        return np.concatenate([[z[1], x3h(t) + lumped], dw])

    z0 = np.concatenate([[0.05, 0.2], np.full(N_NODES, 0.1)])
    sol = solve_ivp(rhs, (0.0, 0.3), z0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    assert sol.success
    d = 1e-6
    for t in np.linspace(0.05, 0.29, 7):
        analytic = evaluate(t, sol.sol(t))[0][E_DX3D]
        fd = (
            evaluate(t + d, sol.sol(t + d))[0][E_X3D] - evaluate(t - d, sol.sol(t - d))[0][E_X3D]
        ) / (2 * d)
        assert analytic == pytest.approx(fd, rel=1e-5, abs=1e-3), t


def test_every_law_steps_through_the_common_interface() -> None:
    ref = np.array([0.01, 0.1, 0.0, 0.0])
    truth = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for law in LAW_IDS:
        ctl = Controller(defaults()["controller"] | {"law": law}, 0.8)
        u = ctl.step(0.0, 0.0, ref, truth if ctl.needs_truth else None)
        assert math.isfinite(u)
        est = ctl.estimates_dict()
        assert set(est) == set(ESTIMATE_NAMES)
        assert est["y_filt"] == 0.0
        if law == "ofnbsmc":
            assert est["w00"] == pytest.approx(0.1)
        ctl.reset()
        assert math.isnan(ctl.estimates_dict()["eps1"])


def test_model_bsc_refuses_to_run_without_the_true_state() -> None:
    ctl = Controller(defaults()["controller"] | {"law": "model-bsc"}, 0.8)
    with pytest.raises(ValueError, match="true state"):
        ctl.step(0.0, 0.0, np.zeros(4))


def test_pid_is_the_textbook_discrete_pid() -> None:
    c = defaults()["controller"] | {"law": "pid", "filter.cutoff_hz": 0.0}
    ctl = Controller(c, 0.8)
    h = c["period"]
    e_prev, integral = 0.02, 0.0  # first step: derivative term zero (bumpless)
    for k, y in enumerate([0.0, 0.001, 0.003]):
        yd = 0.02
        e = yd - y
        integral += h * e
        expected = 1000 * e + 1000 * integral + 0.01 * (e - e_prev) / h
        e_prev = e
        assert ctl.step(k * h, y, np.array([yd, 0, 0, 0])) == pytest.approx(expected, rel=1e-12)


def test_saturation_clips_and_observers_see_the_clipped_voltage() -> None:
    c = defaults()["controller"] | {
        "law": "eso-bsmc",
        "saturation.enabled": True,
        "saturation.voltage": 5.0,
    }
    ctl = Controller(c, 0.8)
    ref = np.array([0.5, 0.0, 0.0, 0.0])
    u = ctl.step(0.0, 0.0, ref)
    assert u == 5.0
    assert ctl.estimates_dict()["u_law"] < -5.0 or ctl.estimates_dict()["u_law"] > 5.0


def test_low_pass_filter_has_the_configured_cutoff() -> None:
    c = defaults()["controller"] | {"law": "pid", "filter.cutoff_hz": 50.0}
    ctl = Controller(c, 0.8)
    ctl.step(0.0, 0.0, np.zeros(4))
    n = int(round(1 / (2 * math.pi * 50.0) / c["period"]))  # one time constant
    for k in range(n):
        ctl.step(k * c["period"], 1.0, np.zeros(4))
    assert ctl.estimates_dict()["y_filt"] == pytest.approx(1 - math.exp(-1), abs=5e-3)
