"""Metrics of a run, as the paper's tables report them (``docs/paper-map.md`` §4).

Pure functions of the run record's arrays (see ``server.engine.record``):

- transmission % = events / base samples x 100 (the paper's sample instants
  are the loop's), and events per monitoring instant;
- inter-event times t_{k+1} - t_k: min, mean (the paper's "average release
  period"), max;
- steady-state RMSE (t >= T) per joint of e in deg and of e' in deg/s,
  computed from what the controller measured (as on the robot);
- violations of the real limits on q, dq (plant state) and u, barrier
  breaches (||xi|| >= omega) and saturation, each with first and last time;
  the violations at t >= T alone (``violations_steady``: after the
  prescribed-time transient);
- the control effort ``u_energy`` = sum over base samples of ||u||^2 dt
  [N^2 m^2 s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .params import PetcParams

__all__ = ["summarize", "RunningMetrics", "rmse_deg"]

_DEG = 180.0 / math.pi


def rmse_deg(x: np.ndarray, mask: np.ndarray) -> list[float]:
    """Per-column RMS of x[mask], converted from rad (or rad/s) to deg (or deg/s)."""
    if not np.any(mask):
        return [float("nan")] * x.shape[1]
    return [float(v) for v in np.sqrt(np.mean(x[mask] ** 2, axis=0)) * _DEG]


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
    return RunningMetrics(params, settle_bound_rad=settle_bound_rad).feed(rec, changes).result()


class RunningMetrics:
    """:func:`summarize` of a run that grows: each :meth:`feed` reads only the rows added since the last.

    A live run's metrics cost a pass over the whole record each time when
    computed afresh (about 30 ms for 60 s at 1 kHz); fed as the run grows,
    a refresh costs only its new rows. The sums, counts, extrema and
    first/last times of :func:`summarize` are kept per row range; a result
    equals :func:`summarize` of the rows fed so far (to rounding of the sums).

    Args:
        params: The run's parameters at its start (as :func:`summarize`).
        settle_bound_rad: [rad] As :func:`summarize`.

    Rows below the counts fed must not change (the run record's rows are
    final once written). A retune that takes effect at a row already fed
    with other parameters starts the sums over from the first row.
    """

    def __init__(self, params: PetcParams, *, settle_bound_rad: float = math.radians(1.0)) -> None:
        self.params = params
        self.settle_bound_rad = float(settle_bound_rad)
        self._restart()

    def _restart(self) -> None:
        self._k = 0  # samples fed
        self._j = 0  # monitoring rows fed
        self._starts: list[tuple[int, int]] = []  # (first sample, first row) of each parameter set fed
        self._rec: Mapping[str, np.ndarray] | None = None
        self._noisy = False
        self._n_ev = self._ev_transient = 0
        self._last_ev = -1  # sample index of the last event
        self._iet = [0, math.inf, -math.inf, 0.0]  # count, min, max, sum [s]
        self._sq: dict[str, Any] = dict.fromkeys(("e", "de", "e_true", "de_true"), 0.0)  # per-joint sums of squares
        self._n_steady = 0
        self._bad = {k: [0, -1, -1] for k in ("q", "dq", "u", "breach", "sat")}  # count, first, last index
        self._bad_steady = dict.fromkeys(("q", "dq", "u"), 0)  # samples at t >= T out of the limits
        self._u_sq = 0.0  # sum over samples of ||u||^2
        self._max_ratio = -math.inf
        self._max_u: np.ndarray | None = None
        self._max_e_steady = -math.inf
        self._last_above = -1  # last sample with ||e|| > settle bound

    def _sets(
        self, mon_idx: np.ndarray, n_samples: int, changes: Sequence[tuple[int, PetcParams]]
    ) -> list[tuple[int, int, PetcParams]]:
        """(first sample, first row, parameters) of each parameter set, as :func:`summarize` splits them."""
        n_mon = int(mon_idx.size)
        T, dt = self.params.law.T, self.params.dt
        out = [(0, 0, self.params)]
        for s, (j, p) in enumerate(changes, start=1):
            if p.law.T != T or p.dt != dt:
                raise ValueError(f"retune {s}: T and dt apply on reset only")
            j = min(int(j), n_mon)
            out.append((int(mon_idx[j]) if j < n_mon else n_samples, j, p))
        return out

    def feed(self, rec: Mapping[str, np.ndarray], changes: Sequence[tuple[int, PetcParams]] = ()) -> RunningMetrics:
        """Read the rows of ``rec`` (the run's arrays up to its counts) not read yet; returns self.

        Args:
            rec: As for :func:`summarize`: the same run, with as many or more rows than last time.
            changes: Retunes, as for :func:`summarize` (all of them so far).
        """
        t = np.asarray(rec["t"])
        mon_idx = np.asarray(rec["mon_idx"])
        n_samples, n_mon = int(t.size), int(mon_idx.size)
        if n_samples < self._k or n_mon < self._j or ("q_true" in rec) != self._noisy and self._k:
            self._restart()  # another (shorter) record: not the run fed so far
        sets = self._sets(mon_idx, n_samples, changes)
        # A set whose start moved below what was fed (a retune dated into rows read with
        # other limits) invalidates the sums: start over. Sets that start past the fed rows are new.
        fed = [(k, j) for k, j, _ in sets if k < self._k or j < self._j]
        if fed != self._starts:
            self._restart()
            sets = self._sets(mon_idx, n_samples, changes)
        self._rec, self._noisy = rec, "q_true" in rec
        k0, j0 = self._k, self._j
        for s, (ks, js, p) in enumerate(sets):
            ke = sets[s + 1][0] if s + 1 < len(sets) else n_samples
            je = sets[s + 1][1] if s + 1 < len(sets) else n_mon
            a, b = max(ks, k0), ke
            if a < b:
                self._samples(rec, a, b, p)
            a, b = max(js, j0), je
            if a < b:
                self._rows(rec, a, b, p)
        self._k, self._j = n_samples, n_mon
        self._starts = [(k, j) for k, j, _ in sets if k < n_samples or j < n_mon]
        return self

    def _samples(self, rec: Mapping[str, np.ndarray], a: int, b: int, p: PetcParams) -> None:
        """Sums over base samples [a, b), with the limits of ``p``."""
        t = np.asarray(rec["t"])[a:b]
        q, dq = np.asarray(rec["q"])[a:b], np.asarray(rec["dq"])[a:b]
        q_true = np.asarray(rec["q_true"])[a:b] if "q_true" in rec else q
        dq_true = np.asarray(rec["dq_true"])[a:b] if "dq_true" in rec else dq
        q_ref, dq_ref = np.asarray(rec["q_ref"])[a:b], np.asarray(rec["dq_ref"])[a:b]
        u = np.asarray(rec["u"])[a:b]
        lim = p.limits
        steady = t >= self.params.law.T - 0.5 * self.params.dt
        for key, bad in (
            ("q", np.any((q_true < lim.q_lo) | (q_true > lim.q_hi), axis=1)),
            ("dq", np.any((dq_true < lim.dq_lo) | (dq_true > lim.dq_hi), axis=1)),
            ("u", np.any((u < lim.u_lo - 1e-9) | (u > lim.u_hi + 1e-9), axis=1)),
        ):
            self._count(key, a, bad)
            self._bad_steady[key] += int(np.count_nonzero(bad & steady))
        self._u_sq += float(np.sum(u * u))
        e, de = q - q_ref, dq - dq_ref
        ns = int(np.count_nonzero(steady))
        if ns:
            es = e[steady]
            self._add_sq("e", es)
            self._add_sq("de", de[steady])
            if "q_true" in rec:
                self._add_sq("e_true", (q_true - q_ref)[steady])
                self._add_sq("de_true", (dq_true - dq_ref)[steady])
            self._max_e_steady = max(self._max_e_steady, float(np.max(np.abs(es))))
            self._n_steady += ns
        mu = np.max(np.abs(u), axis=0)
        self._max_u = mu if self._max_u is None else np.maximum(self._max_u, mu)
        above = np.nonzero(np.linalg.norm(e, axis=1) > self.settle_bound_rad)[0]
        if above.size:
            self._last_above = a + int(above[-1])

    def _rows(self, rec: Mapping[str, np.ndarray], a: int, b: int, p: PetcParams) -> None:
        """Sums over monitoring rows [a, b), with the limits and omega of ``p``."""
        t = np.asarray(rec["t"])
        mon_idx = np.asarray(rec["mon_idx"])[a:b]
        event = np.asarray(rec["event"])[a:b].astype(bool)
        xi_norm = np.linalg.norm(np.asarray(rec["xi"])[a:b], axis=1)
        u_c = np.asarray(rec["u_c"])[a:b]
        lim, omega = p.limits, p.law.omega
        self._count("sat", a, np.any((u_c <= lim.u_lo + 1e-12) | (u_c >= lim.u_hi - 1e-12), axis=1))
        self._count("breach", a, xi_norm >= omega)
        self._max_ratio = max(self._max_ratio, float(np.max(xi_norm / omega)))
        ev_idx = mon_idx[event]
        if ev_idx.size:
            dt, T = self.params.dt, self.params.law.T
            self._n_ev += int(ev_idx.size)
            self._ev_transient += int(np.count_nonzero(t[ev_idx] < T - 0.5 * dt))
            chain = np.concatenate(([self._last_ev], ev_idx)) if self._last_ev >= 0 else ev_idx
            iet = np.diff(chain) * dt  # from sample indices: no round-off of t
            if iet.size:
                c = self._iet
                c[0] += int(iet.size)
                c[1], c[2], c[3] = min(c[1], float(iet.min())), max(c[2], float(iet.max())), c[3] + float(np.sum(iet))
            self._last_ev = int(ev_idx[-1])

    def _count(self, key: str, offset: int, bad: np.ndarray) -> None:
        idx = np.nonzero(bad)[0]
        if idx.size:
            c = self._bad[key]
            c[0] += int(idx.size)
            if c[1] < 0:
                c[1] = offset + int(idx[0])
            c[2] = offset + int(idx[-1])

    def _add_sq(self, key: str, x: np.ndarray) -> None:
        self._sq[key] = self._sq[key] + np.sum(x**2, axis=0)

    def _rmse(self, key: str, ncol: int) -> list[float]:
        if self._n_steady == 0:
            return [float("nan")] * ncol
        return [float(v) for v in np.sqrt(self._sq[key] / self._n_steady) * _DEG]

    def result(self) -> dict[str, Any]:
        """The metrics of the rows fed so far (the dict of :func:`summarize`)."""
        rec = self._rec
        if rec is None:
            raise ValueError("nothing fed yet")
        t = np.asarray(rec["t"])
        mon_idx = np.asarray(rec["mon_idx"])
        n_samples, n_mon, n_ev = self._k, self._j, self._n_ev
        ncol = int(np.asarray(rec["q"]).shape[1]) if np.ndim(rec["q"]) == 2 else 0

        def times(key: str, rows: bool = False) -> dict[str, Any]:
            c = self._bad[key]
            first, last = (int(mon_idx[c[1]]), int(mon_idx[c[2]])) if rows and c[0] else (c[1], c[2])
            return {
                "count": c[0],
                "first_s": float(t[first]) if c[0] else None,
                "last_s": float(t[last]) if c[0] else None,
            }

        if self._last_above < 0:
            settle: float | None = 0.0
        elif self._last_above + 1 < n_samples:
            settle = float(t[self._last_above + 1])
        else:
            settle = None
        iet_n, iet_min, iet_max, iet_sum = self._iet
        out: dict[str, Any] = {
            "samples": n_samples,
            "monitoring_instants": n_mon,
            "events": n_ev,
            "transmission_pct": 100.0 * n_ev / n_samples if n_samples else float("nan"),
            "events_per_monitoring_instant": n_ev / n_mon if n_mon else float("nan"),
            "events_transient": self._ev_transient,
            "events_steady": n_ev - self._ev_transient,
            "iet_min_s": float(iet_min) if iet_n else None,
            "iet_mean_s": float(iet_sum / iet_n) if iet_n else None,
            "iet_max_s": float(iet_max) if iet_n else None,
            "rmse_q_deg": self._rmse("e", ncol),
            "rmse_dq_deg_s": self._rmse("de", ncol),
            "violations": {k: self._bad[k][0] for k in ("q", "dq", "u")},
            "violations_steady": dict(self._bad_steady),
            "violation_times": {k: times(k) for k in ("q", "dq", "u")},
            "barrier_breaches": self._bad["breach"][0],
            "barrier_breach_times": times("breach", rows=True),
            "saturated_instants": times("sat", rows=True),
            "max_xi_over_omega": self._max_ratio if n_mon else float("nan"),
            "u_energy": self._u_sq * self.params.dt,
            "max_abs_u": [float(v) for v in self._max_u] if n_samples and self._max_u is not None else [],
            "max_abs_e_steady_deg": self._max_e_steady * _DEG if self._n_steady else None,
            "settle_bound_rad": self.settle_bound_rad,
            "settle_s": settle,
        }
        if self._noisy:
            out["rmse_q_deg_true"] = self._rmse("e_true", ncol)
            out["rmse_dq_deg_s_true"] = self._rmse("de_true", ncol)
        return out
