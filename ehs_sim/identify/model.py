"""What can be identified from angle and voltage, and the plant model simulated along a log.

With x3 = A (P1 - P2) / J (spec section 1, paper eq. 5) the model from u to phi reads

    dphi = w
    dw   = x3 - (b1/J) w - (b2/J) tanh(kc w) - tau_load/J - (M g L / 2J) sin(phi)
    dx3  = [beta A^2 (1/V1 + 1/V2) / J] (Dp kp / A u - w - (Ct J / A^2) x3)

so the angle depends on the physical parameters only through the groups Dp kp / A (speed per
volt), beta A^2 / (J V0) (the hydraulic stiffness, omega_h^2), Ct J / A^2, b1 / J, b2 / J,
tau_load / J, M g L / J, and, weakly, A / V01 and A / V02 (the volumes' change with the angle).
Scaling J, A, Dp or V0 while keeping every group fixed leaves the angle unchanged: they are not
identifiable apart, and are held at their configured values; each free physical parameter then
stands for its group (:data:`GROUPS`). The simulation is the project's plant kernel
(:func:`ehs_sim.core.plant.plant_step`) stepped with the recorded voltage, tick by tick.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_control.core.jit import njit
from ehs_control.core.model import PHYSICAL_KEYS
from ehs_sim.core.plant import N_STATES, WORK_ROWS, plant_step

__all__ = ["DEFAULT_FREE", "GROUPS", "HELD_ALWAYS", "group_values", "simulate_segments"]

#: free parameter -> (the group it stands for with the others held, its formula)
GROUPS = {
    "pump_gain": ("speed_per_volt", "Dp kp / A [rad/s/V]"),
    "beta": ("hydraulic_stiffness", "beta A^2 (1/V01 + 1/V02) / J [1/s^2]"),
    "leak_coefficient": ("leak_time", "Ct J / A^2 [s]"),
    "viscous_friction": ("viscous_per_inertia", "b1 / J [1/s]"),
    "coulomb_friction": ("coulomb_per_inertia", "b2 / J [rad/s^2]"),
    "load_torque": ("load_per_inertia", "tau_load / J [rad/s^2]"),
    "link_mass": ("gravity_per_inertia", "M g L / (2 J) [rad/s^2]"),
}
#: tried unless told otherwise (load_torque too when the log has a load: --load-start); those
#: the log does not identify are held. The pump's speed per volt Dp kp / A is held: with it
#: free, the linear response's three coefficients cannot separate it from the leakage and the
#: viscous friction (its datasheet value is the one to configure).
DEFAULT_FREE = ("leak_coefficient", "viscous_friction", "coulomb_friction", "link_mass", "beta")
#: never fitted: any change of them is absorbed by the groups (see the module docstring)
HELD_ALWAYS = ("inertia", "area", "pump_displacement", "volume_1", "volume_2", "link_length",
               "gravity", "coulomb_sharpness")  # fmt: skip


def group_values(section: dict[str, float]) -> dict[str, float]:
    """The identifiable groups of a physical-parameter section (keys of PHYSICAL_KEYS)."""
    p = section
    a, j = p["area"], p["inertia"]
    return {
        "speed_per_volt": p["pump_displacement"] * p["pump_gain"] / a,
        "hydraulic_stiffness": p["beta"] * a * a * (1 / p["volume_1"] + 1 / p["volume_2"]) / j,
        "leak_time": p["leak_coefficient"] * j / (a * a),
        "viscous_per_inertia": p["viscous_friction"] / j,
        "coulomb_per_inertia": p["coulomb_friction"] / j,
        "load_per_inertia": p["load_torque"] / j,
        "gravity_per_inertia": 0.5 * p["link_mass"] * p["gravity"] * p["link_length"] / j,
    }


def key_index(name: str) -> int:
    """Index of a physical parameter in the ``PP_*`` vector."""
    return PHYSICAL_KEYS.index(name)


@njit(cache=True, nogil=True)  # (nogil: the Jacobian's columns run in threads)
def simulate_segments(
    pp: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    x0: np.ndarray,
    u: np.ndarray,
    ct: np.ndarray,
    tau: np.ndarray,
    h: float,
    integ: np.ndarray,
    angle_limit: float,
    out: np.ndarray,
) -> int:
    """The model's angle at every tick of each segment [starts[s], ends[s]) into ``out``.

    Segment s starts from x0[s] = (phi, w, P1 - P2); P1 = -P2 = (P1 - P2)/2 (only the
    difference acts). Per tick k: out[k] = phi(t_k), then u[k] held over the period with the
    leakage ct[k] and load tau[k] in force (as the engine does). ``integ`` = (substeps,
    newton_tol, error_tol, max_substeps, method: the index in ``ehs_sim.core.plant.METHODS``).
    A segment whose angle leaves ``angle_limit`` holds its
    last angle to its end. Returns the number of segments that left the range."""
    x = np.zeros(N_STATES)
    work = np.zeros((WORK_ROWS, N_STATES))
    jac = np.zeros((N_STATES, N_STATES))
    substeps, tol, err_tol, max_sub = int(integ[0]), integ[1], integ[2], int(integ[3])
    method = int(integ[4])
    left = 0
    for s in range(starts.size):
        x[0], x[1] = x0[s, 0], x0[s, 1]
        x[2], x[3] = 0.5 * x0[s, 2], -0.5 * x0[s, 2]
        k = starts[s]
        while k < ends[s]:
            out[k] = x[0]
            plant_step(
                x, u[k], ct[k], tau[k], pp, h, substeps, tol, err_tol, max_sub, work, jac, method
            )
            k += 1
            if not (math.isfinite(x[0]) and math.isfinite(x[1]) and abs(x[0]) < angle_limit):
                left += 1
                last = out[k - 1]
                while k < ends[s]:
                    out[k] = last
                    k += 1
    return left
