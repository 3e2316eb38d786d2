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
from .scan import NewRows, RunScan, Span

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
        self._scan = RunScan(params)  # for feed(); take() reads another's
        self._zero()

    def _zero(self) -> None:
        self._k = self._j = 0  # samples and monitoring rows read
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

    def feed(self, rec: Mapping[str, np.ndarray], changes: Sequence[tuple[int, PetcParams]] = ()) -> RunningMetrics:
        """Read the rows of ``rec`` (the run's arrays up to its counts) not read yet; returns self.

        Args:
            rec: As for :func:`summarize`: the same run, with as many or more rows than last time.
            changes: Retunes, as for :func:`summarize` (all of them so far).
        """
        return self.take(rec, self._scan.feed(rec, changes))

    def take(self, rec: Mapping[str, np.ndarray], new: NewRows) -> RunningMetrics:
        """Add the rows a :class:`~controller.scan.RunScan` of this run read from ``rec``; returns self.

        For readers that share one scan (the live session's metrics and health
        verdict read each new row once); :meth:`feed` is this with a scan of its own.
        """
        if new.restarted:
            self._zero()
        self._rec, self._noisy = rec, "q_true" in rec
        self._k, self._j = new.n_samples, new.n_monitor
        for sp in new.spans:
            if sp.k1 > sp.k0:
                self._samples(rec, sp)
            if sp.j1 > sp.j0:
                self._rows(rec, sp)
        return self

    def _samples(self, rec: Mapping[str, np.ndarray], sp: Span) -> None:
        """Sums over the span's base samples."""
        a, b = sp.k0, sp.k1
        q, dq = np.asarray(rec["q"])[a:b], np.asarray(rec["dq"])[a:b]
        q_ref, dq_ref = np.asarray(rec["q_ref"])[a:b], np.asarray(rec["dq_ref"])[a:b]
        u = np.asarray(rec["u"])[a:b]
        steady = sp.steady
        for key in ("q", "dq", "u"):
            bad = sp.outside[key]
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
                self._add_sq("e_true", (np.asarray(rec["q_true"])[a:b] - q_ref)[steady])
                self._add_sq("de_true", (np.asarray(rec["dq_true"])[a:b] - dq_ref)[steady])
            self._max_e_steady = max(self._max_e_steady, float(np.max(np.abs(es))))
            self._n_steady += ns
        mu = np.max(np.abs(u), axis=0)
        self._max_u = mu if self._max_u is None else np.maximum(self._max_u, mu)
        above = np.nonzero(np.linalg.norm(e, axis=1) > self.settle_bound_rad)[0]
        if above.size:
            self._last_above = a + int(above[-1])

    def _rows(self, rec: Mapping[str, np.ndarray], sp: Span) -> None:
        """Sums over the span's monitoring rows."""
        a, b = sp.j0, sp.j1
        t = np.asarray(rec["t"])
        mon_idx = np.asarray(rec["mon_idx"])[a:b]
        event = np.asarray(rec["event"])[a:b].astype(bool)
        self._count("sat", a, sp.saturated)
        self._count("breach", a, sp.xi_ratio >= 1.0)
        self._max_ratio = max(self._max_ratio, float(np.max(sp.xi_ratio)))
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
