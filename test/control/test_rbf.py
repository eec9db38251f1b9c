"""RBF network: it can represent the paper's friction, and its slope is right."""

import math

import numpy as np
import pytest

from ehs_control.core import model
from ehs_control.core.params import defaults
from ehs_control.core.rbf import N_NODES, rbf_centres, rbf_eval

PEAK = math.radians(30) * 2 * math.pi / 4  # A0 Omega of the low-frequency reference


def _design(w: np.ndarray, centres: np.ndarray) -> np.ndarray:
    phi = np.zeros(N_NODES)
    rows = []
    for x in w:
        rbf_eval(float(x), centres, 2.0, np.zeros(N_NODES), phi)
        rows.append(phi.copy())
    return np.array(rows)


def test_network_fits_the_paper_friction_curve_offline() -> None:
    pp = model.physical_vector(defaults()["plant"])
    w = np.concatenate([np.linspace(-PEAK, PEAK, 2001), np.linspace(-5e-3, 5e-3, 401)])
    target = model.f2(w, pp)  # -(b1 w + b2 tanh(1e4 w)) / J, |f2| up to ~91 rad/s^2
    centres = rbf_centres(PEAK)
    weights, *_ = np.linalg.lstsq(_design(w, centres), target, rcond=None)
    fit = _design(w, centres) @ weights
    peak = np.max(np.abs(target))
    # A zero network is off by the whole friction (RMS ~ 60 rad/s^2); the fitted one by ~3.5 %.
    assert np.sqrt(np.mean((fit - target) ** 2)) < 0.05 * peak
    # Away from the Coulomb layer (|w| > 5 mrad/s) the worst error stays below ~7 % of the peak.
    outside = np.abs(w) > 5e-3
    assert np.max(np.abs(fit - target)[outside]) < 0.08 * peak


@pytest.mark.parametrize(
    ("normalised", "gain_scale"), [(False, 1.0), (True, 1.0), (False, 0.1), (True, 0.1)]
)
def test_slope_matches_a_central_difference(normalised: bool, gain_scale: float) -> None:
    """Also with the conditioning options (feature 0 = x2h / S, scaled tanh gains)."""
    centres = rbf_centres(1.0 if normalised else PEAK)
    scale = 1.0 / PEAK if normalised else 1.0
    weights = np.random.default_rng(0).normal(0, 3, N_NODES)
    phi = np.zeros(N_NODES)
    for x in (-0.7, -0.01, -1e-4, 0.0, 3e-4, 0.2, 0.9):
        _, slope = rbf_eval(x, centres, 2.0, weights, phi, scale, gain_scale)
        d = 1e-8
        fp, _ = rbf_eval(x + d, centres, 2.0, weights, phi, scale, gain_scale)
        fm, _ = rbf_eval(x - d, centres, 2.0, weights, phi, scale, gain_scale)
        assert slope == np.float64(slope)
        np.testing.assert_allclose(slope, (fp - fm) / (2 * d), rtol=1e-5, atol=1e-6)


def test_centres_follow_the_spec() -> None:
    c = rbf_centres(2.0)
    assert c.shape == (21, 5)
    np.testing.assert_allclose(c[0], [-2.0, -1, -1, -1, -1])
    np.testing.assert_allclose(c[10], 0.0)
    np.testing.assert_allclose(c[20], [2.0, 1, 1, 1, 1])
