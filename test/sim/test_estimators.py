"""C4's estimators against the plant's truth (issue 13, docs/eso-study.md), short closed-loop runs.

Definitions (spec eq. 5, from the plant's parameters): dx2 = f2 + x3 + d2 with the friction
acceleration f2 = -(b1 w + b2 tanh(kc w)) / J, the mismatched disturbance
d2 = -(tau_load(t) + 0.5 M g L sin(phi)) / J and x3 = A (P1 - P2) / J, all in rad/s^2.

Bounds are the values measured by ``bench/eso_study.py`` on these runs with a margin. The default
``eso.f2h_mode = omit``: ESO-1's x3h estimates the whole velocity-channel acceleration
x3 + f2 + d2 (the pressure term cannot be told from friction and load with y and u alone, see
docs/eso-study.md); the network and the disturbance observer cancel each other instead of
splitting it into f2 and d2. The other modes: stable, and the weight box holds.
"""

from __future__ import annotations

import numpy as np
import pytest

from ehs_control.core.laws import ESTIMATE_NAMES
from ehs_control.core.model import PP_B1, PP_B2, PP_G, PP_J, PP_KC, PP_L, PP_M
from ehs_control.core.params import load_config
from ehs_sim.core.engine import RunResult, simulate
from ehs_sim.core.plant import Plant

T_START = 1.0  # statistics after the start-up transient [s]


def _run(traj: str, *overrides: str, duration: float = 4.0) -> RunResult:
    cfg = load_config(
        [],
        [
            "controller.law=ofnbsmc",
            f"trajectory.kind={traj}",
            f"run.duration={duration}",
            "plant.noise.power=1e-15",
            *overrides,
        ],
    )
    return simulate(cfg)


def _truth(r: RunResult) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """(mask t >= T_START, estimates by name, f2, d2) of a run, truth on the masked ticks."""
    pp = Plant(r.config["plant"]).pp
    m = r.t >= T_START
    phi, w = r.x[m, 0], r.x[m, 1]
    f2 = -(pp[PP_B1] * w + pp[PP_B2] * np.tanh(pp[PP_KC] * w)) / pp[PP_J]
    d2 = -(r.tau_load[m] + 0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * np.sin(phi)) / pp[PP_J]
    est = {n: r.est[m, i] for i, n in enumerate(ESTIMATE_NAMES)}
    return m, est, f2, d2


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a)))


@pytest.fixture(scope="module", params=["low", "high"])
def omit_run(request: pytest.FixtureRequest) -> RunResult:
    return _run(request.param)


def test_omit_x3h_estimates_the_whole_velocity_channel_acceleration(omit_run: RunResult) -> None:
    """x3h ~ x3 + f2 + d2 to a few rad/s^2 (peak |f2| ~ 90-130 rad/s^2), not x3 alone.

    Measured (4 s, noise 1e-15): rms(x3h - (x3 + f2 + d2)) = 1.55 (low) / 3.07 (high) rad/s^2,
    rms(x3h - x3) / rms(f2 + d2) = 1.00 / 1.00."""
    m, est, f2, d2 = _truth(omit_run)
    x3 = omit_run.x3[m]
    acc = x3 + f2 + d2
    assert omit_run.stopped_early is None
    assert _rms(est["x3h"] - acc) < 6.0
    assert _rms(est["x3h"] - x3) > 0.9 * _rms(f2 + d2)  # what x3h absorbs is all of f2 + d2


def test_omit_network_and_do_cancel_instead_of_splitting_friction_and_load(
    omit_run: RunResult,
) -> None:
    """The known limitation (issue 13 item 1): xe1h ~ -f2h, and f2h + xe1h is unrelated to
    f2 + d2. If this starts failing, the estimators may have started to estimate: update
    docs/eso-study.md and these bounds. Measured (4 s): corr(f2h + xe1h, f2 + d2) = 0.20 / 0.01,
    corr(f2h, -xe1h) = 0.91 / 0.77, rms(f2h + xe1h) / rms(f2 + d2) = 0.017 / 0.030."""
    _, est, f2, d2 = _truth(omit_run)
    total = est["f2h"] + est["xe1h"]
    assert abs(np.corrcoef(total, f2 + d2)[0, 1]) < 0.4
    assert np.corrcoef(est["f2h"], -est["xe1h"])[0, 1] > 0.5
    assert _rms(total) < 0.1 * _rms(f2 + d2)


@pytest.mark.parametrize("mode", ["explicit", "zoh", "shifted"])
def test_f2h_in_the_eso_with_a_weight_box_is_stable_and_the_box_holds(mode: str) -> None:
    """Measured (4 s, high): RMSE 0.080 (explicit), 0.103 (zoh), 0.090 (shifted) deg."""
    r = _run("high", f"controller.eso.f2h_mode={mode}", "controller.rbf.weight_bound=20")
    _, est, _, _ = _truth(r)
    weights = np.column_stack([est[f"w{j:02d}"] for j in range(21)])
    assert r.stopped_early is None
    assert np.max(np.abs(weights)) <= 20.0
    assert r.metrics()["rmse_deg"] < 0.2


def test_shifted_mode_makes_u_independent_of_the_network() -> None:
    """In ``shifted`` f2h cancels from eps3 and dx3d: no adaptation gives the same voltages."""
    a = _run("low", "controller.eso.f2h_mode=shifted", duration=1.0)
    b = _run("low", "controller.eso.f2h_mode=shifted", "controller.rbf.gamma=0", duration=1.0)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-6, atol=1e-6)
