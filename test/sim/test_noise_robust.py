"""Robust by default (issue 13, item 3): every law's default stays in range with a sane voltage
at a 16-bit-class noise (1e-13 rad^2 s), and C4 also at 1e-12.

Measured over 20 s (README, "Noise"): the largest |u| of any default law at 1e-13 and 1e-12 on
either trajectory is 593 V (C4's start-up at T = 2 s); C4 without the weight box reached
1.1e5 V at 1e-12 (T = 4 s). The bound below, 1000 V, leaves ~1.7x margin.
"""

from __future__ import annotations

import pytest

from ehs_control.core.params import LAW_NAMES, load_config
from ehs_sim.core.engine import simulate

U_BOUND_V = 1000.0


@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_law_default_is_stable_at_noise_1e_13(law: str) -> None:
    cfg = load_config(
        [],
        [f"controller.law={law}", "trajectory.kind=high", "run.duration=4",
         "plant.noise.power=1e-13"],
    )  # fmt: skip
    m = simulate(cfg).metrics()
    assert m["stable"], m["stopped_early"]
    assert m["max_abs_u_v"] < U_BOUND_V
    assert m["rmse_deg"] < 8.0  # C1 ~6.8 deg at T = 2 s, the others < 0.7


@pytest.mark.parametrize("trajectory", ["low", "high"])
def test_c4_default_is_stable_with_a_sane_voltage_at_noise_1e_12(trajectory: str) -> None:
    cfg = load_config(
        [],
        ["controller.law=ofnbsmc", f"trajectory.kind={trajectory}", "run.duration=6",
         "plant.noise.power=1e-12"],
    )  # fmt: skip
    assert cfg["controller"]["rbf.weight_bound"] == 30.0
    m = simulate(cfg).metrics()
    assert m["stable"], m["stopped_early"]
    assert m["max_abs_u_v"] < U_BOUND_V
    assert m["rmse_deg"] < 0.5  # 20 s: 0.19 (low) / 0.26 (high) deg
