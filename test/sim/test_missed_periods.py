"""Missed control periods in the offline engine (issue 12, ``run.miss_*``).

The reference is a step-by-step loop of the objects the ROS nodes use (``Plant``,
``Controller``, ``NoiseSource``) that misses the same ticks and catches up by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_control.core.errors import ConfigError
from ehs_control.core.laws import ESTIMATE_NAMES, Controller
from ehs_control.core.misses import miss_schedule
from ehs_control.core.params import LAW_NAMES, load_config
from ehs_control.core.trajectories import trajectory_from_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.noise import NoiseSource
from ehs_sim.core.plant import Plant


def _bursts(missed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first tick, length) of each run of True."""
    d = np.diff(np.concatenate([[0], missed.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return starts, ends - starts


def reference_loop(cfg, catch_up: str = "interpolate") -> dict[str, np.ndarray | float]:
    """The engine's closed loop with missed periods, stepped from Python.

    ``catch_up``: ``interpolate`` (what the engine does), ``hold`` (the missed periods see the
    angle of the last period that ran), both advancing the observers as
    ``controller.catch_up.observer_input`` says; ``node-before`` (the ROS node before issue 12: the
    newest angle held and the law's own u fed to the observers).
    """
    plant = Plant(cfg["plant"])
    h = plant.period
    traj = trajectory_from_config(cfg["trajectory"])
    ctl = Controller(cfg["controller"], traj.peak_speed())
    held = cfg["controller"]["catch_up.observer_input"] == "held"
    n = int(round(cfg["run"]["duration"] / h)) + 1
    p, r = cfg["plant"], cfg["run"]
    noise = NoiseSource(
        p["noise.enabled"], p["noise.power"], p["noise.sample_time"], p["noise.seed"], h, n
    ).values
    missed = miss_schedule(n, r["miss_rate"], r["miss_burst"], r["miss_seed"])
    refs = traj.sample(np.arange(n) * h)
    u_rec, y_rec, phi = np.zeros(n), np.zeros(n), np.full(n, np.nan)
    est = np.full((n, ctl.estimates.size), np.nan)
    u, y_prev, m = 0.0, 0.0, 0
    for k in range(n):
        y = plant.x[0] + noise[k]
        truth = plant.truth()
        if missed[k]:
            m += 1
        else:
            for j in range(m):
                i = k - m + j
                if catch_up == "interpolate":
                    yj = y_prev + (j + 1.0) / (m + 1.0) * (y - y_prev)
                elif catch_up == "hold":
                    yj = y_prev
                else:
                    ctl.step(0.0, y, refs[i], truth)
                    est[i] = ctl.estimates
                    continue
                if held:  # the observers advance with the voltage the pump held
                    ctl.missed_step(0.0, yj, refs[i], u, truth)
                else:  # the law's own (controller.catch_up.observer_input = law)
                    ctl.step(0.0, yj, refs[i], truth)
                est[i] = ctl.estimates
            m = 0
            u = ctl.step(0.0, y, refs[k], truth)
            est[k] = ctl.estimates
            y_prev = y
        u_rec[k], y_rec[k], phi[k] = u, y, plant.x[0]
        try:
            plant.step(u)
        except FloatingPointError:  # left its range: the loop went unstable
            return {"rmse_deg": math.inf}
    e = phi - refs[:, 0]
    rmse = float(np.degrees(np.sqrt(np.mean(e**2))))
    return {"u": u_rec, "y": y_rec, "est": est, "missed": missed, "rmse_deg": rmse}


@pytest.mark.parametrize("policy", ["law", "held"])
@pytest.mark.parametrize("law", LAW_NAMES)
def test_the_engine_misses_and_catches_up_like_a_step_by_step_loop(law: str, policy: str) -> None:
    cfg = load_config(
        [],
        [
            f"controller.law={law}",
            f"controller.catch_up.observer_input={policy}",
            "run.duration=0.3",
            "plant.noise.power=1e-14",
            "run.miss_rate=0.2",
            "run.miss_burst=3",
            "run.miss_seed=5",
        ],
    )
    run = simulate(cfg)
    ref = reference_loop(cfg)
    assert run.missed.sum() > 100  # some 150 periods in 20-odd % of bursts
    np.testing.assert_array_equal(run.missed, ref["missed"])
    np.testing.assert_array_equal(run.y_meas, ref["y"])
    np.testing.assert_array_equal(run.u, ref["u"])
    np.testing.assert_array_equal(run.est, ref["est"])  # missed ticks: their missed-step read-out
    assert run.metrics()["missed_periods"] == int(ref["missed"].sum())


def test_miss_rate_zero_is_the_default_run_bit_for_bit() -> None:
    base = ["controller.law=ofnbsmc", "run.duration=0.5"]
    a = simulate(load_config([], base))
    b = simulate(load_config([], [*base, "run.miss_rate=0", "run.miss_burst=9", "run.miss_seed=4"]))
    for name in ("x", "y_meas", "u", "est"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert not b.missed.any() and b.missed.size == b.t.size
    assert a.metrics()["missed_periods"] == b.metrics()["missed_periods"] == 0


@pytest.mark.parametrize(("rate", "burst"), [(0.05, 1), (0.01, 20), (0.3, 2), (0.45, 1)])
def test_the_schedule_misses_the_configured_fraction_in_bursts_of_the_configured_length(
    rate: float, burst: int
) -> None:
    n = 10_000_000
    missed = miss_schedule(n, rate, burst, seed=11)
    starts, lengths = _bursts(missed)
    assert not missed[0]
    # every burst has the configured length (one cut by the end of the run may be shorter)
    assert np.all(lengths[:-1] == burst) and 1 <= lengths[-1] <= burst
    assert np.all(np.diff(starts) > burst)  # at least one period runs between two bursts
    assert missed.mean() == pytest.approx(rate, rel=0.05)  # 5000 events or more: 3.5 sigma
    np.testing.assert_array_equal(missed, miss_schedule(n, rate, burst, seed=11))
    assert not np.array_equal(missed, miss_schedule(n, rate, burst, seed=12))


def test_the_engine_holds_the_voltage_over_each_burst() -> None:
    cfg = load_config(
        [],
        [
            "controller.law=ofnbsmc",
            "run.duration=3",
            "run.miss_rate=0.01",
            "run.miss_burst=20",
            "run.miss_seed=2",
        ],
    )
    run = simulate(cfg)
    starts, lengths = _bursts(run.missed)
    assert starts.size > 5 and starts[0] > 0
    assert np.all(lengths[:-1] == 20)
    assert run.missed.mean() == pytest.approx(0.01, rel=0.5)  # about 15 events in 3 s
    for s, n in zip(starts, lengths, strict=True):
        np.testing.assert_array_equal(run.u[s : s + n], run.u[s - 1])  # the pump held u
        if s + n < run.u.size:  # the first period after the burst runs the law again
            assert run.u[s + n] != run.u[s - 1]
    # what the law wanted during the misses was not what the pump held
    law_u = run.est[run.missed, ESTIMATE_NAMES.index("u_law")]
    assert np.mean(np.abs(law_u - run.u[run.missed])) > 1.0
    assert run.metrics()["missed_periods"] == int(run.missed.sum())


def test_a_miss_rate_no_schedule_can_reach_is_refused() -> None:
    cfg = load_config([], ["run.duration=0.1", "run.miss_rate=0.6", "run.miss_burst=1"])
    with pytest.raises(ConfigError, match="miss_burst"):
        simulate(cfg)
    with pytest.raises(ConfigError, match="miss_rate"):
        load_config([], ["run.miss_rate=1.0"])
    with pytest.raises(ConfigError, match="miss_burst"):
        load_config([], ["run.miss_burst=0"])


# C4 on the paper's two trajectories (T = 4 s and 2 s), over the paper's 20 s: both switches
# (leakage at 6 s, load at 12 s) happen with periods being missed.
_CLEAN: dict[str, float] = {}


def _c4(trajectory: str, *extra: str) -> dict:
    cfg = load_config([], ["controller.law=ofnbsmc", f"trajectory.kind={trajectory}", *extra])
    return simulate(cfg).metrics()


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["low", "high"])
@pytest.mark.parametrize(
    "misses",
    [("run.miss_rate=0.05",), ("run.miss_rate=0.01", "run.miss_burst=20")],
    ids=["5pc-single", "1pc-bursts-of-20"],
)
def test_c4_stays_stable_and_tracks_with_missed_periods(
    trajectory: str, misses: tuple[str, ...]
) -> None:
    if trajectory not in _CLEAN:
        clean = _c4(trajectory)
        assert clean["stable"] and clean["missed_periods"] == 0
        _CLEAN[trajectory] = clean["rmse_deg"]
    m = _c4(trajectory, *misses)
    rate = float(misses[0].split("=")[1])
    print(
        f"C4 {trajectory} {' '.join(misses)}: RMSE {m['rmse_deg']:.4f} deg "
        f"(clean {_CLEAN[trajectory]:.4f}), {m['missed_periods']} missed periods, "
        f"max |u| {m['max_abs_u_v']:.0f} V"
    )
    assert m["stable"] and m["finite"]
    assert m["missed_periods"] == pytest.approx(rate * 200_001, rel=0.25)
    assert m["rmse_deg"] < 2.0 * _CLEAN[trajectory]


@pytest.mark.parametrize("trajectory", ["low", "high"])
def test_interpolated_catch_up_is_no_worse_than_holding_the_old_angle(trajectory: str) -> None:
    cfg = load_config(
        [],
        [
            "controller.law=ofnbsmc",
            f"trajectory.kind={trajectory}",
            "run.duration=4",
            "run.miss_rate=0.01",
            "run.miss_burst=20",
        ],
    )
    clean = simulate(load_config([], ["controller.law=ofnbsmc", f"trajectory.kind={trajectory}",
                                      "run.duration=4"])).metrics()["rmse_deg"]  # fmt: skip
    got = {how: reference_loop(cfg, how)["rmse_deg"] for how in ("interpolate", "hold")}
    engine = simulate(cfg).metrics()["rmse_deg"]
    print(
        f"C4 {trajectory}, 4 s, 1 % missed in bursts of 20: RMSE clean {clean:.4f} deg, "
        f"interpolated {got['interpolate']:.4f} (engine {engine:.4f}), "
        f"held old angle {got['hold']:.4f}"
    )
    assert got["interpolate"] == pytest.approx(engine, rel=1e-12)
    assert got["interpolate"] < 1.2 * clean
    assert got["interpolate"] <= got["hold"]
