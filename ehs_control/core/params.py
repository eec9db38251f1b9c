"""Declarative parameter schema, ROS 2 parameter-file loading and validation.

Every tunable number of the stack is declared exactly once here, with its type, default, unit,
allowed range and a one-line description (the ros2_control ``generate_parameter_library`` idea,
in Python). The same schema serves three readers:

- the offline engine, which loads ``config/*.yaml`` files and ``--set section.key=value`` overrides;
- the ROS nodes, which declare their parameters from it (descriptors carry the ranges) and validate
  every runtime change with :func:`validate_value`;
- ``config/ehs.yaml``, which is the schema's defaults written out (a test keeps them in sync).

Parameter files use the ROS 2 layout: ``<node name>: {ros__parameters: {...}}`` with nested
mappings flattened to dotted names, so ``plant: {ros__parameters: {noise: {power: 1e-13}}}`` sets
``plant.noise.power``. The sections are the node names ``plant``, ``controller``, ``trajectory``
and ``run`` (the last one holds run-level settings that no single node owns).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ehs_control.core.errors import ConfigError

__all__ = [
    "LAW_NAMES",
    "SCHEMA",
    "TRAJECTORY_KINDS",
    "Config",
    "Param",
    "load_config",
    "parse_override",
    "validate_value",
]

LAW_NAMES = ("ofnbsmc", "pid", "eso-bsmc", "dual-eso-bsmc", "model-bsc")
TRAJECTORY_KINDS = (
    "low", "high", "sine", "multisine", "p2p", "waypoints", "chirp", "prbs", "steps"
)  # fmt: skip
F2H_MODES = ("omit", "explicit", "semi_implicit", "zoh", "shifted")
#: How the laws C2-C4 are discretised (:mod:`ehs_control.core.observers`, docs/rates.md).
DISCRETISATIONS = ("auto", "euler", "exact")
CLOCK_MODES = ("sim", "wall")


def _ros(role: str) -> list[Param]:
    """Settings of the ROS node of a section (ignored by the offline engine)."""
    return [
        Param(
            "ros.clock_mode",
            "sim",
            f"{role}: sim = lockstep on simulated time, wall = real time",
            choices=CLOCK_MODES,
        ),
        Param("ros.record", "", f"{role}: write the node's full-rate record here (.npz)"),
    ]


def _wait_for_recorders(role: str) -> Param:
    return Param(
        "ros.wait_for_recorders",
        0,
        f"{role} (sim): hold tick 0 until this many recorders listen to its per-tick topics",
        "",
        0,
    )


class _Loader(yaml.SafeLoader):
    """YAML 1.1 safe loader that also reads ``1e-10`` (no dot) as a float, as YAML 1.2 does, and
    refuses a key given twice in one mapping (PyYAML keeps the last, rcl merges the blocks and
    ruamel raises: three readers, three answers)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:  # noqa: FBT001, FBT002
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base`: merged keys may repeat
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"key {key!r} given twice in one mapping (first on line {seen[key]})",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark.line + 1
            except TypeError:  # an unhashable key: PyYAML's own error follows
                continue
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$"
        r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$"
    ),
    list("-+0123456789."),
)


def _yaml_problem(err: yaml.YAMLError) -> str:
    """A YAML error in one line: where (line, column) and what."""
    mark = getattr(err, "problem_mark", None)
    what = getattr(err, "problem", None) or str(err).splitlines()[0]
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"{where}{what}"


def yaml_load(text: str) -> Any:
    """Parse YAML with the project's loader (floats like ``1e-10`` stay floats)."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    ``low``/``high`` are inclusive bounds unless ``low_open``/``high_open``; ``choices`` restricts
    strings. The type is that of ``default`` (float, int, bool, str, or a list of floats). Numbers
    must be finite; ``allow_inf`` admits ``+inf`` where it means "off" or "never" (a limit, a
    switch time), and needs ``high = None``. A node declares every parameter read-only: only
    the start value counts (:mod:`ehs_control.ros.node_params`).
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    allow_inf: bool = False

    def __post_init__(self) -> None:
        if self.allow_inf and self.high is not None:
            raise ValueError(f"{self.name}: allow_inf needs an unbounded range (high = None)")

    @property
    def kind(self) -> str:
        """The parameter's type name: ``float``, ``int``, ``bool``, ``str`` or ``float_list``."""
        if isinstance(self.default, bool):
            return "bool"
        if isinstance(self.default, int):
            return "int"
        if isinstance(self.default, float):
            return "float"
        if isinstance(self.default, str):
            return "str"
        return "float_list"

    def range_text(self) -> str:
        """Human-readable allowed range, used in error messages and the README table."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "str":
            return "any text"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if self.low_open or self.low is None else "["
        right = ")" if self.high_open or self.high is None else "]"
        return f"{left}{lo}, {hi}{right}"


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


def _physical(prefix: str, role: str) -> list[Param]:
    """The EHPS physical parameters (spec section 1, paper Tables 1-2) under ``prefix``."""
    p = prefix
    return [
        Param(f"{p}beta", 1.5e9, f"effective bulk modulus ({role})", "Pa", 0.0, None, True),
        Param(
            f"{p}pump_displacement",
            0.1544e-7,
            f"pump displacement Dp ({role})",
            "m^3/rad",
            0.0,
            None,
            True,
        ),
        Param(
            f"{p}pump_gain", 10.0, f"pump speed per volt kp ({role})", "rad/s/V", 0.0, None, True
        ),
        Param(
            f"{p}volume_1",
            7.368e-6,
            f"chamber 1 volume at phi = 0, V01 ({role})",
            "m^3",
            0.0,
            None,
            True,
        ),
        Param(
            f"{p}volume_2",
            7.368e-6,
            f"chamber 2 volume at phi = 0, V02 ({role})",
            "m^3",
            0.0,
            None,
            True,
        ),
        Param(
            f"{p}area",
            5.8422e-6,
            f"rotary actuator displacement A ({role})",
            "m^3/rad",
            0.0,
            None,
            True,
        ),
        Param(
            f"{p}leak_coefficient",
            4.267e-12,
            f"internal leakage Ct once leakage is on ({role})",
            "m^3/(s Pa)",
            0.0,
        ),
        Param(f"{p}inertia", 0.2, f"load inertia J ({role})", "kg m^2", 0.0, None, True),
        Param(f"{p}viscous_friction", 10.0, f"viscous friction b1 ({role})", "N m s/rad", 0.0),
        Param(f"{p}coulomb_friction", 10.0, f"Coulomb friction b2 ({role})", "N m", 0.0),
        Param(
            f"{p}coulomb_sharpness",
            1.0e4,
            f"tanh sharpness kc of the Coulomb term ({role})",
            "s/rad",
            0.0,
            None,
            True,
        ),
        Param(f"{p}link_mass", 0.1, f"linkage mass M ({role})", "kg", 0.0),
        Param(f"{p}link_length", 0.5, f"linkage length L ({role})", "m", 0.0),
        Param(f"{p}gravity", 9.81, f"gravitational acceleration ({role})", "m/s^2", 0.0),
        Param(f"{p}load_torque", 20.0, f"external load torque once the load is on ({role})", "N m"),
    ]


def _nominal_motion() -> dict[str, float]:
    """The motion check's defaults: :func:`ehs_control.core.safety.motion_figures` of the
    schema's default physical parameters."""
    from ehs_control.core.safety import motion_figures

    return motion_figures({q.name: q.default for q in _physical("", "")})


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


#: every driver's section has the motion check (the defaults need the physical parameters)
DRIVER_SAFETY.extend(_motion_check())

_PLANT: list[Param] = [
    *_physical("", "plant truth"),
    Param(
        "period", 1.0e-4, "plant step = control period (zero-order hold on u)", "s", 0.0, 0.1, True
    ),
    Param(
        "integrator.method",
        "rodas3",
        "plant integrator: rodas3 = Rosenbrock RODAS3 with step-size control inside the period "
        "(docs/integrator.md), sdirk3 = the former SDIRK3 with fixed substeps and period redo",
        choices=("rodas3", "sdirk3"),
    ),
    Param("integrator.substeps", 2, "sdirk3: substeps per control period", "", 1, 1000),
    Param(
        "integrator.error_tol",
        3.0e-9,
        "local error as the angle it becomes (docs/integrator.md); rodas3: per step, above it "
        "the step is retried shorter (must be > 0); sdirk3: per period, above it the period is "
        "redone with more substeps, 0 = fixed substeps",
        "rad",
        0.0,
    ),
    Param(
        "integrator.max_substeps",
        256,
        "most steps (rodas3: tried, sdirk3: substeps) error control may give one period",
        "",
        1,
        100000,
    ),
    Param(
        "integrator.newton_tol",
        1.0e-10,
        "sdirk3: Newton tolerance, relative to each state's scale",
        "",
        0.0,
        1.0e-3,
        True,
    ),
    Param(
        "scenario.leak_start",
        6.0,
        "time leakage switches on (S2); beyond the run = never",
        "s",
        0.0,
        allow_inf=True,
    ),
    Param(
        "scenario.load_start",
        12.0,
        "time the load torque switches on (S3)",
        "s",
        0.0,
        allow_inf=True,
    ),
    Param("initial.angle", 0.0, "initial angle phi(0)", "rad", -math.pi, math.pi),
    Param("initial.velocity", 0.0, "initial angular velocity", "rad/s"),
    Param("initial.p1", 0.0, "initial chamber 1 gauge pressure", "Pa"),
    Param("initial.p2", 0.0, "initial chamber 2 gauge pressure", "Pa"),
    Param(
        "limits.angle",
        1.2,
        "angle range the volumes stay positive in; leaving it stops the run",
        "rad",
        0.0,
        None,
        True,
    ),
    Param("noise.enabled", True, "add band-limited white noise to the measured angle"),
    Param(
        "noise.power",
        1.0e-15,
        "noise power (Simulink convention, variance = power/sample_time)",
        "rad^2 s",
        0.0,
    ),
    Param("noise.sample_time", 1.0e-4, "noise sample (hold) time", "s", 0.0, None, True),
    Param("noise.seed", 0, "seed of the noise generator", "", 0, 2**63 - 1),
    Param(
        "noise.quantisation_bits",
        0,
        "absolute encoder of this many bits over one turn: the measured angle (noise included) "
        "rounded to the nearest multiple of 2 pi / 2^bits rad (16 bits: 9.587e-5 rad); 0 = off",
        "bits",
        0,
        52,
    ),
    *_ros("plant node"),
    Param("ros.publish_truth", True, "plant node: publish the true state on /ehs/sim/truth"),
    Param(
        "ros.start_ns",
        0,
        "plant node (wall): system time [ns] of tick 0; 0 = the next period",
        "ns",
        0,
    ),
    Param("ros.clock_every", 10, "plant node (sim): publish /clock every N ticks", "", 1),
    Param(
        "ros.state_every",
        1,
        "plant node: publish /ehs/sim/truth and /ehs/driver/state every N ticks (while "
        "listened to; 0 = never)",
        "",
        0,
    ),
    Param(
        "ros.resend_timeout",
        0.05,
        "plant node (sim): re-send the angle if no command came within this wall time",
        "s",
        0.0,
        None,
        True,
    ),
    _wait_for_recorders("plant node"),
    Param(
        "ros.recorder_window",
        32,
        "plant node (sim, with recorders): run at most this many ticks ahead of the slowest "
        "recorder's acknowledged tick, so that no per-tick message can be lost",
        "",
        1,
        1000,
    ),
    Param(
        "ros.recorder_timeout",
        10.0,
        "plant node (sim, with recorders): stop waiting for a recorder that acknowledged "
        "nothing new for this long (wall time; logged as an error)",
        "s",
        0.0,
        None,
        True,
    ),
    *DRIVER_SAFETY,
    Param(
        "inject.kind",
        "none",
        "plant node, fault injection: what the published angle does from inject.at on",
        choices=("none", "nan", "out_of_range", "jump", "silence"),
    ),
    Param(
        "inject.drive_fault",
        "none",
        "the simulated CiA 402 drive (canopen402 driver): this drive fault from inject.at on",
        choices=("none", "over_current", "lost_heartbeat", "frozen_position", "bus_off"),
    ),
    Param(
        "inject.at",
        math.inf,
        "plant node, fault injection: from this simulated time",
        "s",
        0.0,
        allow_inf=True,
    ),
    Param("inject.ticks", 1, "plant node, fault injection: for this many ticks", "", 1),
]

_CONTROLLER: list[Param] = [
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
    *_physical("nominal.", "controller's nominal model"),
    *_ros("controller node"),
    Param(
        "ros.state_every",
        1,
        "controller node: publish /ehs/controller/state every N ticks (0 = never)",
        "",
        0,
    ),
    _wait_for_recorders("controller node"),
    Param(
        "ros.max_trajectory_points",
        5000,
        "controller node: a JointTrajectory on ~/joint_trajectory with more points is refused "
        "(counted, the reason logged); one within it is checked and tabulated in a worker "
        "process, never on the loop's thread",
        "",
        2,
        1_000_000,
    ),
    *CONTROLLER_SAFETY,
    *AUTH,
    Param(
        "driver",
        "topic",
        "controller node: 'topic' = the actuator side over the topic contract (another process);"
        " a driver plugin name (e.g. 'sim') = that driver in this process, one real-time loop",
    ),
    Param(
        "executive.spin_us",
        50.0,
        "in-process loop (wall): sleep to this long before each deadline, then spin",
        "us",
        0.0,
        1.0e5,
    ),
    Param(
        "executive.block_ticks",
        1000,
        "in-process loop (lockstep): run steady stretches as compiled blocks of this many "
        "ticks when the driver can (sim), each tick checked by the safety layers and the "
        "block cut where one would act (same result; 0 or 1 = every tick through Python)",
        "",
        0,
    ),
    Param(
        "executive.publish_every",
        10,
        "in-process loop: publish the per-tick topics every N ticks (0 = never; the log has all)",
        "",
        0,
    ),
    Param(
        "executive.mcap",
        "",
        "in-process loop: record every tick to this MCAP file from the ring ('' = no log)",
    ),
    Param(
        "executive.ring_size",
        65536,
        "in-process loop: rows the ring between the loop and its publisher/recorder holds",
        "",
        16,
        1 << 24,
    ),
    Param(
        "executive.switch_interval",
        1.0e-4,
        "in-process loop: Python's thread switch interval while it runs (how long another "
        "thread may hold the GIL before the loop gets it)",
        "s",
        1.0e-6,
        0.1,
    ),
    Param(
        "executive.rt_priority",
        0,
        "in-process loop: SCHED_FIFO priority of the loop thread (0 = normal scheduling)",
        "",
        0,
        99,
    ),
    Param(
        "executive.cpu",
        -1,
        "in-process loop: pin the loop thread to this CPU, and its streamer to the others "
        "(-1 = no pinning)",
        "",
        -1,
    ),
    Param("executive.lock_memory", False, "in-process loop: mlockall (no page faults)"),
]

_TRAJECTORY: list[Param] = [
    Param(
        "kind",
        "low",
        "reference: low/high = the paper's sines (T = 4 s / 2 s); waypoints = trajectory.file; "
        "chirp, prbs, steps = excitation for identification (docs/identification.md)",
        choices=TRAJECTORY_KINDS,
    ),
    Param("sine.amplitude", math.radians(30.0), "sine amplitude A0", "rad", 0.0, 1.2),
    Param("sine.period", 4.0, "sine period T (kind = sine)", "s", 0.0, None, True),
    Param("sine.offset", 0.0, "sine offset", "rad", -1.2, 1.2),
    Param("multisine.amplitudes", [0.3, 0.1, 0.05], "multi-sine amplitudes", "rad", 0.0, 1.2),
    Param("multisine.periods", [4.0, 1.3, 0.55], "multi-sine periods", "s", 0.0, None, True),
    Param("multisine.phases", [0.0, 0.7, 1.9], "multi-sine phases", "rad"),
    Param(
        "p2p.waypoints",
        [0.0, 0.4, -0.3, 0.2, 0.0],
        "point-to-point waypoints, visited in order",
        "rad",
        -1.2,
        1.2,
    ),
    Param(
        "p2p.move_time", 1.5, "duration of each septic (C3-continuous) move", "s", 0.0, None, True
    ),
    Param("p2p.dwell", 0.5, "rest at each waypoint", "s", 0.0),
    Param("chirp.amplitude", 0.2, "chirp amplitude (|offset| + amplitude <= 1.2)", "rad", 0.0, 1.2),
    Param("chirp.f0", 0.2, "chirp start frequency", "Hz", 0.0, 1000.0, True),
    Param("chirp.f1", 5.0, "chirp end frequency (linear sweep)", "Hz", 0.0, 1000.0, True),
    Param(
        "chirp.duration",
        20.0,
        "chirp sweep length T; offset at rest after it",
        "s",
        0.0,
        None,
        True,
    ),  # fmt: skip
    Param("chirp.taper", 0.5, "septic fade-in and fade-out of the chirp at each end", "s", 0.0),
    Param("chirp.offset", 0.0, "chirp operating point", "rad", -1.2, 1.2),
    Param("prbs.amplitude", 0.1, "PRBS level: offset +- amplitude", "rad", 0.0, 1.2),
    Param("prbs.offset", 0.0, "PRBS operating point", "rad", -1.2, 1.2),
    Param("prbs.bit_time", 0.25, "PRBS bit (clock) length", "s", 0.0, None, True),
    Param(
        "prbs.move_time", 0.1, "septic move between PRBS levels (<= bit_time)", "s", 0.0, None, True
    ),  # fmt: skip
    Param("prbs.order", 7, "PRBS register length: the bits repeat after 2^order - 1", "", 2, 16),
    Param("prbs.seed", 1, "PRBS register's initial state (not 0 mod 2^order)", "", 1, 65535),
    Param(
        "steps.amplitudes",
        [0.05, 0.15, 0.3],
        "steps: offset +a, back, -a, back, per amplitude",
        "rad",
        0.0,
        1.2,
    ),  # fmt: skip
    Param("steps.offset", 0.0, "steps' operating point", "rad", -1.2, 1.2),
    Param("steps.move_time", 0.3, "septic move of each step", "s", 0.0, None, True),
    Param("steps.dwell", 0.5, "rest after each step", "s", 0.0),
    Param(
        "file",
        "",
        "kind = waypoints: a CSV with a header row and columns t [s], position [rad], optional "
        "velocity [rad/s] and acceleration [rad/s^2], joined by quintic segments",
    ),
    Param("ros.clock_mode", "sim", "trajectory node: sim or wall", choices=CLOCK_MODES),
    Param(
        "ros.start_delay",
        1.0,
        "trajectory node (wall): the reference starts this long after it is published",
        "s",
        0.0,
    ),
    Param(
        "ros.start_ns",
        0,
        "trajectory node (wall): system time [ns] of the reference's t = 0; 0 = now + start_delay",
        "ns",
        0,
    ),
    Param(
        "ros.heartbeat_period",
        0.1,
        "trajectory node: re-publish the spec this often (the controller's reference watchdog)",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "ros.preview_rate",
        100.0,
        "rate of the /ehs/reference/preview samples",
        "Hz",
        0.0,
        None,
        True,
    ),
]

#: The ``canopen402`` driver (a CiA 402 drive over CANopen; ``ehs_control.driver.canopen402``)
#: and the simulated drive behind it (``ehs drive-sim``): the bus, the drive's scales, the
#: cycle, the heartbeats and the plausibility checks.
_CANOPEN: list[Param] = [
    Param(
        "period",
        1.0e-4,
        "canopen402 node shell: the loop period (in the controller's process its period rules)",
        "s",
        0.0,
        0.1,
        True,
    ),
    Param(
        "cycle",
        2.0e-4,
        "bus cycle: SYNC + RPDO + TPDO every this long, a multiple of the loop period; the "
        "newest sample is held between. 0.2 ms (5 kHz) is the slowest C4 with the paper's "
        "gains holds; classic CAN at 1 Mbit/s needs 1 ms or more (see README)",
        "s",
        0.0,
        1.0,
        True,
    ),
    Param(
        "bus.interface",
        "virtual",
        "python-can interface: virtual (in-process, with the simulated drive), socketcan, "
        "pcan, kvaser, ixxat, remote (python-can-remote: ehs drive-sim's server), ...",
    ),
    Param("bus.channel", "ehs", "python-can channel (can0, PCAN_USBBUS1, ws://127.0.0.1:54701/)"),
    Param("bus.bitrate", 1000000, "CAN bit rate (ignored by virtual and remote)", "bit/s", 10000),
    Param(
        "bus.simulate",
        True,
        "the drive is the simulated one (bus.interface virtual: started in this process; "
        "remote: ehs drive-sim's), and a run lasts run.duration; false = a drive of its own "
        "on the bus (ignored on a hardware interface)",
    ),
    Param("node_id", 5, "the drive's CANopen node id", "", 1, 127),
    Param("master_id", 127, "the driver's own node id (heartbeat COB-ID 0x700 + id)", "", 1, 127),
    Param("eds", "", "the drive's EDS file; '' = the simulated drive's (config/ehs_drive.eds)"),
    Param(
        "mode",
        "cyclic_sync_velocity",
        "mode of operation (0x6060): cyclic_sync_velocity (9: target applied on SYNC) or "
        "profile_velocity (3)",
        choices=("cyclic_sync_velocity", "profile_velocity"),
    ),
    Param(
        "velocity_per_volt",
        1000.0,
        "target velocity (0x60FF) units per commanded volt: the pump's speed per volt in the "
        "drive's velocity unit (at least 0.1: a unit of 10 V or finer; times "
        "canopen.safety.voltage_limit it must fit the 32-bit target and the drive's 0x607F)",
        "1/V",
        0.1,
        float(2**31 - 1),
    ),
    Param(
        "counts_per_rad",
        1.0e7,
        "position actual value (0x6064) counts per radian of the actuator angle (at least 100:"
        " a count of 10 mrad or finer; at most (2^31 - 1) / pi, half a turn each way fits the "
        "32-bit value)",
        "1/rad",
        100.0,
        float((2**31 - 1) // math.pi),
    ),
    Param("angle_offset", 0.0, "angle = counts / counts_per_rad + angle_offset", "rad"),
    Param(
        "heartbeat.producer_time",
        0.1,
        "the drive's heartbeat period, written to 0x1017 at start",
        "s",
        0.001,
        65.0,
    ),
    Param(
        "heartbeat.consumer_time",
        0.35,
        "no heartbeat from the drive for this long -> driver fault (0 = not watched)",
        "s",
        0.0,
    ),
    Param(
        "heartbeat.master_time",
        0.1,
        "the driver's own heartbeat period; the drive is told (0x1016) to stop after 3.5 of "
        "them missed (0 = none)",
        "s",
        0.0,
        65.0,
    ),
    Param(
        "pdo_timeout",
        0.05,
        "no TPDO from the drive for this long while cycling -> driver fault (bus-off, lost "
        "drive); wall clock",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "lockstep_timeout",
        2.0,
        "lockstep: wait this long for the TPDO that answers a SYNC, then driver fault",
        "s",
        0.0,
        None,
        True,
    ),
    Param(
        "frozen.timeout",
        0.5,
        "the position bit-identical this long while |u| >= frozen.voltage -> driver fault "
        "(a frozen encoder); 0 = not checked",
        "s",
        0.0,
    ),
    Param("frozen.voltage", 100.0, "see frozen.timeout", "V", 0.0),
    Param(
        "quick_stop.deceleration",
        1.0e4,
        "e-stop: the drive's quick-stop ramp (0x6085, written at start in velocity units/s), "
        "in commanded volts per second; the drive stays in quick stop active (0x605A = 6) "
        "until it reports the pump halted, then disable voltage",
        "V/s",
        0.0,
        None,
        True,
    ),
    Param(
        "quick_stop.timeout",
        0.5,
        "e-stop: disable voltage after this long in quick stop active even if the drive has "
        "not reported the pump halted",
        "s",
        0.0,
        None,
        True,
    ),
    Param("boot_timeout", 5.0, "at start: wait this long for the drive's SDO server", "s", 0.0),
    Param(
        "reset_on_open",
        True,
        "at start: NMT reset node, then wait (boot_timeout) for the drive's boot-up, so every "
        "session starts from the drive's power-on state (the simulated drive: its rig, plant "
        "included); false = take the drive as it is",
    ),
    Param(
        "ros.clock_mode",
        "wall",
        "canopen402 node shell: wall only (lockstep runs with the driver in the controller's "
        "process)",
        choices=("wall",),
    ),
    Param("ros.record", "", "canopen402 node shell: write its full-rate record here (.npz)"),
    Param(
        "ros.start_ns",
        0,
        "canopen402 node shell: system time [ns] of tick 0; 0 = the next period",
        "ns",
        0,
    ),
    Param(
        "ros.state_every",
        1,
        "canopen402 node shell: publish /ehs/driver/state every N ticks (0 = never)",
        "",
        0,
    ),
    *DRIVER_SAFETY,
]

_RUN: list[Param] = [
    Param("duration", 20.0, "length of a run", "s", 0.0, None, True),
    Param("metrics.transient", 1.0, "start-up transient left out of the S1 window", "s", 0.0),
    Param(
        "metrics.switch_settle",
        0.5,
        "time after each switch left out of the *_steady maxima",
        "s",
        0.0,
    ),
    Param(
        "miss_rate",
        0.0,
        "offline engine: expected fraction of control periods the controller misses (the pump "
        "holds the last voltage; the law catches up at the next period); at most "
        "miss_burst/(miss_burst+1)",
        "",
        0.0,
        1.0,
        False,
        True,
    ),
    Param(
        "miss_burst",
        1,
        "offline engine: consecutive control periods missed per miss event",
        "periods",
        1,
    ),
    Param("miss_seed", 0, "offline engine: seed of the missed-period schedule", "", 0, 2**63 - 1),
]

_RECORDER: list[Param] = [
    Param(
        "path",
        "",
        "recorder node: the MCAP file to write; '' = ehs_<date>-<time>.mcap here",
    ),
    Param(
        "topics",
        "",
        "recorder node: comma-separated topics to record; '' = every topic of the contract",
    ),
    Param(
        "chunk_size",
        1048576,
        "recorder node: an MCAP chunk is closed when its messages reach this size",
        "bytes",
        4096,
    ),
    Param(
        "flush_period",
        0.5,
        "recorder node: ... or when it is this old; bounds what a SIGKILL can lose",
        "s",
        0.01,
    ),
    Param(
        "nice",
        10,
        "recorder node: CPU niceness (0-19): on few cores the control loop comes first, the "
        "recorder catches up from its queue",
        "",
        0,
        19,
    ),
    Param(
        "queue_depth",
        10000,
        "recorder node: history depth of its per-tick subscriptions (1 s at 10 kHz)",
        "",
        1,
    ),
    Param(
        "ros.clock_mode",
        "sim",
        "recorder node: sim = log times from the run's simulated clock, wall = system time",
        choices=CLOCK_MODES,
    ),
    Param(
        "reliable_streams",
        False,
        "recorder node: subscribe the per-tick streams reliable, for the reliable writers of a "
        "lockstep run (ehs up sets it): every sample is repaired, none lost; a reliable "
        "reader does not match best-effort writers (wall mode, ehs replay)",
    ),
]

SCHEMA: dict[str, dict[str, Param]] = {
    "plant": {p.name: p for p in _PLANT},
    "controller": {p.name: p for p in _CONTROLLER},
    "trajectory": {p.name: p for p in _TRAJECTORY},
    "run": {p.name: p for p in _RUN},
    "recorder": {p.name: p for p in _RECORDER},
    "canopen": {p.name: p for p in _CANOPEN},
}


#: ROS 2 integer parameters are 64-bit.
_INT64 = (-(2**63), 2**63 - 1)
_INF_HINT = " (a number beyond 1.8e308 reads as inf)"


def _as_float(value: int | float) -> float:
    """``float(value)``; an integer beyond the float range becomes +-inf (not OverflowError)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _in_range(spec: Param, x: float) -> bool:
    if spec.low is not None and (x < spec.low or (spec.low_open and x == spec.low)):
        return False
    return not (spec.high is not None and (x > spec.high or (spec.high_open and x == spec.high)))


def validate_value(section: str, name: str, value: Any) -> Any:
    """Return ``value`` coerced to the declared type, or raise :class:`ConfigError`.

    Integers are accepted for float parameters; everything else must match the declared type.
    Numbers must be finite, except ``+inf`` where the parameter declares ``allow_inf`` (a limit
    at ``.inf`` is off, a scenario switch at ``.inf`` never happens); integers must fit 64 bits.
    """
    key = f"{section}.{name}"
    try:
        spec = SCHEMA[section][name]
    except KeyError:
        known = SCHEMA.get(section)
        if known is None:
            raise ConfigError(f"unknown section {section!r} (known: {', '.join(SCHEMA)})") from None
        close = [k for k in known if k.split(".")[-1] == name.split(".")[-1]]
        hint = f"; did you mean {section}.{close[0]}?" if close else ""
        raise ConfigError(f"unknown parameter {key!r}{hint}") from None
    kind = spec.kind
    allowed = spec.range_text()
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be a bool (true/false), got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise ConfigError(f"{key} must be {allowed}, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer in {allowed}, got {value!r}")
        if not _INT64[0] <= value <= _INT64[1]:
            raise ConfigError(f"{key} = {value!r} does not fit a 64-bit integer")
        if not _in_range(spec, value):
            raise ConfigError(f"{key} = {value!r} is outside the allowed range {allowed}")
        return value
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number in {allowed} [{spec.unit}], got {value!r}")
        x = _as_float(value)
        if not math.isfinite(x) and not (spec.allow_inf and x == math.inf):
            hint = _INF_HINT if math.isinf(x) else ""
            raise ConfigError(f"{key} must be finite, in {allowed}, got {x!r}{hint}")
        if not _in_range(spec, x):
            raise ConfigError(f"{key} = {x:g} is outside the allowed range {allowed} [{spec.unit}]")
        return x
    # float_list
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(f"{key} must be a non-empty list of numbers, got {value!r}")
    out = []
    for i, item in enumerate(value):
        x = math.nan if isinstance(item, bool) or not isinstance(item, (int, float)) else item
        x = _as_float(x)
        if not math.isfinite(x):
            raise ConfigError(f"{key}[{i}] must be a finite number, got {item!r}")
        if not _in_range(spec, x):
            raise ConfigError(f"{key}[{i}] = {x:g} is outside the allowed range {allowed}")
        out.append(x)
    return out


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


class Config:
    """A validated, complete set of parameters: ``cfg['controller']['bsmc.k']``.

    Build one with :func:`load_config`; it is never half-valid.
    """

    def __init__(self, values: Mapping[str, Mapping[str, Any]]) -> None:
        self._values = {s: dict(v) for s, v in values.items()}

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self._values[section]

    def get(self, dotted: str) -> Any:
        """Value of ``section.name``."""
        section, _, name = dotted.partition(".")
        return self._values[section][name]

    def replace(self, overrides: Iterable[str] | Mapping[str, Any]) -> Config:
        """A new Config with ``section.key=value`` strings or a ``{dotted: value}`` map applied."""
        values = {s: dict(v) for s, v in self._values.items()}
        items = (
            overrides.items() if isinstance(overrides, Mapping) else map(parse_override, overrides)
        )
        for dotted, value in items:
            section, _, name = dotted.partition(".")
            values.setdefault(section, {})
            values[section][name] = validate_value(section, name, value)
        return Config(values)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """Copy of all values, flat per section."""
        return {s: dict(v) for s, v in self._values.items()}

    def to_ros_yaml(self, comments: bool = True, namespace: str = "/") -> str:
        """The values as a ROS 2 parameter file, each key commented with unit, range and meaning.

        ``namespace``: the nodes' namespace (``/ehs1``); rcl gives a namespaced node only the
        entries keyed by its full name (``/ehs1/plant``), so the sections are keyed so."""
        lines: list[str] = []
        prefix = "" if namespace.strip("/") == "" else "/" + namespace.strip("/") + "/"
        for section, values in self._values.items():
            lines += [f"{prefix}{section}:", "  ros__parameters:"]
            # one block per group, in the order a group first appears: keys of one group that
            # are not adjacent in the schema would otherwise open the same block twice
            tree: dict[str, Any] = {}
            for name in values:
                *parents, leaf = name.split(".")
                node = tree
                for part in parents:
                    node = node.setdefault(part, {})
                node[leaf] = name

            _emit_block(lines, tree, values, section, comments)
        return "\n".join(lines) + "\n"


def _emit_block(
    lines: list[str],
    tree: dict[str, Any],
    values: dict[str, Any],
    section: str,
    comments: bool,
    depth: int = 0,
) -> None:
    """Append the YAML lines of ``tree`` (group -> subtree, leaf -> its flat name)."""
    pad = "    " + "  " * depth
    for key, child in tree.items():
        if isinstance(child, dict):
            lines.append(f"{pad}{key}:")
            _emit_block(lines, child, values, section, comments, depth + 1)
            continue
        text = f"{pad}{key}: {_yaml_scalar(values[child])}"
        spec = SCHEMA.get(section, {}).get(child)
        if comments and spec is not None:
            unit = f" [{spec.unit}]" if spec.unit else ""
            rng = "" if spec.kind == "bool" else f" {spec.range_text()}"
            text = f"{text:<44} # {spec.description}{unit}{rng}"
        lines.append(text)


_READ_AS_OTHER = re.compile(
    r"^(?:[-+]?\.?(?:nan|inf|infinity)|true|false|yes|no|on|off|y|n|null|~|"
    r"[-+]?(?:\d[\d_]*\.?\d*|\.\d+)(?:e[-+]?\d+)?)$",
    re.IGNORECASE,
)


def _yaml_scalar(value: Any) -> str:
    """A YAML literal that every YAML 1.1 reader (PyYAML, rcl) parses back to the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        text = repr(value)
        if "e" in text and "." not in text.split("e")[0]:
            mantissa, exp = text.split("e")
            text = f"{mantissa}.0e{exp}"
        return text
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    if isinstance(value, str):
        if _READ_AS_OTHER.match(value):  # rcl's YAML reads `nan`, `yes`, `1e3` as non-strings
            return "'" + value.replace("'", "''") + "'"
        return yaml.safe_dump(value, default_style=None).splitlines()[0].removesuffix(" ...")
    return str(value)


def register_section(name: str, params: Sequence[Param]) -> None:
    """Add the section of a node that is not part of this stack to the schema, so that its
    parameters are declared, validated and documented like ours. A third-party pump driver
    registers ``[*DRIVER_SAFETY, *its own]`` under its node name."""
    if name in SCHEMA:
        raise ConfigError(f"section {name!r} exists already")
    SCHEMA[name] = {p.name: p for p in params}


def sections_to_text(sections: Mapping[str, Mapping[str, Any]]) -> str:
    """YAML ``{section: {dotted key: value}}``: how nodes publish (and logs keep) their settings."""
    return yaml.safe_dump({s: dict(v) for s, v in sections.items()}, sort_keys=False)


def sections_from_text(text: str) -> dict[str, dict[str, Any]]:
    """Parse and validate :func:`sections_to_text` output; ``ConfigError`` names the bad key."""
    try:
        doc = yaml_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"parameter text is not YAML: {_yaml_problem(err)}") from err
    if not isinstance(doc, Mapping):
        raise ConfigError("parameter text must map section names to {key: value}")
    out: dict[str, dict[str, Any]] = {}
    for section, values in doc.items():
        if section not in SCHEMA or not isinstance(values, Mapping):
            raise ConfigError(f"unknown section {section!r} (known: {', '.join(SCHEMA)})")
        out[section] = {str(k): validate_value(section, str(k), v) for k, v in values.items()}
    return out


def defaults() -> Config:
    """The schema's defaults (equal to ``config/ehs.yaml``)."""
    return Config({s: {n: p.default for n, p in ps.items()} for s, ps in SCHEMA.items()})


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``section.key=value``; the value is read as YAML (``1e-3``, ``true``, ``[1, 2]``)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    dotted, _, raw = text.partition("=")
    dotted = dotted.strip()
    if dotted.endswith(":"):  # tolerate the ROS ``key:=value`` spelling
        dotted = dotted[:-1]
    if "." not in dotted:
        raise ConfigError(
            f"override {text!r}: the key must start with a section "
            f"({', '.join(SCHEMA)}), e.g. controller.bsmc.k=200"
        )
    try:
        value = yaml_load(raw) if raw.strip() else ""
    except yaml.YAMLError as err:
        msg = f"override {text!r}: cannot read the value as YAML: {_yaml_problem(err)}"
        raise ConfigError(msg) from err
    return dotted, value


def section_of_node_key(key: Any) -> str:
    """The schema section a node key of a ROS 2 parameter file names: ``plant``, ``/plant``,
    ``/ehs1/plant`` and ``/**/plant`` -> ``plant``; ``/**`` (or ``/ehs1/**``) -> ``**``."""
    return str(key).rstrip("/").rsplit("/", 1)[-1]


def read_param_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read one ROS 2 parameter file into ``{section: {dotted name: raw value}}``.

    Node names may carry a leading ``/`` and a namespace (``/ehs1/plant``, ``/**/plant``: a
    file for a namespaced stack reads the same); the ``/**`` wildcard applies to every section
    that declares the key. Unknown sections and keys are errors naming the file and the key.
    """
    path = Path(path)
    try:
        doc = yaml_load(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read parameter file {path}: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not a text (UTF-8) parameter file: {err.reason}") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {_yaml_problem(err)}") from err
    if doc is None:
        return {}
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{path}: top level must map node names to {{ros__parameters: ...}}")
    out: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        name = section_of_node_key(node)
        if name != "**" and name not in SCHEMA:
            raise ConfigError(f"{path}: unknown section {node!r} (known: {', '.join(SCHEMA)})")
        flat = _node_parameters(path, node, body)
        if name == "**":
            for key, value in flat.items():
                owners = [s for s in SCHEMA if key in SCHEMA[s]]
                if not owners:
                    raise ConfigError(f"{path}: unknown parameter '/**.{key}'")
                for s in owners:
                    out.setdefault(s, {})[key] = value
            continue
        out.setdefault(name, {}).update(flat)
    return out


def _node_parameters(path: Path, node: Any, body: Any) -> dict[str, Any]:
    """The flattened ``ros__parameters`` of one node entry of a parameter file."""
    if not isinstance(body, Mapping) or set(body) - {"ros__parameters"}:
        raise ConfigError(
            f"{path}: {node!r} must map to {{ros__parameters: {{key: value}}}}, got {body!r:.80}"
        )
    params = body.get("ros__parameters") or {}
    if not isinstance(params, Mapping):
        raise ConfigError(
            f"{path}: {node}.ros__parameters must map parameter names to values, got {params!r:.80}"
        )
    try:
        return _flatten(params)
    except RecursionError:
        raise ConfigError(f"{path}: {node}: nested too deeply (a recursive YAML alias?)") from None


def load_config(
    paths: Sequence[str | Path] = (),
    overrides: Iterable[str] = (),
    base: Config | None = None,
) -> Config:
    """Defaults (or ``base``), then each parameter file in order, then ``section.key=value``
    overrides.

    Raises :class:`ConfigError` naming the first offending key; nothing is half-applied.
    """
    values = (base or defaults()).as_dict()
    for path in paths:
        for section, flat in read_param_file(path).items():
            for name, raw in flat.items():
                try:
                    values[section][name] = validate_value(section, name, raw)
                except ConfigError as err:
                    raise ConfigError(f"{path}: {err}") from None
    return Config(values).replace(list(overrides))
