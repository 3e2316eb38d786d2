"""Metrics of a run, as the paper's tables report them (``docs/paper-map.md`` §4).

Pure functions of the run record's arrays (see ``server.engine.record``):

- transmission % = events / base samples x 100 (the paper's sample instants
  are the loop's), and events per monitoring instant;
- inter-event times t_{k+1} - t_k: min, mean (the paper's "average release
  period"), max;
- steady-state RMSE (t >= T) per joint of e in deg and of e' in deg/s,
  computed from what the controller measured (as on the robot);
- violations of the real limits on q, dq (plant state) and u, barrier
  breaches (||xi|| >= omega) and saturation, each with first and last time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .params import PetcParams

__all__ = ["summarize", "rmse_deg"]

_DEG = 180.0 / math.pi


def rmse_deg(x: np.ndarray, mask: np.ndarray) -> list[float]:
    """Per-column RMS of x[mask], converted from rad (or rad/s) to deg (or deg/s)."""
    if not np.any(mask):
        return [float("nan")] * x.shape[1]
    return [float(v) for v in np.sqrt(np.mean(x[mask] ** 2, axis=0)) * _DEG]


def _times(t: np.ndarray, bad: np.ndarray) -> dict[str, Any]:
    idx = np.nonzero(bad)[0]
    return {
        "count": int(idx.size),
        "first_s": float(t[idx[0]]) if idx.size else None,
        "last_s": float(t[idx[-1]]) if idx.size else None,
    }


def summarize(
    rec: Mapping[str, np.ndarray],
    params: PetcParams,
    *,
    changes: Sequence[tuple[int, PetcParams]] = (),
    settle_bound_rad: float = math.radians(1.0),
) -> dict[str, Any]:
    """Metrics of one run.

    Args:
        rec: Arrays ``t, q, dq, q_ref, dq_ref, u, mon_idx, u_c, event, xi`` and,
            with measurement noise, ``q_true, dq_true`` (shapes as in the run record).
        params: The parameters of the run (limits, T, omega, dt) at its start.
        changes: Retunes: (first monitoring row, parameters in force from
            there on), in order. Violations, saturation and barrier breaches
            are judged with the limits and omega in force at each sample and
            instant; T and dt must not change (they apply on reset).
        settle_bound_rad: [rad] Bound on ||e|| for ``settle_s``.

    Returns:
        A JSON-serialisable dict; see the module docstring. Keys used by
        outside tools: ``transmission_pct``, ``events``, ``samples``,
        ``monitoring_instants``, ``iet_min_s``, ``iet_mean_s``, ``iet_max_s``,
        ``rmse_q_deg``, ``rmse_dq_deg_s``, ``violations`` ({q, dq, u}),
        ``barrier_breaches``.
    """
    t = np.asarray(rec["t"])
    dt = params.dt
    T = params.law.T
    q, dq = np.asarray(rec["q"]), np.asarray(rec["dq"])
    q_true = np.asarray(rec["q_true"]) if "q_true" in rec else q
    dq_true = np.asarray(rec["dq_true"]) if "dq_true" in rec else dq
    e = q - np.asarray(rec["q_ref"])
    de = dq - np.asarray(rec["dq_ref"])
    u = np.asarray(rec["u"])
    mon_idx = np.asarray(rec["mon_idx"])
    event = np.asarray(rec["event"]).astype(bool)
    xi = np.asarray(rec["xi"])
    u_c = np.asarray(rec["u_c"])
    t_mon = t[mon_idx]

    n_samples = int(t.size)
    n_mon = int(mon_idx.size)
    t_ev = t_mon[event]
    n_ev = int(t_ev.size)
    iet = np.diff(mon_idx[event]) * dt  # from sample indices: no round-off of t
    steady = t >= T - 0.5 * dt

    q_bad = np.zeros(n_samples, dtype=bool)
    dq_bad = np.zeros(n_samples, dtype=bool)
    u_bad = np.zeros(n_samples, dtype=bool)
    sat = np.zeros(n_mon, dtype=bool)
    xi_norm = np.linalg.norm(xi, axis=1)
    omega = np.empty(n_mon)
    sets = [(0, params), *((int(j), p) for j, p in changes)]
    for s, (j0, p) in enumerate(sets):
        if p.law.T != T or p.dt != dt:
            raise ValueError(f"retune {s}: T and dt apply on reset only")
        j1 = sets[s + 1][0] if s + 1 < len(sets) else n_mon
        j0, j1 = min(j0, n_mon), min(j1, n_mon)
        k0 = 0 if s == 0 else (int(mon_idx[j0]) if j0 < n_mon else n_samples)
        k1 = int(mon_idx[j1]) if j1 < n_mon else n_samples
        lim = p.limits
        ks = slice(k0, k1)
        q_bad[ks] = np.any((q_true[ks] < lim.q_lo) | (q_true[ks] > lim.q_hi), axis=1)
        dq_bad[ks] = np.any((dq_true[ks] < lim.dq_lo) | (dq_true[ks] > lim.dq_hi), axis=1)
        u_bad[ks] = np.any((u[ks] < lim.u_lo - 1e-9) | (u[ks] > lim.u_hi + 1e-9), axis=1)
        js = slice(j0, j1)
        sat[js] = np.any((u_c[js] <= lim.u_lo + 1e-12) | (u_c[js] >= lim.u_hi - 1e-12), axis=1)
        omega[js] = p.law.omega
    breach = xi_norm >= omega
    e_norm = np.linalg.norm(e, axis=1)
    above = np.nonzero(e_norm > settle_bound_rad)[0]
    if above.size == 0:
        settle = 0.0
    elif above[-1] + 1 < n_samples:
        settle = float(t[above[-1] + 1])
    else:
        settle = None

    out: dict[str, Any] = {
        "samples": n_samples,
        "monitoring_instants": n_mon,
        "events": n_ev,
        "transmission_pct": 100.0 * n_ev / n_samples if n_samples else float("nan"),
        "events_per_monitoring_instant": n_ev / n_mon if n_mon else float("nan"),
        "events_transient": int(np.count_nonzero(t_ev < T - 0.5 * dt)),
        "events_steady": int(np.count_nonzero(t_ev >= T - 0.5 * dt)),
        "iet_min_s": float(iet.min()) if iet.size else None,
        "iet_mean_s": float(iet.mean()) if iet.size else None,
        "iet_max_s": float(iet.max()) if iet.size else None,
        "rmse_q_deg": rmse_deg(e, steady),
        "rmse_dq_deg_s": rmse_deg(de, steady),
        "violations": {
            "q": int(np.count_nonzero(q_bad)),
            "dq": int(np.count_nonzero(dq_bad)),
            "u": int(np.count_nonzero(u_bad)),
        },
        "violation_times": {"q": _times(t, q_bad), "dq": _times(t, dq_bad), "u": _times(t, u_bad)},
        "barrier_breaches": int(np.count_nonzero(breach)),
        "barrier_breach_times": _times(t_mon, breach),
        "saturated_instants": _times(t_mon, sat),
        "max_xi_over_omega": float(np.max(xi_norm / omega)) if n_mon else float("nan"),
        "max_abs_u": [float(v) for v in np.max(np.abs(u), axis=0)] if n_samples else [],
        "max_abs_e_steady_deg": float(np.max(np.abs(e[steady])) * _DEG) if np.any(steady) else None,
        "settle_bound_rad": settle_bound_rad,
        "settle_s": settle,
    }
    if "q_true" in rec:
        out["rmse_q_deg_true"] = rmse_deg(q_true - np.asarray(rec["q_ref"]), steady)
        out["rmse_dq_deg_s_true"] = rmse_deg(dq_true - np.asarray(rec["dq_ref"]), steady)
    return out
