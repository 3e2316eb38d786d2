"""The adaptive barrier law at one monitoring instant.

Reference implementation in plain numpy: clear rather than fast. The
compiled closed loop (``server/engine/kernel.py``) must reproduce it, and a test
holds the two together.

Equations: eq:petc_transformed_error, eq:petc_filter (errors),
eq:petc_control_policy (law and chi), eq:petc_saturation_function (S).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .params import LawParams, Limits
from .tbg import tbg

__all__ = [
    "SQRT2",
    "BARRIER_FLOOR",
    "Errors",
    "filtered_error",
    "barrier_torque",
    "saturate",
    "chi_update",
    "J_times",
    "constraint_box",
]

SQRT2 = math.sqrt(2.0)
"""||J|| for J = [-I_n; I_n]."""

BARRIER_FLOOR = 1e-3
"""The barrier's denominator is max(omega - ||xi||, BARRIER_FLOOR * omega):
the law stays finite if a real run reaches ||xi|| >= omega (``docs/paper-map.md`` §2);
such instants are counted as barrier breaches."""


class Errors(NamedTuple):
    """Tracking errors at one instant, each shape (n,)."""

    e: np.ndarray
    """[rad] q - q_r"""
    de: np.ndarray
    """[rad/s] dq - dq_r"""
    eps: np.ndarray
    """[rad] eq:petc_transformed_error"""
    deps: np.ndarray
    """[rad/s] time derivative of eps"""
    xi: np.ndarray
    """[rad/s] eq:petc_filter"""
    r1: np.ndarray
    """[rad/s] p1' e0 + p2' de0, the TBG's share of de"""


def filtered_error(
    law: LawParams,
    t: float,
    q: np.ndarray,
    dq: np.ndarray,
    q_r: np.ndarray,
    dq_r: np.ndarray,
    e0: np.ndarray,
    de0: np.ndarray,
) -> Errors:
    """Transformed and filtered errors (eq:petc_transformed_error, eq:petc_filter).

    Args:
        law: Gains (K, T are used).
        t: [s] Time since the start of the run.
        q, dq: [rad], [rad/s] Measured state.
        q_r, dq_r: [rad], [rad/s] Reference at t.
        e0, de0: [rad], [rad/s] e(0) and e'(0), taken at t = 0.
    """
    g = tbg(t, law.T)
    e = q - q_r
    de = dq - dq_r
    eps = e - (g.p1 * e0 + g.p2 * de0)
    r1 = g.dp1 * e0 + g.dp2 * de0
    deps = de - r1
    xi = deps + law.K * eps
    return Errors(e, de, eps, deps, xi, r1)


def barrier_torque(law: LawParams, err: Errors, chi: np.ndarray) -> tuple[np.ndarray, bool]:
    """Unsaturated torque tau_c of eq:petc_control_policy, in its 0/0-free form.

    tau_c = -rho (Upsilon + ||J|| ||chi||) xi / (omega - ||xi||), with
    Upsilon = 4 max{1, ||eps||, ||deps||, ||eps|| ||deps||}.

    Returns:
        tau_c [N m] shape (n,), and whether ||xi|| >= omega (a barrier breach).
    """
    n_xi = float(np.linalg.norm(err.xi))
    n_eps = float(np.linalg.norm(err.eps))
    n_deps = float(np.linalg.norm(err.deps))
    upsilon = 4.0 * max(1.0, n_eps, n_deps, n_eps * n_deps)
    den = max(law.omega - n_xi, BARRIER_FLOOR * law.omega)
    gain = law.rho * (upsilon + SQRT2 * float(np.linalg.norm(chi))) / den
    return -gain * err.xi, n_xi >= law.omega


def saturate(tau_c: np.ndarray, limits: Limits) -> np.ndarray:
    """u_c = S(tau_c) tau_c of eq:petc_saturation_function: each joint clipped to [u_lo, u_hi]."""
    return np.clip(tau_c, limits.u_lo, limits.u_hi)


def J_times(xi: np.ndarray) -> np.ndarray:
    """J xi with J = [-I_n; I_n] (shape (2n,))."""
    return np.concatenate([-xi, xi])


def chi_update(chi: np.ndarray, xi_prev: np.ndarray, delta: float, law: LawParams) -> np.ndarray:
    """Exact solution of chi' = -gamma1 chi + gamma1 gamma2 J xi over ``delta`` with xi held.

    chi(t + delta) = exp(-gamma1 delta) chi(t) + (1 - exp(-gamma1 delta)) gamma2 J xi
    (eq:petc_control_policy, integrated exactly between monitoring instants with
    xi held; ``docs/paper-map.md`` §2).

    Args:
        chi: Adaptive state at the previous monitoring instant, shape (2n,).
        xi_prev: [rad/s] xi at that instant, shape (n,).
        delta: [s] Time since that instant.
        law: Gains (gamma1, gamma2).
    """
    a = math.exp(-law.gamma1 * delta)
    return a * chi + (1.0 - a) * law.gamma2 * J_times(xi_prev)


def constraint_box(
    law: LawParams, limits: Limits, q_r: np.ndarray, dq_r: np.ndarray, err: Errors
) -> tuple[np.ndarray, np.ndarray]:
    """The time-varying box psi_lo <= xi <= psi_hi that keeps q and dq in their limits.

    x_lo = q_lo - q_r, x_hi = q_hi - q_r, y_lo = dq_lo - dq_r, y_hi = dq_hi - dq_r,
    e1_lo = max(y_lo, eta (x_lo - e)), e1_hi = min(y_hi, eta (x_hi - e)),
    psi = e1 - (p1' e0 + p2' de0) + K eps (paper, section "Adaptive PETC Design").
    The law does not use the box; it is a diagnostic (``docs/paper-map.md`` §2).

    Returns:
        psi_lo, psi_hi [rad/s], shape (n,) each.
    """
    e1_lo = np.maximum(limits.dq_lo - dq_r, limits.eta * (limits.q_lo - q_r - err.e))
    e1_hi = np.minimum(limits.dq_hi - dq_r, limits.eta * (limits.q_hi - q_r - err.e))
    k_eps = law.K * err.eps
    return e1_lo - err.r1 + k_eps, e1_hi - err.r1 + k_eps
