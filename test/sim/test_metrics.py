"""Metrics against values computed by hand on synthetic signals."""

import math

import numpy as np
import pytest

from ehs_sim.core.metrics import compute_metrics


def test_rmse_and_window_maxima() -> None:
    t = np.arange(0, 20.0001, 0.5)
    e1 = np.where(t < 6, 0.01, np.where(t < 12, -0.02, 0.03))  # rad
    phi = e1 + np.sin(t)
    ref = np.column_stack([np.sin(t), np.cos(t)])
    w = np.cos(t) + 0.1 * (t >= 12)
    u = np.linspace(-5, 5, t.size)
    windows = {"S1": (1.0, 6.0), "S2": (6.0, 12.0), "S3": (12.0, 20.0)}
    m = compute_metrics(t, phi, w, ref, u, windows, {"law": "x"}, settle=1.0)
    assert m["law"] == "x"
    assert m["rmse_deg"] == pytest.approx(math.degrees(np.sqrt(np.mean(e1**2))))
    assert m["scenarios"]["S1"]["max_abs_e1_deg"] == pytest.approx(math.degrees(0.01))
    assert m["scenarios"]["S2"]["max_abs_e1_deg"] == pytest.approx(math.degrees(0.02))
    assert m["scenarios"]["S3"]["max_abs_e1_deg"] == pytest.approx(math.degrees(0.03))
    assert m["scenarios"]["S3"]["max_abs_e2_deg_s"] == pytest.approx(math.degrees(0.1))
    assert m["scenarios"]["S2"]["max_abs_e2_deg_s"] == pytest.approx(0.0)
    assert m["scenarios"]["S3"]["max_abs_u_v"] == pytest.approx(5.0)  # t = 20 is in S3
    assert m["max_abs_u_v"] == pytest.approx(5.0)
    s1 = (t >= 1) & (t < 6)
    assert m["scenarios"]["S1"]["rmse_deg"] == pytest.approx(math.degrees(0.01))
    assert m["samples"] == t.size and s1.sum() == 10


def test_empty_window_and_non_finite_values_give_strict_json() -> None:
    t = np.array([0.0, 1.0])
    m = compute_metrics(
        t, np.array([0.0, np.nan]), np.zeros(2), np.zeros((2, 2)), np.zeros(2), {"S1": (5.0, 6.0)}
    )
    assert m["scenarios"]["S1"]["max_abs_e1_deg"] is None
    assert m["rmse_deg"] is None and m["finite"] is False


def test_integral_norm_by_hand() -> None:
    """sqrt(integral of e1^2 dt) of a step error: 1 deg for the first 2 s and 3 deg for the
    next 3 s (samples every 0.5 s, each held for its interval): sqrt(1 * 2 + 9 * 3) deg s^0.5."""
    t = np.arange(0.0, 5.0, 0.5)  # 10 samples, 0 .. 4.5 s
    e1_deg = np.where(t < 2.0, 1.0, 3.0)
    phi = np.radians(e1_deg)
    ref = np.zeros((t.size, 2))
    w = np.radians(np.full(t.size, 2.0))  # e2 = 2 deg/s throughout
    m = compute_metrics(t, phi, w, ref, np.zeros(t.size), {"S1": (0.0, 5.0)})
    assert m["l2_e1_deg"] == pytest.approx(math.sqrt(1.0 * 2.0 + 9.0 * 3.0))
    assert m["l2_e2_deg_s"] == pytest.approx(math.sqrt(4.0 * 5.0))
    assert m["l2_e1_deg"] == pytest.approx(math.sqrt(5.0) * m["rmse_deg"])


def test_metrics_do_not_depend_on_how_the_run_is_handed_over() -> None:
    """MetricsAccumulator over pieces of any size gives exactly compute_metrics' dict (sums per
    fixed block of samples), and that dict matches plain numpy to rounding."""
    import numpy as np

    from ehs_sim.core.metrics import BLOCK, MetricsAccumulator, compute_metrics

    rng = np.random.default_rng(3)
    n = 3 * BLOCK + 1234
    t = np.arange(n) * 1e-4
    phi, w = rng.normal(size=n) * 1e-3, rng.normal(size=n)
    ref = np.column_stack((rng.normal(size=n) * 1e-3, rng.normal(size=n)))
    u = rng.normal(size=n) * 50
    win = {"S1": (0.5, 6.0), "S2": (6.0, 12.0), "S3": (12.0, t[-1])}
    whole = compute_metrics(t, phi, w, ref, u, win, settle=0.2)
    for piece in (997, 5000, BLOCK, BLOCK + 1, n):
        acc = MetricsAccumulator(win, 0.2)
        for lo in range(0, n, piece):
            sl = slice(lo, lo + piece)
            acc.add(t[sl], phi[sl], w[sl], ref[sl], u[sl])
        assert acc.result() == whole, piece
    e1 = np.degrees(phi - ref[:, 0])
    assert abs(whole["rmse_deg"] - np.sqrt(np.mean(e1**2))) < 1e-12 * whole["rmse_deg"]
    assert abs(whole["l2_e1_deg"] - np.sqrt(np.sum(e1**2) * 1e-4)) < 1e-9 * whole["l2_e1_deg"]
    s2 = (t >= 6.0 - 1e-12) & (t < 12.0 - 1e-12)
    assert whole["scenarios"]["S2"]["max_abs_u_v"] == np.max(np.abs(u[s2]))
