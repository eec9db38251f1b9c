"""The five control laws behind one interface (spec section 4, paper Table 3).

``controller_step`` is the single implementation of one control period: low-pass the measured
angle, run the selected law, clip (optional), then advance the law's observers with the voltage
actually applied. The ROS controller node calls it through :class:`Controller`; the offline
engine calls the same compiled function from its closed loop, so the two cannot disagree.
A period whose output never reached the pump (the loop woke late) runs the law with
``u_applied`` = the voltage the pump held, which the observers then integrate;
``controller_catch_up`` runs the missed periods of a late wake-up that way, for the engine's
miss injection (``run.miss_*``) and, through :class:`Controller`, the ROS node's catch-up.

Laws (``law`` parameter, id = the paper's C number):

- C0 ``model-bsc``  backstepping on the true states with the true model (benchmark only);
- C1 ``pid``        PID on the filtered measurement;
- C2 ``eso-bsmc``   ESO-1 + backstepping sliding mode, f2h = xe1h = 0;
- C3 ``dual-eso-bsmc`` ESO-1 + ESO-2, xe1h = z3;
- C4 ``ofnbsmc``    ESO-1 + RBF friction estimate + disturbance observer (the paper's law).

Common to C0, C2-C4, with (f2h, xe1h) per law::

    eps1 = x1h - yd,  eps2 = x2h - yd',  s = eps2 + lambda eps1
    x3d  = yd'' - f2h - xe1h - lambda eps2 - K s,  eps3 = x3h - x3d
    u    = (dx3d - xe2h - eta eps3 - s) / g3(y)

``dx3d`` is analytic (spec section 4): with the innovation-free observer model
dx2 ~ x3h + f2h + xe1h, d eps2 = dx2 - yd'', ds = d eps2 + lambda eps2,
dx3d = yd''' - d f2h - lambda d eps2 - K ds, and for C4
d f2h = dxi^T phi + (d f2h / d x2h) dx2.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ehs_control.core import model
from ehs_control.core.errors import ConfigError
from ehs_control.core.jit import njit
from ehs_control.core.law_params import DISCRETISATIONS, F2H_MODES, LAW_NAMES
from ehs_control.core.model import PP_G, PP_J, PP_L, PP_M
from ehs_control.core.observers import (
    chain_current_gains,
    disturbance_observer_step,
    eso1_correct,
    eso1_predict,
    eso1_step,
    eso1_zoh_step,
    eso2_correct,
    eso2_predict,
    eso2_step,
)
from ehs_control.core.rbf import N_NODES, rbf_centres, rbf_eval

__all__ = [
    "ESTIMATE_NAMES",
    "LAW_IDS",
    "TRUTH_NAMES",
    "Controller",
    "catch_up_angle",
    "controller_catch_up",
    "controller_step",
    "matched_gain",
    "resolve_discretisation",
]

LAW_IDS = {"model-bsc": 0, "pid": 1, "eso-bsmc": 2, "dual-eso-bsmc": 3, "ofnbsmc": 4}
assert set(LAW_IDS) == set(LAW_NAMES)

# Controller parameter vector.
(
    CP_LAW,
    CP_H,
    CP_FILTER_A,
    CP_SAT_ON,
    CP_SAT_V,
    CP_KP,
    CP_KI,
    CP_KD,
    CP_K,
    CP_ETA,
    CP_LAM,
    CP_ALPHA,
    CP_F2H_MODE,
    CP_OMEGA2,
    CP_OMEGA_DO,
    CP_GAMMA,
    CP_ZETA,
    CP_SIGMA,
    CP_SLOPE_DX3D,
    CP_CATCH_UP_HELD,
    CP_W_BOUND,
    CP_GAMMA_OBS,
    CP_RBF_IN_A,
    CP_RBF_IN_SCALE,
    CP_RBF_GAIN_SCALE,
    CP_ESO_CURRENT,
    CP_L1_0,
    CP_L1_1,
    CP_L1_2,
    CP_L1_3,
    CP_L2_0,
    CP_L2_1,
    CP_L2_2,
    CP_SIZE,
) = range(34)

# ``cp[CP_F2H_MODE]``: index into params.F2H_MODES.
F2H_OMIT, F2H_EXPLICIT, F2H_SEMI_IMPLICIT, F2H_ZOH, F2H_SHIFTED = range(5)
assert F2H_MODES[F2H_ZOH] == "zoh" and F2H_MODES[F2H_SHIFTED] == "shifted"

# Controller state vector.
(
    XS_STARTED,
    XS_YF,
    XS_X1H,
    XS_X2H,
    XS_X3H,
    XS_XE2H,
    XS_Z1,
    XS_Z2,
    XS_Z3,
    XS_V,
    XS_PID_I,
    XS_PID_E,
    XS_X2F,
    XS_W,
) = range(14)
XS_SIZE = XS_W + N_NODES

# Read-out of every internal estimate, in this order (weights last).
ESTIMATE_NAMES = (
    "y_filt",
    "x1h",
    "x2h",
    "x3h",
    "xe1h",
    "xe2h",
    "f2h",
    "s",
    "eps1",
    "eps2",
    "eps3",
    "x3d",
    "dx3d",
    "u_law",
    *(f"w{j:02d}" for j in range(N_NODES)),
)
(
    E_Y,
    E_X1H,
    E_X2H,
    E_X3H,
    E_XE1H,
    E_XE2H,
    E_F2H,
    E_S,
    E_EPS1,
    E_EPS2,
    E_EPS3,
    E_X3D,
    E_DX3D,
    E_ULAW,
    E_W,
) = range(15)
N_ESTIMATES = len(ESTIMATE_NAMES)

# True plant quantities, needed by C0 only: [phi, w, P1, P2, Ct in force, tau_load in force].
TRUTH_NAMES = ("phi", "w", "p1", "p2", "ct", "tau_load")
N_TRUTH = len(TRUTH_NAMES)

# Scratch of the C4 law: row 0 RBF activations phi, row 1 weight derivative dxi.
RBF_WORK_SHAPE = (2, N_NODES)


@njit(cache=True)
def _pid(cp: np.ndarray, xs: np.ndarray, y: float, yd: float, est: np.ndarray) -> float:
    """C1: u = kP e + kI int(e) + kD de/dt, e = yd - y, backward-difference derivative."""
    h = cp[CP_H]
    e = yd - y
    xs[XS_PID_I] += h * e
    de = (e - xs[XS_PID_E]) / h
    xs[XS_PID_E] = e
    est[E_EPS1] = -e
    return cp[CP_KP] * e + cp[CP_KI] * xs[XS_PID_I] + cp[CP_KD] * de


@njit(cache=True)
def _model_bsc(
    cp: np.ndarray, pp: np.ndarray, ref: np.ndarray, truth: np.ndarray, est: np.ndarray
) -> float:
    """C0: the backstepping structure on the true states with f2, d2, f3 known (benchmark)."""
    k, eta, lam = cp[CP_K], cp[CP_ETA], cp[CP_LAM]
    phi, w, p1, p2, ct, tau = truth[0], truth[1], truth[2], truth[3], truth[4], truth[5]
    x3 = model.active_torque(p1, p2, pp)
    f2 = model.f2(w, pp)
    d2 = model.d2(phi, tau, pp)
    f3 = model.f3(phi, w, p1, p2, ct, pp)
    eps1 = phi - ref[0]
    eps2 = w - ref[1]
    s = eps2 + lam * eps1
    x3d = ref[2] - f2 - d2 - lam * eps2 - k * s
    eps3 = x3 - x3d
    dx2 = f2 + x3 + d2
    deps2 = dx2 - ref[2]
    ds = deps2 + lam * eps2
    dd2 = -0.5 * pp[PP_M] * pp[PP_G] * pp[PP_L] * math.cos(phi) * w / pp[PP_J]
    dx3d = ref[3] - model.df2_dw(w, pp) * dx2 - dd2 - lam * deps2 - k * ds
    u = (dx3d - f3 - eta * eps3 - s) / model.g3(phi, pp)
    est[E_X1H], est[E_X2H], est[E_X3H] = phi, w, x3
    est[E_XE1H], est[E_XE2H], est[E_F2H] = d2, f3, f2
    est[E_S], est[E_EPS1], est[E_EPS2], est[E_EPS3] = s, eps1, eps2, eps3
    est[E_X3D], est[E_DX3D] = x3d, dx3d
    return u


@njit(cache=True)
def _observer_bsmc(
    law: int,
    cp: np.ndarray,
    pp: np.ndarray,
    centres: np.ndarray,
    xs: np.ndarray,
    y: float,
    ref: np.ndarray,
    est: np.ndarray,
    rbf_work: np.ndarray,
) -> tuple[float, float, float]:
    """C2-C4 control voltage from the current estimates; returns (u, f2h, d f2h/d x2h).

    C4's network reads x2h, or its low-pass x2f when ``rbf.input_cutoff_hz`` > 0 (then the
    returned slope is d f2h/d x2f). In ``eso.f2h_mode = shifted`` ESO-1 runs without f2h, so its
    x3h estimates x3 + f2 + d2; the law and the DO read x3h - f2h in its place, and because
    d(x3h - f2h)/dt carries -d f2h, the df2h of dx3d cancels and is left out of u.

    Weight derivative (paper eq. 32, plus the optional observer-residual term and projection):
    dxi_j = gamma s phi_j + gamma_obs 6 alpha^2 (y - x1h) phi_j - zeta xi_j, set to 0 where
    |xi_j| has reached ``rbf.weight_bound`` and dxi_j points outwards.
    """
    k, eta, lam = cp[CP_K], cp[CP_ETA], cp[CP_LAM]
    x1h, x2h, x3h, xe2h = xs[XS_X1H], xs[XS_X2H], xs[XS_X3H], xs[XS_XE2H]
    weights = xs[XS_W : XS_W + N_NODES]
    eps1 = x1h - ref[0]
    eps2 = x2h - ref[1]
    s = eps2 + lam * eps1
    f2h = 0.0
    slope = 0.0
    xe1h = 0.0
    shifted = law == 4 and int(cp[CP_F2H_MODE]) == F2H_SHIFTED
    filtered = law == 4 and cp[CP_RBF_IN_A] < 1.0
    if law == 4:
        x_in = xs[XS_X2F] if filtered else x2h
        f2h, slope = rbf_eval(
            x_in,
            centres,
            cp[CP_SIGMA],
            weights,
            rbf_work[0],
            cp[CP_RBF_IN_SCALE],
            cp[CP_RBF_GAIN_SCALE],
        )
        xe1h = xs[XS_V] + cp[CP_OMEGA_DO] * s
        if shifted:
            x3h = x3h - f2h
    elif law == 3:
        xe1h = xs[XS_Z3]
    x3d = ref[2] - f2h - xe1h - lam * eps2 - k * s
    eps3 = x3h - x3d
    dx2 = x3h + f2h + xe1h
    deps2 = dx2 - ref[2]
    ds = deps2 + lam * eps2
    df2h = 0.0
    if law == 4:
        gamma, zeta, bound = cp[CP_GAMMA], cp[CP_ZETA], cp[CP_W_BOUND]
        drive = gamma * s + cp[CP_GAMMA_OBS] * 6.0 * cp[CP_ALPHA] ** 2 * (y - x1h)
        phi, dxi = rbf_work[0], rbf_work[1]
        for j in range(N_NODES):
            d = drive * phi[j] - zeta * weights[j]
            if bound > 0.0 and (
                (weights[j] >= bound and d > 0.0) or (weights[j] <= -bound and d < 0.0)
            ):
                d = 0.0  # projection onto the box |xi_j| <= bound
            dxi[j] = d
            df2h += d * phi[j]
        if cp[CP_SLOPE_DX3D] != 0.0:
            if filtered:  # dx2f = (x2h - x2f) / tau_f, with a = h / tau_f to first order
                df2h += slope * cp[CP_RBF_IN_A] / cp[CP_H] * (x2h - xs[XS_X2F])
            else:
                df2h += slope * dx2
        if shifted:
            df2h = 0.0
    dx3d = ref[3] - df2h - lam * deps2 - k * ds
    u = (dx3d - xe2h - eta * eps3 - s) / model.g3(y, pp)
    est[E_X1H], est[E_X2H], est[E_X3H] = x1h, x2h, x3h
    est[E_XE1H], est[E_XE2H], est[E_F2H] = xe1h, xe2h, f2h
    est[E_S], est[E_EPS1], est[E_EPS2], est[E_EPS3] = s, eps1, eps2, eps3
    est[E_X3D], est[E_DX3D] = x3d, dx3d
    return u, f2h, slope


@njit(cache=True)
def _correct_observers(law: int, cp: np.ndarray, xs: np.ndarray, y: float) -> None:
    """Current-form ESOs (``controller.discretisation = exact``): this period's filtered angle ``y``
    corrects ESO-1's (and C3's ESO-2's) prediction before the law reads it
    (:func:`ehs_control.core.observers.eso1_correct`)."""
    xs[XS_X1H], xs[XS_X2H], xs[XS_X3H], xs[XS_XE2H] = eso1_correct(
        xs[XS_X1H],
        xs[XS_X2H],
        xs[XS_X3H],
        xs[XS_XE2H],
        y,
        cp[CP_L1_0],
        cp[CP_L1_1],
        cp[CP_L1_2],
        cp[CP_L1_3],
    )
    if law == 3:
        xs[XS_Z1], xs[XS_Z2], xs[XS_Z3] = eso2_correct(
            xs[XS_Z1], xs[XS_Z2], xs[XS_Z3], y, cp[CP_L2_0], cp[CP_L2_1], cp[CP_L2_2]
        )


@njit(cache=True)
def _advance_observers(
    law: int,
    cp: np.ndarray,
    pp: np.ndarray,
    xs: np.ndarray,
    y: float,
    u: float,
    ref: np.ndarray,
    f2h: float,
    slope: float,
    est: np.ndarray,
    rbf_work: np.ndarray,
) -> None:
    """One step of ESO-1, and of ESO-2 (C3) or the DO, RBF input filter and weights (C4).

    ESO-1 takes a forward-Euler step (:func:`eso1_step`), or the exact zero-order-hold one
    (:func:`eso1_zoh_step`) in ``eso.f2h_mode = zoh``, or, with ``discretisation =
    current``, the model's exact prediction (:func:`eso1_predict`, :func:`eso2_predict`; the
    correction ran before the law; the DO then steps with its matched omega and x3h's period
    average, :func:`disturbance_observer_step`); the weights are forward Euler. f2h enters ESO-1
    in modes explicit, semi_implicit and zoh; its slope (the implicit treatment) in
    semi_implicit and zoh, through the input filter as slope * a (d x2f / d x2h over a period).
    """
    h = cp[CP_H]
    mode = int(cp[CP_F2H_MODE])
    current = cp[CP_ESO_CURRENT] != 0.0
    in_eso = law == 4 and mode in (F2H_EXPLICIT, F2H_SEMI_IMPLICIT, F2H_ZOH)
    f2h_eso = f2h if in_eso else 0.0
    slope_eso = 0.0
    if law == 4 and mode in (F2H_SEMI_IMPLICIT, F2H_ZOH):
        slope_eso = slope * cp[CP_RBF_IN_A]
    x3h_now = xs[XS_X3H]
    x2h_now = xs[XS_X2H]
    g3y = model.g3(y, pp)
    args = (
        xs[XS_X1H],
        xs[XS_X2H],
        x3h_now,
        xs[XS_XE2H],
        y,
        u,
        g3y,
        f2h_eso,
        slope_eso,
        cp[CP_ALPHA],
        h,
    )
    if current:
        xs[XS_X1H], xs[XS_X2H], xs[XS_X3H], xs[XS_XE2H] = eso1_predict(
            xs[XS_X1H], x2h_now, x3h_now, xs[XS_XE2H], u, g3y, f2h_eso, h
        )
    elif law == 4 and mode == F2H_ZOH:
        xs[XS_X1H], xs[XS_X2H], xs[XS_X3H], xs[XS_XE2H] = eso1_zoh_step(*args)
    else:
        xs[XS_X1H], xs[XS_X2H], xs[XS_X3H], xs[XS_XE2H] = eso1_step(*args)
    if law == 3 and current:
        dx3h = g3y * u + xs[XS_XE2H]  # x3h's slope over the period (ESO-1's model)
        xs[XS_Z1], xs[XS_Z2], xs[XS_Z3] = eso2_predict(
            xs[XS_Z1], xs[XS_Z2], xs[XS_Z3], x3h_now, dx3h, h
        )
    elif law == 3:
        xs[XS_Z1], xs[XS_Z2], xs[XS_Z3] = eso2_step(
            xs[XS_Z1], xs[XS_Z2], xs[XS_Z3], y, x3h_now, cp[CP_OMEGA2], h
        )
    elif law == 4:
        s = est[E_S]
        x3h_do = x3h_now - f2h if mode == F2H_SHIFTED else x3h_now
        eps2, ydd = est[E_EPS2], ref[2]
        if current:  # period averages along ESO-1's exact prediction and the reference, so the
            # DO's model of ds matches the increment of s the ESO will report
            b = g3y * u + xs[XS_XE2H]
            x3h_do += 0.5 * h * b
            eps2 += 0.5 * h * (x3h_now + f2h_eso - ref[2]) + h * h / 6.0 * (b - ref[3])
            ydd += 0.5 * h * ref[3]
        xs[XS_V] = disturbance_observer_step(
            xs[XS_V], s, x3h_do, f2h, ydd, eps2, cp[CP_LAM], cp[CP_OMEGA_DO], h
        )
        xs[XS_X2F] += cp[CP_RBF_IN_A] * (x2h_now - xs[XS_X2F])
        bound = cp[CP_W_BOUND]
        for j in range(N_NODES):  # dxi from the law's own step (the same s and weights)
            w = xs[XS_W + j] + h * rbf_work[1, j]
            if bound > 0.0:
                w = min(max(w, -bound), bound)
            xs[XS_W + j] = w


@njit(cache=True)
def controller_step(
    cp: np.ndarray,
    pp: np.ndarray,
    centres: np.ndarray,
    xs: np.ndarray,
    y_meas: float,
    ref: np.ndarray,
    truth: np.ndarray,
    est: np.ndarray,
    rbf_work: np.ndarray,
    u_applied: float,
) -> float:
    """One control period: filter, law, optional clip, observer update. Returns u [V].

    ``y_meas`` is the measured angle [rad], ``ref`` = [yd, yd', yd'', yd'''], ``truth`` the
    ``TRUTH_NAMES`` vector (read by C0 only), ``est`` receives the ``ESTIMATE_NAMES`` read-out,
    ``rbf_work`` is a ``RBF_WORK_SHAPE`` scratch array: row 0 the RBF activations phi, row 1
    the weight derivative dxi, both written by the law and reused by the update. The first
    call initialises the filter and the observers' angle to the first measurement (bumpless).

    ``u_applied`` [V]: NaN for a normal period (the computed u is applied: the observers advance
    with it and it is returned). Any other value makes this a *missed* period, one whose output
    never reached the pump because the loop woke late: the filter, the law and its read-out run
    as usual (``est[E_ULAW]`` is the u the law wanted), but ESO-1, ESO-2, the DO and the RBF
    weights advance with ``u_applied``, the voltage the pump actually held, and ``u_applied``
    is returned. See :func:`controller_catch_up`.
    """
    law = int(cp[CP_LAW])
    if xs[XS_STARTED] == 0.0:
        xs[XS_STARTED] = 1.0
        xs[XS_YF] = y_meas
        xs[XS_X1H] = y_meas
        xs[XS_Z1] = y_meas
        xs[XS_X2F] = 0.0  # like x2h
        xs[XS_PID_E] = ref[0] - y_meas
    else:
        xs[XS_YF] += cp[CP_FILTER_A] * (y_meas - xs[XS_YF])
    y = xs[XS_YF]
    est[E_Y] = y
    if law >= 2 and cp[CP_ESO_CURRENT] != 0.0:
        _correct_observers(law, cp, xs, y)
    f2h = 0.0
    slope = 0.0
    if law == 1:
        u = _pid(cp, xs, y, ref[0], est)
    elif law == 0:
        u = _model_bsc(cp, pp, ref, truth, est)
    else:
        u, f2h, slope = _observer_bsmc(law, cp, pp, centres, xs, y, ref, est, rbf_work)
    est[E_ULAW] = u
    if not math.isfinite(u):
        u = 0.0
    if cp[CP_SAT_ON] != 0.0:
        u = min(max(u, -cp[CP_SAT_V]), cp[CP_SAT_V])
    if law == 4:  # the weights that produced u (read-out is pre-update, like every estimate)
        for j in range(N_NODES):
            est[E_W + j] = xs[XS_W + j]
    if u_applied == u_applied:  # not NaN: a missed period, the pump held u_applied
        u = u_applied
    if law >= 2:
        _advance_observers(law, cp, pp, xs, y, u, ref, f2h, slope, est, rbf_work)
    return u


@njit(cache=True)
def catch_up_angle(y_prev: float, y_now: float, j: int, m: int) -> float:
    """Angle of missed period ``j`` (0-based) of ``m``: y_prev + (j+1)/(m+1) (y_now - y_prev).

    ``y_prev`` is the measurement of the last period that ran, ``y_now`` the one of the period
    that runs after the ``m`` missed ones; see :func:`controller_catch_up`.
    """
    return y_prev + (j + 1.0) / (m + 1.0) * (y_now - y_prev)


@njit(cache=True)
def controller_catch_up(
    cp: np.ndarray,
    pp: np.ndarray,
    centres: np.ndarray,
    xs: np.ndarray,
    y_prev: float,
    y_now: float,
    refs: np.ndarray,
    u_held: float,
    truth: np.ndarray,
    est: np.ndarray,
    rbf_work: np.ndarray,
    est_rows: np.ndarray,
) -> None:
    """The missed periods of a late wake-up, run before the normal period at ``y_now``.

    The loop ran last at tick k0 with the measurement ``y_prev`` and wakes at tick k0 + m + 1
    with ``y_now``; over the m periods in between the pump held ``u_held`` (the last voltage
    sent). ``refs`` (m, 4) holds the references of those m ticks. Each is run at the angle
    :func:`catch_up_angle` interpolates linearly between ``y_prev`` and ``y_now``; the caller
    then runs the normal period with ``y_now``. The fixed-step observers (and the measurement
    filter, the PID integral) so integrate over the real elapsed time instead of running slow
    against the plant.

    Which voltage the observers advance with is ``controller.catch_up.observer_input``
    (``cp[CP_CATCH_UP_HELD]``): ``law`` (default) = the law's own output, as if the period had
    run (:func:`controller_step` with ``u_applied`` NaN); ``held`` = ``u_held``, the voltage the
    pump really had (a missed period). ``held`` is the physically literal choice, yet measured
    the less robust one: replaying six miss patterns recorded from in-process wall-clock runs
    (0.5-2.6 % of periods missed, bursts up to 17, the reference starting 0.37 s after the
    loop) in lockstep, C4 diverged in 2 of 6 with ``held`` and in none with ``law`` (RMSE
    0.0225-0.0257 deg); the offline injection (1 % in bursts of 20) gives the same RMSE with
    either. The ESO's extended state absorbs the few periods of input mismatch as it absorbs
    any disturbance, while ``held`` advances the ESO against a law (DO, RBF weights, s) that
    evolved under its own command.

    Why interpolate rather than hold ``y_prev``: from two samples the straight line between them
    is the best estimate of the angle path there is (the actuator moves smoothly over a few
    periods; the error is O((m h)^2 |phi''|)). ESO-1 then sees an innovation y - x1h consistent
    with the motion it integrates. A held angle tells it the actuator stopped for m periods and
    then jumped the whole m-period displacement at the next sample; the innovation gains (4 alpha,
    6 alpha^2, 4 alpha^3, alpha^4) turn that stop-and-jump into a velocity and x3h transient the
    law then acts on. Interpolation spreads the same displacement evenly over the periods.
    Measured (``test/sim/test_missed_periods.py``): C4 with 1 % of its periods missed in bursts
    of 20 tracks as well as without misses with the angle interpolated, and diverges (T = 4 s)
    or reaches 2.9 deg RMSE (T = 2 s) with the old angle held.

    ``truth`` (C0 only) is used as given for every missed period. If ``est_rows`` has m rows,
    row j receives the read-out of missed period j (pass a (0, N_ESTIMATES) array otherwise);
    ``est`` ends with the last one's.
    """
    m = refs.shape[0]
    keep = est_rows.shape[0] == m
    u_obs = u_held if cp[CP_CATCH_UP_HELD] != 0.0 else math.nan
    for j in range(m):
        y = catch_up_angle(y_prev, y_now, j, m)
        controller_step(cp, pp, centres, xs, y, refs[j], truth, est, rbf_work, u_obs)
        if keep:
            for i in range(est.size):
                est_rows[j, i] = est[i]


def filter_coefficient(cutoff_hz: float, period: float) -> float:
    """Discrete first-order low-pass y += a (y_m - y), a = 1 - exp(-2 pi f_cut h); 0 Hz = off."""
    return 1.0 if cutoff_hz <= 0.0 else 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period)


class Controller:
    """Measurement filter + selected law + optional clip, stepping once per control period.

    Parameters
    ----------
    section : mapping
        A validated ``controller`` parameter section (see :mod:`ehs_control.core.params`).
    reference_peak_speed : float >= 0
        Peak |yd'| [rad/s] of the reference; spreads the RBF centres of C4 when
        ``rbf.speed_scale`` is 0 (spec section 3).
    """

    def __init__(self, section: Mapping[str, Any], reference_peak_speed: float) -> None:
        self.law = str(section["law"])
        if self.law not in LAW_IDS:
            raise ConfigError(
                f"controller.law must be one of {', '.join(LAW_IDS)}, got {self.law!r}"
            )
        h = float(section["period"])
        cp = np.zeros(CP_SIZE)
        cp[CP_LAW] = LAW_IDS[self.law]
        cp[CP_H] = h
        cp[CP_FILTER_A] = filter_coefficient(section["filter.cutoff_hz"], h)
        cp[CP_SAT_ON] = float(bool(section["saturation.enabled"]))
        cp[CP_SAT_V] = section["saturation.voltage"]
        cp[CP_KP], cp[CP_KI], cp[CP_KD] = section["pid.kp"], section["pid.ki"], section["pid.kd"]
        cp[CP_K], cp[CP_ETA] = section["bsmc.k"], section["bsmc.eta"]
        cp[CP_LAM] = section["bsmc.lambda"]
        cp[CP_ALPHA] = section["eso.alpha"]
        cp[CP_F2H_MODE] = F2H_MODES.index(section["eso.f2h_mode"])
        cp[CP_OMEGA2] = section["eso2.omega"]
        cp[CP_OMEGA_DO] = section["do.omega"]
        cp[CP_GAMMA], cp[CP_ZETA] = section["rbf.gamma"], section["rbf.zeta"]
        cp[CP_SIGMA] = section["rbf.sigma"]
        cp[CP_SLOPE_DX3D] = float(bool(section["rbf.slope_in_dx3d"]))
        cp[CP_CATCH_UP_HELD] = float(section["catch_up.observer_input"] == "held")
        cp[CP_W_BOUND] = section["rbf.weight_bound"]
        cp[CP_GAMMA_OBS] = section["rbf.gamma_obs"]
        cp[CP_RBF_IN_A] = filter_coefficient(section["rbf.input_cutoff_hz"], h)
        _set_discretisation(cp, section, h)
        self.period = h
        self.cp = cp
        self.pp = model.physical_vector(section, "nominal.")
        scale = float(section["rbf.speed_scale"]) or float(reference_peak_speed)
        cp[CP_RBF_IN_SCALE] = 1.0
        cp[CP_RBF_GAIN_SCALE] = section["rbf.tanh_gain_scale"]
        if section["rbf.normalised_input"] and scale > 0.0:
            cp[CP_RBF_IN_SCALE] = 1.0 / scale  # feature 0 = x2h / S against centres j/10
            self.centres = rbf_centres(1.0)
        else:
            self.centres = rbf_centres(scale)
        self.initial_weight = float(section["rbf.initial_weight"])
        self.xs = np.zeros(XS_SIZE)
        self.estimates = np.zeros(N_ESTIMATES)
        self.rbf_work = np.zeros(RBF_WORK_SHAPE)  # the RBF step's scratch (no state)
        self._no_truth = np.full(N_TRUTH, np.nan)
        self.reset()

    @property
    def needs_truth(self) -> bool:
        """True for C0, which reads the plant's true state (simulation only)."""
        return self.law == "model-bsc"

    def warm_up(self) -> None:
        """Load every compiled function a loop calls (a normal and a caught-up period), then
        :meth:`reset`: the first real period must not pay for loading them (measured: the
        first catch-up of a wall-clock run stalled the loop for 13 ms, and C4, holding its
        first voltage that long, left the actuator's range)."""
        truth = np.zeros(N_TRUTH)
        self.step(0.0, 0.0, np.zeros(4), truth)
        self.catch_up(0.0, 0.0, np.zeros((2, 4)), 0.0, truth)
        self.missed_step(0.0, 0.0, np.zeros(4), 0.0, truth)
        self.reset()

    def reset(self) -> None:
        """Forget every estimate; the next step re-initialises from its measurement."""
        self.xs[:] = 0.0
        self.xs[XS_W : XS_W + N_NODES] = self.initial_weight
        self.estimates[:] = np.nan

    def step(
        self, t: float, y_meas: float, ref: np.ndarray, truth: np.ndarray | None = None
    ) -> float:
        """Pump voltage u [V] for this period from the measured angle ``y_meas`` [rad] at ``t`` [s].

        ``ref`` = [yd, yd', yd'', yd'''] at ``t``; ``truth`` (``TRUTH_NAMES``) is required by C0.
        """
        del t  # the laws are time-invariant given the reference sample
        return self._period(y_meas, ref, truth, math.nan)

    def _period(
        self, y_meas: float, ref: np.ndarray, truth: np.ndarray | None, u_applied: float
    ) -> float:
        """:func:`controller_step` on this controller's arrays."""
        return controller_step(
            self.cp,
            self.pp,
            self.centres,
            self.xs,
            float(y_meas),
            np.ascontiguousarray(ref, dtype=np.float64),
            self._truth_or_none(truth),
            self.estimates,
            self.rbf_work,
            u_applied,
        )

    def missed_step(
        self,
        t: float,
        y_meas: float,
        ref: np.ndarray,
        u_applied: float,
        truth: np.ndarray | None = None,
    ) -> float:
        """A period whose output was not applied: the pump held ``u_applied`` [V] instead.

        The law runs at ``y_meas`` and ``ref`` as in :meth:`step` (its read-out is updated), the
        observers advance with ``u_applied``; returns ``u_applied``. For a late wake-up the
        angles of the missed periods are :meth:`catch_up_angles` (or use :meth:`catch_up`).
        """
        del t
        return self._period(y_meas, ref, truth, _finite_voltage(u_applied, "u_applied"))

    @staticmethod
    def catch_up_angles(y_prev: float, y_now: float, m: int, first: int = 0) -> list[float]:
        """The angles :func:`controller_catch_up` runs missed periods ``first``..m-1 of ``m`` at
        (linear from the measurement of the last period that ran to the one after the m missed
        periods)."""
        y_prev, y_now = float(y_prev), float(y_now)
        return [catch_up_angle(y_prev, y_now, j, m) for j in range(first, m)]

    def catch_up(
        self,
        y_prev: float,
        y_now: float,
        refs: np.ndarray,
        u_held: float,
        truth: np.ndarray | None = None,
    ) -> None:
        """:func:`controller_catch_up`: ``len(refs)`` missed periods with the pump at ``u_held``
        and the angle interpolated from ``y_prev`` to ``y_now``; then call :meth:`step` with
        ``y_now``."""
        controller_catch_up(
            self.cp,
            self.pp,
            self.centres,
            self.xs,
            float(y_prev),
            float(y_now),
            np.ascontiguousarray(refs, dtype=np.float64).reshape(-1, 4),
            _finite_voltage(u_held, "u_held"),
            self._truth_or_none(truth),
            self.estimates,
            self.rbf_work,
            np.zeros((0, N_ESTIMATES)),
        )

    def _truth_or_none(self, truth: np.ndarray | None) -> np.ndarray:
        if truth is None:
            if self.needs_truth:
                raise ValueError("model-bsc needs the plant's true state (truth=...)")
            return self._no_truth
        return truth

    def estimates_dict(self) -> dict[str, float]:
        """The last step's estimates by name (NaN where the law has no such quantity)."""
        return dict(zip(ESTIMATE_NAMES, self.estimates.tolist(), strict=True))


#: ``discretisation = auto`` keeps the paper's Euler form while every rate times h is at most
#: this (alpha h = 0.08 and eta h = 0.15 at 10 kHz with the paper's gains), else exact.
AUTO_EULER_LIMIT = 0.16


#: ``exact``: C4's RBF input low-pass at this fraction of the control rate when
#: ``rbf.input_cutoff_hz`` is 0 (filter pole z = exp(-0.2 pi) = 0.53). The network's steepest
#: feature, tanh(1000 x2h), makes the friction compensation a loop of gain ~ d f2h/d x2h h that
#: chatters at period 2 from 0.5 kHz without it (measured: 1.7 deg, 2.2 kV; 0.073 deg, 287 V
#: with it); at 1 kHz it lowers C4's RMSE by 10 %.
RBF_INPUT_CUTOFF_PER_RATE = 0.1


def resolve_discretisation(section: Mapping[str, Any]) -> str:
    """``controller.discretisation`` as it acts: ``euler`` or ``exact`` (``auto`` resolved by
    :data:`AUTO_EULER_LIMIT` on alpha, ESO-2's omega, the DO's omega, K and eta times h)."""
    disc = str(section["discretisation"])
    if disc not in DISCRETISATIONS:
        raise ConfigError(f"controller.discretisation must be one of {DISCRETISATIONS}")
    if disc != "auto":
        return disc
    h = float(section["period"])
    rates = ("eso.alpha", "eso2.omega", "do.omega", "bsmc.k", "bsmc.eta")
    fast = max(float(section[k]) for k in rates)
    return "euler" if fast * h <= AUTO_EULER_LIMIT else "exact"


def matched_gain(gain: float, h: float) -> float:
    """The discrete equivalent (1 - exp(-gain h)) / h [1/s] of a first-order decay rate: an
    error the continuous law shrinks as exp(-gain t) shrinks by exp(-gain h) per period.
    Tends to ``gain`` as h -> 0; stays below 1/h (a forward step 1 - gain h stays in (0, 1))."""
    return gain if gain * h < 1e-12 else -math.expm1(-gain * h) / h


def _set_discretisation(cp: np.ndarray, section: Mapping[str, Any], h: float) -> None:
    """``controller.discretisation`` into ``cp``: in ``exact``, the current-form gains of ESO-1
    (alpha) and ESO-2 (omega) for period ``h``, the matched K, eta and DO omega, and C4's RBF
    input filter at :data:`RBF_INPUT_CUTOFF_PER_RATE` / h where none is set."""
    disc = resolve_discretisation(section)
    cp[CP_ESO_CURRENT] = float(disc == "exact")
    if disc != "exact":
        return
    mode = str(section["eso.f2h_mode"])
    if mode in ("semi_implicit", "zoh"):
        raise ConfigError(
            f"controller.eso.f2h_mode = {mode} is a form of the Euler ESO; with "
            "controller.discretisation = exact use omit, explicit or shifted"
        )
    cp[CP_L1_0 : CP_L1_3 + 1] = chain_current_gains(4, float(section["eso.alpha"]), h)
    cp[CP_L2_0 : CP_L2_2 + 1] = chain_current_gains(3, float(section["eso2.omega"]), h)
    cp[CP_K] = matched_gain(float(section["bsmc.k"]), h)
    cp[CP_ETA] = matched_gain(float(section["bsmc.eta"]), h)
    cp[CP_OMEGA_DO] = matched_gain(float(section["do.omega"]), h)
    if float(section["rbf.input_cutoff_hz"]) == 0.0:
        cp[CP_RBF_IN_A] = filter_coefficient(RBF_INPUT_CUTOFF_PER_RATE / h, h)


def _finite_voltage(u: float, name: str) -> float:
    u = float(u)
    if not math.isfinite(u):
        raise ValueError(f"{name} must be a finite voltage [V], got {u!r}")
    return u
