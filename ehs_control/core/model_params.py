"""The EHPS physical parameters (spec section 1, paper Tables 1-2), declared once and used twice:
as the simulated plant's truth (``plant.*``) and as the controller's nominal model
(``controller.nominal.*``), which :mod:`ehs_control.core.model` evaluates."""

from __future__ import annotations

from ehs_control.core.params.schema import Param

__all__ = ["physical_params"]


def physical_params(prefix: str, role: str) -> list[Param]:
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
