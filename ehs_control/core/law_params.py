"""The control laws' parameters (:mod:`ehs_control.core.laws`, :mod:`ehs_control.core.observers`,
:mod:`ehs_control.core.rbf`): the law, its period and discretisation, the measurement filter and
every gain of C0-C4 (paper section 3, spec sections 2-4). They open the ``controller`` section
(:mod:`ehs_control.nodes.controller_params`)."""

from __future__ import annotations

from ehs_control.core.params.schema import Param

__all__ = ["DISCRETISATIONS", "F2H_MODES", "LAW_NAMES", "LAW_PARAMS"]

LAW_NAMES = ("ofnbsmc", "pid", "eso-bsmc", "dual-eso-bsmc", "model-bsc")
F2H_MODES = ("omit", "explicit", "semi_implicit", "zoh", "shifted")
#: How the laws C2-C4 are discretised (:mod:`ehs_control.core.observers`, docs/rates.md).
DISCRETISATIONS = ("auto", "euler", "exact")

#: The law, its period and discretisation, the filter and the gains, in file order.
LAW_PARAMS: list[Param] = [
    Param("law", "ofnbsmc", "control law", choices=LAW_NAMES),
    Param("period", 1.0e-4, "control period h", "s", 0.0, 0.1, True),
    Param(
        "discretisation",
        "auto",
        "C2-C4 in discrete time: euler (the paper's forward-Euler observers and its gains as "
        "given; diverges below about 3 kHz), exact (current-estimator ESOs with their poles at "
        "exp(-bandwidth h), the DO and K, eta matched to decay as exp(-gain h) per period, "
        "the RBF input filtered: correct at any period), auto (euler while every bandwidth and "
        "gain times h is <= 0.16, the paper's 10 kHz, else exact); docs/rates.md",
        choices=DISCRETISATIONS,
    ),
    Param("filter.cutoff_hz", 1.0e4, "first-order low-pass on the measurement; 0 = off", "Hz", 0.0),
    Param("saturation.enabled", False, "clip the pump voltage (off in the paper)"),
    Param(
        "saturation.voltage", 24.0, "voltage limit when saturation is enabled", "V", 0.0, None, True
    ),
    Param("pid.kp", 1000.0, "C1 proportional gain", "V/rad", 0.0),
    Param("pid.ki", 1000.0, "C1 integral gain", "V/(rad s)", 0.0),
    Param("pid.kd", 0.01, "C1 derivative gain", "V s/rad", 0.0),
    Param("bsmc.k", 300.0, "sliding-surface gain K (C0, C2-C4)", "1/s", 0.0),
    Param("bsmc.eta", 1500.0, "eps3 gain eta (C0, C2-C4)", "1/s", 0.0),
    Param("bsmc.lambda", 2.0, "sliding-surface slope lambda (C0, C2-C4)", "1/s", 0.0, None, True),
    Param(
        "eso.alpha", 800.0, "ESO-1 bandwidth alpha: poles (s + alpha)^4", "rad/s", 0.0, None, True
    ),
    Param(
        "eso.f2h_mode",
        "omit",
        "how C4's RBF estimate enters ESO-1: omit, explicit (eq. 8), semi_implicit (x2h row "
        "implicit), zoh (exact ZOH step, network implicit), shifted (law reads x3h - f2h); "
        "docs/eso-study.md",
        choices=F2H_MODES,
    ),
    Param("eso2.omega", 800.0, "C3 ESO-2 bandwidth: poles (s + omega)^3", "rad/s", 0.0, None, True),
    Param("do.omega", 50.0, "C4 disturbance-observer gain omega", "rad/s", 0.0, None, True),
    Param("rbf.gamma", 1.25e4, "C4 RBF adaptation gain gamma", "", 0.0),
    Param("rbf.zeta", 0.1, "C4 RBF leakage (sigma-modification) zeta", "1/s", 0.0),
    Param("rbf.sigma", 2.0, "C4 RBF node width", "", 0.0, None, True),
    Param("rbf.initial_weight", 0.1, "C4 RBF initial weights", ""),
    Param(
        "rbf.weight_bound",
        30.0,
        "C4 RBF weights projected onto the box |xi_j| <= this (xi in rad/s^2); 0 = unbounded "
        "(the paper's); 30 keeps C4 stable with a sane voltage at noise 1e-13-1e-12 over 120 s "
        "and moves C4's RMSE at 1e-15 by < 0.3 % (README, Noise)",
        "rad/s^2",
        0.0,
    ),
    Param(
        "rbf.gamma_obs",
        0.0,
        "C4 RBF observer-residual adaptation: dxi += gamma_obs 6 alpha^2 (y - x1h) phi, the x2h "
        "row's innovation (needs f2h in ESO-1); 0 = the paper's eq. 32 only",
        "1/s",
        0.0,
    ),
    Param(
        "rbf.normalised_input",
        False,
        "C4 RBF feature 0 = x2h / S against centres j/10 (S = rbf.speed_scale or the peak "
        "speed) instead of x2h against S j/10 (the paper's)",
    ),
    Param(
        "rbf.tanh_gain_scale",
        1.0,
        "C4 RBF: multiplies the tanh gains 1, 10, 100, 1000 of features 1-4 (1 = the paper's)",
        "",
        0.0,
        None,
        True,
    ),
    Param(
        "rbf.input_cutoff_hz",
        0.0,
        "C4 RBF input: first-order low-pass of x2h at this cut-off; 0 = x2h itself in the euler "
        "form, 0.1 x the control rate in the exact form (controller.discretisation)",
        "Hz",
        0.0,
    ),
    Param(
        "rbf.slope_in_dx3d",
        False,
        "include (d f2h/d x2h) dx2 in C4's analytic dx3d (the spec's full derivative; off by "
        "default: it diverges at noise 1e-13, README)",
    ),
    Param(
        "catch_up.observer_input",
        "law",
        "a late wake-up's missed periods advance the observers with: law = the law's own "
        "voltage at the interpolated angles (measured the more robust, README), held = the "
        "voltage the pump held",
        choices=("law", "held"),
    ),
    Param(
        "rbf.speed_scale",
        0.0,
        "velocity spread of RBF centres; 0 = the reference's peak speed",
        "rad/s",
        0.0,
    ),
]
