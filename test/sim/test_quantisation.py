"""Encoder quantisation (``plant.noise.quantisation_bits``): the function against a hand
computation, and the offline engine and the ``sim`` driver (the ROS path) applying it alike."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.core.noise import quantisation_step, quantise
from ehs_sim.drivers.sim import SimDriver


def test_quantise_against_a_hand_computation() -> None:
    step = 2 * math.pi / 65536  # 16 bits over one turn
    assert quantisation_step(16) == pytest.approx(9.587379924285257e-5, rel=1e-15)
    assert step == pytest.approx(9.587e-5, rel=1e-4)
    assert quantise(0.0, 16) == 0.0
    assert quantise(1.0e-4, 16) == pytest.approx(step, rel=1e-15)  # 1.043 steps -> 1
    assert quantise(1.4e-4, 16) == pytest.approx(step, rel=1e-15)  # 1.460 steps -> 1
    assert quantise(1.5e-4, 16) == pytest.approx(2 * step, rel=1e-15)  # 1.565 steps -> 2
    assert quantise(-1.0e-4, 16) == pytest.approx(-step, rel=1e-15)
    assert quantise(0.5236, 16) == pytest.approx(5461 * step, rel=1e-15)  # 30 deg: 5461.3 steps
    assert quantise(0.5236, 12) == pytest.approx(341 * 2 * math.pi / 4096, rel=1e-15)
    assert quantise(0.123456789, 0) == 0.123456789  # off: unchanged


@pytest.mark.parametrize("noise", [False, True], ids=["noise-off", "noise-on"])
def test_engine_and_sim_driver_measure_only_multiples_of_the_step(noise: bool) -> None:
    cfg = load_config(
        [],
        ["run.duration=0.5", "plant.noise.quantisation_bits=12", "plant.noise.power=1e-12",
         f"plant.noise.enabled={str(noise).lower()}", "controller.law=pid"],
    )  # fmt: skip
    run = simulate(cfg)
    step = 2 * math.pi / 4096
    n = run.y_meas / step
    np.testing.assert_allclose(n, np.round(n), rtol=0, atol=1e-9)  # integers up to rounding
    assert np.unique(n).size > 10  # the angle moved across many steps
    assert np.max(np.abs(run.y_meas - run.x[:, 0])) <= (0.5 * step if not noise else 1.0)
    # the ROS path: the sim driver, fed the engine's voltages, measures the same angles
    drv = SimDriver(cfg.as_dict())
    for k in range(run.t.size):
        assert drv.read(k, 0) == run.y_meas[k], f"tick {k}"
        drv.write(float(run.u[k]), k, 0)


def test_quantisation_off_changes_nothing() -> None:
    base = ["run.duration=0.2", "plant.noise.power=1e-14"]
    a = simulate(load_config([], base))
    b = simulate(load_config([], [*base, "plant.noise.quantisation_bits=0"]))
    np.testing.assert_array_equal(a.y_meas, b.y_meas)
    np.testing.assert_array_equal(a.u, b.u)


@pytest.mark.parametrize(("bits", "rmse"), [(12, 0.10653), (16, 0.023910)])
def test_c4_closed_loop_through_a_quantised_encoder(bits: int, rmse: float) -> None:
    """C4 on the low trajectory for 3 s, noise off, the angle read through a ``bits``-bit
    encoder: valid, and its RMSE [deg] within 10 % of the value measured at commit 97e5d21
    (unquantised: 0.0190 deg; a 12-bit step of 1.5e-3 rad costs 5.6x, a 16-bit one 1.26x)."""
    base = ["run.duration=3", "controller.law=ofnbsmc", "plant.noise.enabled=false"]
    m = simulate(load_config([], [*base, f"plant.noise.quantisation_bits={bits}"])).metrics()
    assert m["valid"], m["verdict_reasons"]
    assert 0.9 * rmse <= m["rmse_deg"] <= 1.1 * rmse
    clean = simulate(load_config([], base)).metrics()["rmse_deg"]
    assert m["rmse_deg"] > 1.15 * clean  # the encoder is what changed the run
