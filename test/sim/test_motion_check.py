"""The actuator side's sensor plausibility (``MotionCheck``) never trips on the paper's runs.

The reproduction's runs (every law, both trajectories, noise off and on; S1-S3: leakage from
6 s, the 20 N m load from 12 s) through the check at the defaults, as the lockstep ``sim``
driver feeds it (the offline engine's ticks are that driver's, bit for bit): 0 trips. Measured
worst case: 92 % of the bound, at the load step (C4).
"""

from __future__ import annotations

import numpy as np
import pytest

from ehs_control.core.params import load_config
from ehs_control.core.safety import MotionCheck
from ehs_sim.core.engine import simulate

LAWS = ("model-bsc", "pid", "eso-bsmc", "dual-eso-bsmc", "ofnbsmc")


def _trips(law: str, trajectory: str, noise: bool) -> tuple[int, int]:
    """(ticks the check passes, ticks run) of the run through the per-tick and block forms."""
    cfg = load_config(
        [],
        [f"controller.law={law}", f"trajectory.kind={trajectory}", f"plant.noise.enabled={noise}"],
    )
    res = simulate(cfg)
    assert res.stopped_early is None
    h = float(cfg["plant"]["period"])
    t_ns = np.arange(res.t.size, dtype=np.int64) * round(h * 1e9)
    block = MotionCheck(cfg["plant"], h).passes(res.y_meas, t_ns, res.u, 0.0)
    check = MotionCheck(cfg["plant"], h)
    ticks = res.t.size
    for i in range(ticks):  # the per-tick form as well (the shells' path)
        if check(float(res.y_meas[i]), int(t_ns[i]), float(res.u[i - 1]) if i else 0.0):
            ticks = i
            break
    assert ticks == block
    return block, res.t.size


def test_the_headline_law_on_the_high_trajectory_never_trips_it() -> None:
    passed, run = _trips("ofnbsmc", "high", True)  # the largest voltages (593 V)
    assert passed == run


@pytest.mark.slow
@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("trajectory", ["low", "high"])
@pytest.mark.parametrize("law", LAWS)
def test_no_run_of_the_reproduction_trips_it(law: str, trajectory: str, noise: bool) -> None:
    passed, run = _trips(law, trajectory, noise)
    assert passed == run
