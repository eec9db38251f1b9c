"""The safety layers' parameters (:mod:`ehs_control.core.safety`, docs/safety-parameters.md):
the command envelope and watchdogs of the controller side (``controller.safety.*``), the
actuator side every driver declares in its own section (``<driver>.safety.*``, with the sensor
plausibility check ``safety.motion.*``), and the actuator streams' authentication (``auth.*``)."""

from __future__ import annotations

from collections.abc import Mapping

from ehs_control.core.model_params import physical_params
from ehs_control.core.params.schema import Param

__all__ = ["AUTH", "CONTROLLER_SAFETY", "DRIVER_SAFETY", "SLEW_LIMIT_V_PER_S", "VOLTAGE_LIMIT_V"]

#: Default command envelope of the node stack (both sides). Above every voltage the paper's
#: laws command on its two trajectories (offline engine, default noise: at most 817 V, C4 on
#: the high one; 99.9 % of ticks below 301 V), so the reproduction is unchanged, and finite,
#: so that a bug upstream cannot command kilovolts. A real pump's parameter file sets its
#: drive's own figures. The slew bound lets one period swing the whole envelope: it catches
#: non-physical numbers, not fast laws (C4 chatters at up to 1.4e7 V/s; a slew limit that bites
#: changes the law's behaviour and the node runs would no longer equal the offline engine's).
VOLTAGE_LIMIT_V = 1000.0
SLEW_LIMIT_V_PER_S = 2.0 * VOLTAGE_LIMIT_V / 1.0e-4


def _limits(role: str) -> list[Param]:
    """Voltage and slew-rate limits, enforced by the controller node and the actuator side."""
    return [
        Param(
            "safety.voltage_limit",
            VOLTAGE_LIMIT_V,
            f"{role}: |u| above this is clamped (the paper's laws reach 817 V at most; "
            ".inf = off, as in the paper)",
            "V",
            0.0,
            None,
            True,
            allow_inf=True,
        ),
        Param(
            "safety.slew_limit",
            SLEW_LIMIT_V_PER_S,
            f"{role}: |du/dt| above this is limited (the paper's laws chatter at up to "
            "1.4e7 V/s; .inf = off)",
            "V/s",
            0.0,
            None,
            True,
            allow_inf=True,
        ),
    ]


#: The actuator streams' authentication (docs/security.md): every node on /ehs/angle and
#: /ehs/pump_voltage (the controller, every driver node) declares these.
AUTH: list[Param] = [
    Param(
        "auth.key_file",
        "",
        "file holding the stack's shared HMAC key (hex text, mode 0600, refused if group/other "
        "may read it); '' = ~/.config/ehs/stack.key, created on first use; ehs up makes one "
        "per run",
    ),
    Param(
        "auth.insecure",
        False,
        "send and accept the actuator streams without a message authentication code (session "
        "token only; anyone on the domain who reads the token can move the pump): for a "
        "driver that cannot sign, never in production",
    ),
]

#: Controller-side safety settings.
CONTROLLER_SAFETY: list[Param] = [
    *_limits("controller node"),
    Param(
        "safety.angle_limit",
        1.2,
        "controller node: a measured |angle| above this is invalid (as is a non-finite one)",
        "rad",
        0.0,
        None,
        True,
    ),
    Param(
        "safety.max_rate",
        50.0,
        "controller node: a measured angle moving faster than this since the last valid one "
        "is invalid (the plant reaches 46 rad/s open loop at the 1000 V envelope)",
        "rad/s",
        0.0,
        None,
        True,
    ),
    Param(
        "safety.rate_margin",
        0.01,
        "controller node: allowance for noise and quantisation on top of safety.max_rate "
        "(100x the per-sample noise at noise power 1e-12)",
        "rad",
        0.0,
    ),
    Param(
        "safety.stamp_tolerance",
        1.0e-3,
        "controller node: an angle stamped more than this ahead of its arrival (wall: the "
        "system clock; lockstep: of the tick expected next) is invalid",
        "s",
        0.0,
    ),
    Param(
        "safety.hold_ticks",
        10,
        "controller node: invalid samples replaced by the last valid one this many ticks, "
        "then fault",
        "",
        0,
    ),
    Param(
        "safety.measurement_timeout",
        0.25,
        "controller node (wall): newest angle older than this -> fault",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "safety.reference_timeout",
        0.5,
        "controller node: no reference spec (heartbeat) for this long -> fault",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "safety.saturation_time",
        0.5,
        "controller node: command pinned at safety.voltage_limit this long -> fault",
        "s",
        0.0,
        None,
        True,
    ),
]


def motion_figures(p: Mapping[str, float]) -> dict[str, float]:
    """The motion check's model figures (``safety.motion.*``, :class:`MotionCheck`) of a plant
    with the physical parameters ``p`` (the keys of ``controller.nominal.*``; spec section 1):
    ``speed_per_volt`` = Dp kp / A [rad/s/V], the no-load actuator speed per volt;
    ``hold_speed`` = Ct (b2 + tau_load + M g L / 2) / A^2 [rad/s], the speed the leakage
    swallows with the actuator still under the largest torque; ``leak_ratio`` = Ct b1 / A^2,
    the share of a speed change that viscous friction's pressure sends through the leak."""
    a2 = p["area"] ** 2
    torque = (
        p["coulomb_friction"]
        + p["load_torque"]
        + 0.5 * p["link_mass"] * p["gravity"] * (p["link_length"])
    )
    return {
        "speed_per_volt": p["pump_displacement"] * p["pump_gain"] / p["area"],
        "hold_speed": p["leak_coefficient"] * torque / a2,
        "leak_ratio": p["leak_coefficient"] * p["viscous_friction"] / a2,
    }


def _nominal_motion() -> dict[str, float]:
    """The motion check's defaults: :func:`motion_figures` of the schema's default physical
    parameters."""
    return motion_figures({q.name: q.default for q in physical_params("", "")})


def _motion_check() -> list[Param]:
    """Actuator-side sensor plausibility (``MotionCheck``): read-only once a node runs."""
    nominal = _nominal_motion()
    role = "actuator side, sensor plausibility"
    return [
        Param(
            "safety.motion.window",
            0.02,
            f"{role}: the measured angle's change over this window against the motion the "
            "applied voltage gives (a frozen, mis-scaled or reversed encoder -> fault, "
            "disarm); 0 = off",
            "s",
            0.0,
            1.0,
        ),
        Param(
            "safety.motion.speed_per_volt",
            round(nominal["speed_per_volt"], 6),
            f"{role}: the actuator's no-load speed per volt, Dp kp / A of the nominal model",
            "rad/s/V",
            0.0,
            None,
            True,
        ),
        Param(
            "safety.motion.hold_speed",
            round(nominal["hold_speed"], 4),
            f"{role}: the speed leakage may swallow with the actuator held still, Ct (b2 + "
            "tau_load + M g L / 2) / A^2 (143 V of pump command at the defaults)",
            "rad/s",
            0.0,
        ),
        Param(
            "safety.motion.leak_ratio",
            round(nominal["leak_ratio"], 4),
            f"{role}: the measured motion may fall short of the commanded one by this share of "
            "itself (viscous friction's pressure through the leak), Ct b1 / A^2",
            "",
            0.0,
        ),
        Param(
            "safety.motion.slack",
            0.02,
            f"{role}: allowance for compression of the oil, inertia, noise and quantisation",
            "rad",
            0.0,
        ),
        Param(
            "safety.motion.lag",
            0.0,
            f"{role}: how late a sample may be, on top of the driver's own delay (a bus cycle)",
            "s",
            0.0,
            1.0,
        ),
    ]


#: Actuator-side safety settings: every driver node (the simulated plant, a real pump driver)
#: declares these in its own section.
DRIVER_SAFETY: list[Param] = [
    *_limits("actuator side"),
    Param(
        "safety.command_timeout",
        0.25,
        "actuator side: no new command for this long (wall clock; lockstep: the controller "
        "gone this long) -> 0 V and disarm",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "safety.arm_on_start",
        False,
        "actuator side: start armed (simulation convenience; a real pump starts disarmed and "
        "is armed by the ~/arm service)",
    ),
    *AUTH,
    *_motion_check(),
]
