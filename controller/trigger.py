"""The periodic event trigger (eq:petc_mechanism, eq:petc_not_triggered_value).

Checked only at monitoring instants t = l h. Between events the applied input
u is held (zero-order hold). An event happens at t = 0, and at t = l h > t_k
iff ||u_c(lh) - u|| >= alpha ||u|| + beta(lh), with
beta(t) = beta0 (T - t) for t < T and 0 after.
"""

from __future__ import annotations

import numpy as np

from .params import TriggerParams

__all__ = ["beta", "threshold", "is_event"]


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
