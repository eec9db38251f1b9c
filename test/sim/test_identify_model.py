"""The identifiability claim of ``ehs_sim.identify.model``: plants with equal groups give the
same angle for the same voltage (checked on the plant kernel itself), and the segments the fit
cuts never run across a tick without a voltage."""

from __future__ import annotations

import numpy as np

from ehs_control.core.model import PHYSICAL_KEYS
from ehs_control.core.params import defaults
from ehs_sim.core.plant import METHODS
from ehs_sim.identify.model import group_values, simulate_segments
from ehs_sim.identify.problem import cut_segments

INTEG = np.array([2, 1e-12, 0.0, 256.0, METHODS.index("sdirk3")])


def _angle(section: dict[str, float], x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    pp = np.array([section[k] for k in PHYSICAL_KEYS])
    out = np.zeros(u.size)
    ct = np.full(u.size, section["leak_coefficient"])
    simulate_segments(pp, np.array([0]), np.array([u.size]), x0, u, ct, np.zeros(u.size),
                      1e-4, INTEG, 1.2, out)  # fmt: skip
    return out


def test_scaling_what_is_not_identifiable_leaves_the_angle_unchanged() -> None:
    base = {k: float(defaults()["plant"][k]) for k in PHYSICAL_KEYS}
    other = dict(base)
    s = 1.5  # J x1.5 (and A x0.8), every group kept by the others
    other["inertia"] *= s
    other["area"] *= 0.8
    other["pump_gain"] *= 0.8  # Dp kp / A
    other["beta"] *= s / 0.8  # beta A^2 / (J V0) ...
    other["volume_1"] *= 0.8  # ... with A / V0 kept
    other["volume_2"] *= 0.8
    other["leak_coefficient"] *= 0.8**2 / s  # Ct J / A^2
    for k in ("viscous_friction", "coulomb_friction", "link_mass", "load_torque"):
        other[k] *= s  # per J
    for g, v in group_values(base).items():
        assert abs(group_values(other)[g] / v - 1) < 1e-12, g
    t = np.arange(20000) * 1e-4
    u = 200 * np.sin(2 * np.pi * 1.5 * t) + 30 * np.sign(np.sin(2 * np.pi * 4 * t))
    x3_p = 2e5  # the same x3 = A dP / J in both: dP scales with J / A
    a = _angle(base, np.array([[0.05, 0.1, x3_p]]), u)
    b = _angle(other, np.array([[0.05, 0.1, x3_p * s / 0.8]]), u)
    assert np.ptp(a) > 0.1  # it moved
    np.testing.assert_allclose(a, b, atol=1e-9)
    # and a parameter that is in a group does change it
    third = dict(base, leak_coefficient=1.1 * base["leak_coefficient"])
    assert np.max(np.abs(_angle(third, np.array([[0.05, 0.1, x3_p]]), u) - a)) > 1e-4


def test_segments_split_at_every_tick_without_a_voltage() -> None:
    u = np.ones(1000)
    u[[100, 101, 555]] = np.nan
    starts, ends = cut_segments(u, [(0, 1000)], 200)
    for a, b in zip(starts, ends, strict=True):
        assert np.all(np.isfinite(u[a:b]))
    covered = sum(int(b - a) for a, b in zip(starts, ends, strict=True))
    assert covered == 997
    assert np.max(ends - starts) <= 300  # a short remainder joins the segment before it
