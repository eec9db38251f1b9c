"""Closed-loop engine: parity with the object API the ROS nodes use, and every law stable."""

import numpy as np
import pytest

from ehs_control.core.laws import Controller
from ehs_control.core.params import LAW_NAMES, load_config
from ehs_control.core.trajectories import trajectory_from_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.noise import NoiseSource
from ehs_sim.core.plant import Plant


@pytest.mark.parametrize("law", LAW_NAMES)
def test_engine_equals_a_step_by_step_loop_of_the_node_objects(law: str) -> None:
    """The compiled loop and Plant/Controller/NoiseSource stepped from Python agree bit for bit."""
    cfg = load_config(
        [],
        [
            f"controller.law={law}",
            "run.duration=0.3",
            "plant.noise.seed=7",
            "plant.noise.power=1e-14",
        ],
    )
    run = simulate(cfg)
    plant = Plant(cfg["plant"])
    traj = trajectory_from_config(cfg["trajectory"])
    ctl = Controller(cfg["controller"], traj.peak_speed())
    p = cfg["plant"]
    noise = NoiseSource(
        p["noise.enabled"],
        p["noise.power"],
        p["noise.sample_time"],
        p["noise.seed"],
        plant.period,
        run.t.size,
    )
    for k in range(run.t.size):
        y = plant.x[0] + noise.at_tick(k)
        u = ctl.step(plant.time, y, traj.sample(plant.time)[0], plant.truth())
        assert y == run.y_meas[k]
        assert u == run.u[k], f"tick {k}"
        np.testing.assert_array_equal(ctl.estimates, run.est[k])
        plant.step(u)


#: (RMSE [deg], S3 max |e1| [deg]) of each law's 20 s run, noise off and on alike (they differ
#: by < 1 %), measured at commit 97e5d21 (test/sim/data/reproduction_golden.json); a run
#: must land within BAND of both
MEASURED = {
    ("pid", "low"): (4.0847, 9.4012),
    ("pid", "high"): (6.8360, 14.2896),
    ("eso-bsmc", "low"): (0.34082, 0.89413),
    ("eso-bsmc", "high"): (0.66998, 1.27562),
    ("dual-eso-bsmc", "low"): (0.11740, 0.32942),
    ("dual-eso-bsmc", "high"): (0.22958, 0.49975),
    ("ofnbsmc", "low"): (0.05930, 0.23660),
    ("ofnbsmc", "high"): (0.14745, 0.37129),
    ("model-bsc", "low"): (0.02108, 0.01298),
    ("model-bsc", "high"): (0.04230, 0.01427),
}
BAND = (0.9, 1.1)


@pytest.mark.slow
@pytest.mark.parametrize("noise", ["noise-off", "noise-on"])
@pytest.mark.parametrize("trajectory", ["low", "high"])
@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_law_is_stable_over_the_three_scenarios(
    law: str, trajectory: str, noise: str, reproduction: dict
) -> None:
    """Each law's full 20 s run (the session's reproduction, conftest.py) is valid, stable,
    and within 10 % of its measured RMSE and S3 peak error."""
    m = reproduction["runs"][f"{noise}/{trajectory}/{law}"]
    assert m["stable"] and m["finite"] and m["valid"], m["verdict_reasons"]
    rmse, peak = MEASURED[(law, trajectory)]
    lo, hi = BAND
    assert lo * rmse <= m["rmse_deg"] <= hi * rmse
    assert lo * peak <= m["scenarios"]["S3"]["max_abs_e1_deg"] <= hi * peak


def test_an_unstable_loop_is_stopped_and_reported() -> None:
    cfg = load_config([], ["controller.law=pid", "controller.pid.kp=1e7", "run.duration=3"])
    run = simulate(cfg)
    assert run.stopped_early is not None and "unstable" in run.stopped_early
    assert run.t[-1] < 3.0
    assert run.metrics()["stable"] is False


def test_voltage_profile_is_held_between_rows() -> None:
    cfg = load_config([], ["run.duration=0.01", "plant.noise.enabled=false"])
    run = simulate(cfg, voltage_profile=(np.array([0.0, 0.0042]), np.array([1.0, -2.0])))
    assert run.law == "open-loop"
    np.testing.assert_array_equal(run.u[:42], 1.0)
    np.testing.assert_array_equal(run.u[42:], -2.0)


def test_noise_has_the_configured_variance_and_is_reproducible() -> None:
    a = NoiseSource(True, 1e-13, 1e-4, 3, 1e-4, 400_000).values
    b = NoiseSource(True, 1e-13, 1e-4, 3, 1e-4, 400_000).values
    np.testing.assert_array_equal(a, b)
    assert np.var(a) == pytest.approx(1e-13 / 1e-4, rel=0.01)
    held = NoiseSource(True, 1e-13, 5e-4, 3, 1e-4, 1000).values
    assert np.all(held[:5] == held[0]) and held[5] != held[0]
    assert not NoiseSource(False, 1e-13, 1e-4, 3, 1e-4, 10).values.any()


def test_scenario_windows_a_short_run_never_reaches_are_empty() -> None:
    m = simulate(load_config([], ["run.duration=3", "plant.noise.enabled=false"])).metrics()
    assert m["scenarios"]["S1"]["max_abs_e1_deg"] > 0
    assert m["scenarios"]["S2"]["max_abs_e1_deg"] is None
    assert m["scenarios"]["S3"]["max_abs_e1_deg"] is None


@pytest.mark.parametrize("extra", [[], ["run.miss_rate=0.01", "run.miss_burst=20"]])
def test_a_streamed_run_hands_over_exactly_the_kept_record(extra) -> None:
    """simulate(keep=False, sink=...) holds one chunk: what its sink receives, chunk after
    chunk, is the full-rate record of keep=True bit for bit (missed periods' read-outs too,
    which a catch-up fills in later), and its metrics are the same."""
    cfg = load_config(
        [], ["controller.law=ofnbsmc", "run.duration=1.3", "plant.noise.power=1e-14", *extra]
    )
    full = simulate(cfg)
    parts = []

    def keep_copy(r) -> None:  # noqa: ANN001  (the chunk is a view, valid during the call)
        parts.append((r.k0, {k: v.copy() for k, v in r.columns().items()}))

    lean = simulate(cfg, keep=False, sink=keep_copy)
    assert lean.t.size == 0 and len(parts) >= 3
    assert [k0 for k0, _ in parts][1] > 0
    got = {k: np.concatenate([c[k] for _, c in parts]) for k in parts[0][1]}
    for name, col in full.columns().items():
        assert np.array_equal(col, got[name], equal_nan=True), name
    m_full, m_lean = full.metrics(), lean.metrics()
    m_full.pop("wall_time_s"), m_lean.pop("wall_time_s")
    assert m_full == m_lean


def _at_rate(law: str, trajectory: str, period: float, duration: float, **extra: object):
    cfg = load_config(
        overrides=[
            f"controller.law={law}",
            f"trajectory.kind={trajectory}",
            f"plant.period={period}",
            f"controller.period={period}",
            f"run.duration={duration}",
            *(f"{k}={v}" for k, v in extra.items()),
        ]
    )
    return simulate(cfg, keep=False).metrics()


def test_c4_at_1_khz_tracks_at_a_fraction_of_pids_error() -> None:
    """Issue 27's bus rate: at 1 kHz (the default discretisation resolves to exact) C4 is
    stable on both trajectories with noise on through the leakage and the load switches, with
    a sane voltage, and its RMSE is below 0.1x PID's at the same rate (measured: 0.062 deg
    against 4.08 low, 0.18 high over 20 s). The paper's Euler form diverges there."""
    pid = _at_rate("pid", "low", 1e-3, 14.0)
    c4 = {}
    for trajectory, bound in (("low", 0.08), ("high", 0.23)):
        c4[trajectory] = m = _at_rate("ofnbsmc", trajectory, 1e-3, 14.0)
        assert m["stable"], m["stopped_early"]
        assert m["rmse_deg"] < bound
        assert m["max_abs_u_v"] < 600.0
    assert c4["low"]["rmse_deg"] < 0.1 * pid["rmse_deg"]
    euler = _at_rate("ofnbsmc", "low", 1e-3, 1.0, **{"controller.discretisation": "euler"})
    assert not euler["stable"]
