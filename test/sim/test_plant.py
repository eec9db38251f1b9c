"""The plant integrator against scipy's stiff Radau solver, and its physical bookkeeping."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.plant import Plant
from ehs_sim.core.reference_ode import plant_ode

LEAK, LOAD = 0.6, 1.3


def _profile() -> tuple[np.ndarray, np.ndarray]:
    """A 200 Hz staircase of sines and a square wave: several reversals and a sticking phase."""
    tp = np.arange(0.0, 2.0, 0.005)
    up = (
        20 * np.sin(2 * np.pi * 1.5 * tp)
        + 8 * np.sin(2 * np.pi * 4.1 * tp + 0.3)
        + 3 * np.sign(np.sin(2 * np.pi * 0.7 * tp))
    )
    return tp, up


def _config(*extra: str):
    return load_config(
        [],
        [
            "run.duration=2.0",
            f"plant.scenario.leak_start={LEAK}",
            f"plant.scenario.load_start={LOAD}",
            "plant.noise.enabled=false",
            *extra,
        ],
    )


def _radau(cfg, tp, up, t_eval, leak=LEAK, load=LOAD, x0=None):
    """Reference: Radau at rtol 1e-10 over every interval on which u, Ct and tau are constant,
    from ``x0`` (default: rest) at t = 0.

    The right-hand side is :func:`ehs_sim.core.reference_ode.plant_ode`: written out again from
    the spec, no code shared with the kernels.
    """
    p = cfg["plant"]
    f, _ = plant_ode(p)

    bounds = np.unique(np.round(np.concatenate([tp, [leak, load, t_eval[-1]]]), 10))
    bounds = bounds[bounds <= t_eval[-1] + 1e-12]
    x = np.zeros(4) if x0 is None else np.array(x0, dtype=float)
    out = np.empty(t_eval.size)
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        u = up[np.searchsorted(tp, lo + 1e-12, side="right") - 1]
        ct = p["leak_coefficient"] if lo >= leak - 1e-12 else 0.0
        tl = p["load_torque"] if lo >= load - 1e-12 else 0.0
        sel = (t_eval >= lo - 1e-12) & (t_eval < hi - 1e-12)
        sol = solve_ivp(
            f,
            (lo, hi),
            x,
            method="Radau",
            rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-3, 1e-3],
            args=(u, ct, tl),
            t_eval=np.concatenate([t_eval[sel], [hi]]),
        )
        assert sol.success
        out[sel] = sol.y[0, :-1]
        x = sol.y[:, -1]
    out[t_eval >= bounds[-1] - 1e-12] = x[0]
    return out


def test_open_loop_angle_matches_radau_through_reversals_leakage_and_load() -> None:
    cfg = _config()
    tp, up = _profile()
    run = simulate(cfg, voltage_profile=(tp, up))
    w = run.x[:, 1]
    assert np.count_nonzero(np.diff(np.sign(w)) != 0) >= 3  # the test does cross w = 0
    ref = _radau(cfg, tp, up, run.t)
    err = np.max(np.abs(run.x[:, 0] - ref))
    assert err < 1e-8, f"max angle difference {err:.3g} rad"  # the README: 1.8e-9 measured


@pytest.mark.parametrize("method", ["rodas3", "sdirk3"])
def test_error_control_keeps_a_staircase_with_reversals_far_below_1e_7_rad(method: str) -> None:
    """Held-out: a 770 Hz staircase of random levels (+-25 V, 1 s, leakage and load switched
    on): a reversal or a sticking phase in most steps. With error control (the default) the
    angle stays within 1e-8 rad of Radau with either integrator; sdirk3 with its fixed 2
    substeps alone is 6.5e-8 off, rodas3 without its friction-knee condition
    (``ehs_sim.core.rodas.KAPPA`` = inf, K4 alone) 3.6e-8."""
    tp = np.arange(0.0, 1.0, 0.0013)
    up = np.random.default_rng(2).uniform(-25.0, 25.0, tp.size)
    extra = (
        "run.duration=1.0",
        "plant.scenario.leak_start=0.3",
        "plant.scenario.load_start=0.6",
        f"plant.integrator.method={method}",
    )
    cfg = _config(*extra)
    run = simulate(cfg, voltage_profile=(tp, up))
    assert np.count_nonzero(np.diff(np.sign(run.x[:, 1])) != 0) >= 100
    ref = _radau(cfg, tp, up, run.t, leak=0.3, load=0.6)
    err = np.max(np.abs(run.x[:, 0] - ref))
    assert err < 1e-8, f"max angle difference {err:.3g} rad"
    if method == "sdirk3":
        fixed = simulate(_config(*extra, "plant.integrator.error_tol=0"), voltage_profile=(tp, up))
        err_fixed = np.max(np.abs(fixed.x[:, 0] - ref))
        assert err_fixed > 2e-8, f"without error control only {err_fixed:.3g} rad: no teeth"


def _chirp(duration: float) -> tuple[np.ndarray, np.ndarray]:
    """20 V, 0.5 -> 80 Hz linear sweep over 1 s, one row per control tick (held-out)."""
    tp = np.arange(0.0, duration, 1e-4)
    return tp, 20.0 * np.sin(2 * np.pi * (0.5 * tp + 0.5 * 79.5 * tp * tp))


def test_rodas3_follows_radau_on_a_chirp_through_a_breakaway_under_load() -> None:
    """Held-out chirp (the input changes every period) with leakage on and the 20 N m load
    switched on at 0.3 s while the actuator sticks: reversals and a breakaway under load."""
    tp, up = _chirp(0.45)
    cfg = _config(
        "run.duration=0.45", "plant.scenario.leak_start=0", "plant.scenario.load_start=0.3"
    )
    run = simulate(cfg, voltage_profile=(tp, up))
    assert np.count_nonzero(np.diff(np.sign(run.x[:, 1])) != 0) >= 3
    ref = _radau(cfg, tp, up, run.t, leak=0.0, load=0.3)
    err = np.max(np.abs(run.x[:, 0] - ref))
    assert err < 1e-8, f"max angle difference {err:.3g} rad"


def test_rodas3_follows_radau_on_a_recorded_c4_command_through_a_reversal() -> None:
    """The command of a C4 closed loop (high-frequency sine, leakage on), replayed open loop
    from the state recorded 0.1 s before a velocity reversal, 0.2 s long."""
    closed = simulate(
        load_config([], ["trajectory.kind=high", "run.duration=7.6", "plant.noise.enabled=true"])
    )
    w = closed.x[60_000:, 1]
    k = 60_000 + int(np.flatnonzero(np.diff(np.sign(w)) != 0)[0])
    lo, n = k - 1000, 2000
    x0 = closed.x[lo]
    names = ("angle", "velocity", "p1", "p2")
    cfg = _config(
        "run.duration=0.2",
        "plant.scenario.leak_start=0",
        "plant.scenario.load_start=1.0",
        *(f"plant.initial.{name}={v!r}" for name, v in zip(names, x0.tolist(), strict=True)),
    )
    tp, up = np.arange(n) * 1e-4, closed.u[lo : lo + n]
    run = simulate(cfg, voltage_profile=(tp, up))
    assert np.count_nonzero(np.diff(np.sign(run.x[:, 1])) != 0) >= 1
    ref = _radau(cfg, tp, up, run.t, leak=0.0, load=1.0, x0=x0)
    err = np.max(np.abs(run.x[:, 0] - ref))
    assert err < 1e-8, f"max angle difference {err:.3g} rad"


def test_rodas3_refuses_a_zero_tolerance() -> None:
    from ehs_control.core.errors import ConfigError

    with pytest.raises(ConfigError, match="plant.integrator.error_tol must be > 0"):
        Plant(_config("plant.integrator.error_tol=0")["plant"])


def test_coarse_explicit_like_steps_would_fail_the_same_check() -> None:
    """The check has teeth: a single substep without the stiff-zone refinement is far off."""
    import ehs_sim.core.plant as plant_mod

    cfg = _config("plant.integrator.substeps=1", "plant.integrator.method=sdirk3")
    tp, up = _profile()
    x = np.zeros(4)
    p = Plant(cfg["plant"])
    work, jac = np.zeros((plant_mod.WORK_ROWS, 4)), np.zeros((4, 4))
    refined = simulate(cfg, voltage_profile=(tp, up)).x[:, 0]
    coarse = []
    for k in range(refined.size):
        coarse.append(x[0])
        u = up[np.searchsorted(tp, k * 1e-4 + 1e-12, side="right") - 1]
        ct, tau = p.scenario.at_tick(k)
        plant_mod._sdirk_steps(x, u, ct, tau, p.pp, 1e-4, 1, 1e-10, work, jac)  # no control
    assert np.max(np.abs(np.array(coarse) - refined)) > 1e-6


def test_plant_object_steps_like_the_engine() -> None:
    cfg = _config()
    tp, up = _profile()
    run = simulate(cfg, voltage_profile=(tp, up))
    plant = Plant(cfg["plant"])
    for k in range(5000):
        assert plant.x[0] == run.x[k, 0]
        plant.step(run.u[k])


def test_angle_limit_must_keep_chamber_volumes_positive() -> None:
    from ehs_control.core.errors import ConfigError

    with pytest.raises(ConfigError, match="min\\(V01, V02\\)/A"):
        Plant(_config("plant.limits.angle=1.3")["plant"])
