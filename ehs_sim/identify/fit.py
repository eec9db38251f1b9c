"""The fit: scipy's least squares on the output error, confidence intervals from its Jacobian.

Levenberg-Marquardt (MINPACK, ``least_squares(method="lm")``) over z = [log theta, the
segments' initial states], so every physical parameter stays positive. Covariance (the classical
nonlinear-least-squares estimate, as ``greyest`` reports it): cov = s^2 (J^T J)^-1 with
s^2 = SSR / (m - n), J the residuals' Jacobian at the optimum over all unknowns (the segments'
initial states included); the 95 % interval of theta_i is +-1.96 sigma_i. A free parameter is
*degenerate* where J^T J (columns scaled to unit norm) has a direction with an eigenvalue
below :data:`DEGENERATE` times the largest and a share above 0.1 on it: the data cannot tell
it from the others.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ehs_sim.identify.problem import Problem

__all__ = ["DEGENERATE", "Z95", "FitResult", "covariance", "degenerate_at", "fit"]

DEGENERATE = 1e-10
Z95 = 1.959964


@dataclass
class FitResult:
    theta: np.ndarray  # multipliers of the free parameters' start values
    std: np.ndarray  # sigma of theta (inf where degenerate)
    degenerate: list[str]
    rms: float  # residual RMS [rad]
    x0: np.ndarray  # the segments' initial states (phi, w, P1 - P2)
    iterations: int
    simulations: int
    wall_s: float
    status: str


def covariance(
    jac: np.ndarray, residuals: np.ndarray, names: list[str]
) -> tuple[np.ndarray, list[str]]:
    """(sigma of every unknown, the free ones in a degenerate direction); the first
    ``len(names)`` columns of ``jac`` are the free parameters."""
    m, n = jac.shape
    s2 = float(residuals @ residuals) / max(m - n, 1)
    scale = np.linalg.norm(jac, axis=0)
    dead = scale == 0.0
    scale[dead] = 1.0
    info = (jac / scale).T @ (jac / scale)
    vals, vecs = np.linalg.eigh(info)
    weak = vals < DEGENERATE * max(float(vals.max()), 1e-300)
    degenerate = set(np.flatnonzero(dead[: len(names)]).tolist())
    for v in vecs[:, weak].T:
        degenerate |= set(np.flatnonzero(np.abs(v[: len(names)]) > 0.1).tolist())
    keep = ~weak
    inv = (vecs[:, keep] / vals[keep]) @ vecs[:, keep].T
    std = np.sqrt(np.maximum(np.diag(inv), 0.0) * s2) / scale
    std[sorted(degenerate)] = math.inf
    return std, [names[i] for i in sorted(degenerate)]


def fit(problem: Problem, theta0: np.ndarray, max_iterations: int = 20) -> FitResult:
    """Output-error fit of ``problem`` from ``theta0`` (the segments' states from the data)."""
    start = time.perf_counter()
    nf = problem.n_free
    jacobians = [0]

    def residuals(z: np.ndarray) -> np.ndarray:
        return problem.residuals(_physical(z, nf))

    def jacobian(z: np.ndarray) -> np.ndarray:
        jacobians[0] += 1
        zz = _physical(z, nf)
        jac = problem.jacobian(zz)
        jac[:, :nf] *= zz[:nf]  # d/d log theta
        return jac

    theta0 = np.asarray(theta0, float)
    z0 = problem.join(theta0, problem.initial_states(theta0))
    z0[:nf] = np.log(theta0)
    res = least_squares(
        residuals, z0, jac=jacobian, method="lm", x_scale="jac",
        max_nfev=max_iterations * 3, xtol=1e-8, ftol=1e-8, gtol=1e-10,
    )  # fmt: skip
    zz = _physical(res.x, nf)
    jac = jacobian(res.x)
    std_log, degenerate = covariance(jac, res.fun, list(problem.free))
    theta = zz[:nf]
    _, x0 = problem.split(zz)
    return FitResult(
        theta=theta,
        std=std_log[:nf] * theta,  # sigma of theta from that of log theta
        degenerate=degenerate,
        rms=float(np.sqrt(np.mean(res.fun**2))),
        x0=x0,
        iterations=jacobians[0],
        simulations=problem.evaluations,
        wall_s=time.perf_counter() - start,
        status=str(res.message),
    )


def degenerate_at(problem: Problem, theta: np.ndarray) -> list[str]:
    """The free parameters the data cannot tell apart at ``theta`` (the segments' states from
    the data): one Jacobian, before any fit (:func:`covariance`'s rule)."""
    z = problem.join(theta, problem.initial_states(theta))
    jac = problem.jacobian(z)
    jac[:, : problem.n_free] *= theta
    return covariance(jac, problem.residuals(z), list(problem.free))[1]


#: |log theta| at most this: a trial step of the optimiser beyond it meets the clamp, not an
#: overflow (theta within 1e-9 .. 1e9 of the start)
_LOG_BOUND = 20.0


def _physical(z: np.ndarray, nf: int) -> np.ndarray:
    out = z.copy()
    out[:nf] = np.exp(np.clip(z[:nf], -_LOG_BOUND, _LOG_BOUND))
    return out
