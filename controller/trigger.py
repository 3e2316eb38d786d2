"""The periodic event trigger (eq:petc_mechanism, eq:petc_not_triggered_value).

Checked only at monitoring instants t = l h. Between events the applied input
u is held (zero-order hold). An event happens at t = 0, and at t = l h > t_k
iff ||u_c(lh) - u|| >= alpha ||u|| + beta(lh), with
beta(t) = beta0 (T - t) for t < T and 0 after.
"""

from __future__ import annotations

import numpy as np

from .params import TriggerParams

__all__ = ["beta", "threshold", "is_event", "held_input", "gap_and_threshold"]


def beta(t, beta0, T: float):
    """[N m] The decaying absolute threshold of eq:petc_mechanism: beta0 (T - t) before T, 0 after.

    Scalars give a float; arrays (of t, or of t and beta0 per instant) an array.
    """
    if np.ndim(t) == 0 and np.ndim(beta0) == 0:
        return float(beta0) * (T - float(t)) if t < T else 0.0
    t = np.asarray(t, dtype=float)
    return np.where(t < T, np.asarray(beta0, dtype=float) * (T - t), 0.0)


def threshold(trig: TriggerParams, T: float, t: float, u: np.ndarray) -> float:
    """[N m] alpha ||u|| + beta(t), the right-hand side of the trigger test."""
    return trig.alpha * float(np.linalg.norm(u)) + beta(t, trig.beta0, T)


def held_input(u_c: np.ndarray, event: np.ndarray, u_before: np.ndarray) -> np.ndarray:
    """[N m] (M, n) The input u held just before each of M monitoring instants (eq:petc_mechanism).

    Between events the applied input is the last transmitted u_c (zero-order
    hold): before row j it is u_c at the last event strictly before j, or
    ``u_before`` if the rows hold no earlier event.

    Args:
        u_c: [N m] (M, n) The law's output at the instants.
        event: (M,) bool, whether u_c was transmitted there.
        u_before: [N m] (n,) The input held before the first row (zeros before a run's first event).
    """
    u_c = np.asarray(u_c, dtype=float)
    event = np.asarray(event, dtype=bool)
    u_before = np.asarray(u_before, dtype=float)
    m = u_c.shape[0]
    ev = np.flatnonzero(event)
    last = np.searchsorted(ev, np.arange(m), side="left") - 1  # the last event before each row, or -1
    if not ev.size:
        return np.broadcast_to(u_before, u_c.shape).copy()
    return np.where((last >= 0)[:, None], u_c[ev[np.maximum(last, 0)]], u_before)


def gap_and_threshold(
    u_c: np.ndarray, u: np.ndarray, t: np.ndarray, *, alpha: float | np.ndarray, beta0: float | np.ndarray, T: float
) -> tuple[np.ndarray, np.ndarray]:
    """Both sides of the trigger test of eq:petc_mechanism at M monitoring instants.

    An event happens at lh iff ``gap >= threshold``, with
    ``gap = ||u_c(lh) - u||`` and ``threshold = alpha ||u|| + beta(lh)``
    (:func:`threshold` for one instant, :func:`beta`).

    Args:
        u_c: [N m] (M, n) The law's output at the instants.
        u: [N m] (M, n) The input held before each instant (:func:`held_input`).
        t: [s] (M,) The instants.
        alpha: The relative threshold; one value, or one per instant (retunes).
        beta0: [N m/s] Slope of the absolute threshold; one value, or one per instant.
        T: [s] Prescribed time, where beta vanishes.

    Returns:
        ``(gap, threshold)`` [N m], each (M,).
    """
    u_c = np.asarray(u_c, dtype=float)
    u = np.asarray(u, dtype=float)
    t = np.asarray(t, dtype=float)
    m = t.shape[0]
    gap = np.linalg.norm(u_c - u, axis=1)
    b = beta(t, np.broadcast_to(np.asarray(beta0, dtype=float), (m,)), T)
    return gap, np.asarray(alpha, dtype=float) * np.linalg.norm(u, axis=1) + b


def is_event(trig: TriggerParams, T: float, t: float, u_c: np.ndarray, u: np.ndarray, first: bool) -> bool:
    """Whether u is replaced by u_c at this monitoring instant.

    Args:
        trig: Trigger parameters; in ``time`` mode every instant is an event.
        T: [s] Prescribed time (beta vanishes at T).
        t: [s] The monitoring instant.
        u_c: [N m] The law's output at t.
        u: [N m] The input applied until now (the last transmitted u_c).
        first: True at t = 0, which is always an event (t_0 = 0).
    """
    if first or trig.mode == "time":
        return True
    return float(np.linalg.norm(u_c - u)) >= threshold(trig, T, t, u)
