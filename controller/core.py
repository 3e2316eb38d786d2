"""The PETC controller as one composed block: ``step(params, state, obs)``.

Parameters (:class:`~controller.params.PetcParams`) and state
(:class:`PetcState`) are separate values; :func:`step` returns a new state and
keeps nothing hidden (after Drake's systems framework). Call it at every
monitoring instant t = l h, l = 0, 1, 2, ...; between calls the caller holds
``output.u`` (zero-order hold).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from . import law as _law
from .params import PetcParams
from .trigger import beta, is_event

__all__ = ["Observation", "PetcState", "Output", "initial_state", "step"]


class Observation(NamedTuple):
    """What the controller sees at a monitoring instant."""

    t: float
    """[s] time since the start of the run"""
    q: np.ndarray
    """[rad] measured joint positions (n,)"""
    dq: np.ndarray
    """[rad/s] measured joint velocities (n,)"""
    q_r: np.ndarray
    """[rad] reference (n,)"""
    dq_r: np.ndarray
    """[rad/s] reference velocity (n,)"""


@dataclass(frozen=True)
class PetcState:
    """Controller state between monitoring instants.

    Attributes:
        e0, de0: [rad], [rad/s] e(0), e'(0), remembered from t = 0.
        chi: Adaptive state of eq:petc_control_policy at ``t_prev``, (2n,).
        xi_prev: [rad/s] xi at ``t_prev`` (held for the exact chi update).
        u: [N m] Input applied now: the last transmitted u_c.
        t_prev: [s] Last monitoring instant, or None before the first.
    """

    e0: np.ndarray
    de0: np.ndarray
    chi: np.ndarray
    xi_prev: np.ndarray
    u: np.ndarray
    t_prev: float | None = None


class Output(NamedTuple):
    """Everything one evaluation produces (logged by the loop)."""

    u: np.ndarray
    """[N m] input to apply from now on (u_c if event, else the held u)"""
    u_c: np.ndarray
    """[N m] the saturated law output S(tau_c) tau_c"""
    tau_c: np.ndarray
    """[N m] unsaturated law output"""
    chi: np.ndarray
    """chi used at this instant (2n,)"""
    xi: np.ndarray
    eps: np.ndarray
    deps: np.ndarray
    psi_lo: np.ndarray
    psi_hi: np.ndarray
    event: bool
    breach: bool
    """||xi|| >= omega"""
    beta: float
    """[N m] beta(t)"""


def initial_state(params: PetcParams, obs0: Observation) -> PetcState:
    """State before the first monitoring instant: e0, de0 from ``obs0`` (t = 0), chi(0) = 0, u = 0."""
    n = params.n
    return PetcState(
        e0=np.asarray(obs0.q - obs0.q_r, dtype=float).copy(),
        de0=np.asarray(obs0.dq - obs0.dq_r, dtype=float).copy(),
        chi=np.zeros(2 * n),
        xi_prev=np.zeros(n),
        u=np.zeros(n),
    )


def step(params: PetcParams, state: PetcState, obs: Observation) -> tuple[PetcState, Output]:
    """One monitoring instant: exact chi update, law, saturation, trigger.

    Args:
        params: Parameters in force at this instant.
        state: State after the previous instant (or :func:`initial_state`).
        obs: Measurement and reference at this instant.

    Returns:
        The new state and this instant's output.
    """
    lp = params.law
    first = state.t_prev is None
    chi = state.chi if first else _law.chi_update(state.chi, state.xi_prev, obs.t - state.t_prev, lp)
    err = _law.filtered_error(lp, obs.t, obs.q, obs.dq, obs.q_r, obs.dq_r, state.e0, state.de0)
    tau_c, breach = _law.barrier_torque(lp, err, chi)
    u_c = _law.saturate(tau_c, params.limits)
    event = is_event(params.trigger, lp.T, obs.t, u_c, state.u, first)
    u = u_c.copy() if event else state.u
    psi_lo, psi_hi = _law.constraint_box(lp, params.limits, obs.q_r, obs.dq_r, err)
    new_state = replace(
        state,
        chi=chi,
        xi_prev=err.xi,
        u=u,
        t_prev=obs.t,
    )
    out = Output(
        u=u,
        u_c=u_c,
        tau_c=tau_c,
        chi=chi,
        xi=err.xi,
        eps=err.eps,
        deps=err.deps,
        psi_lo=psi_lo,
        psi_hi=psi_hi,
        event=event,
        breach=breach,
        beta=0.0 if params.trigger.mode == "time" else beta(obs.t, params.trigger.beta0, lp.T),
    )
    return new_state, out
