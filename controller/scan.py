"""One pass over a growing run record: its rows split by parameter set, and tested against the limit boxes.

A run that is retuned live has several parameter sets, each in force from
a monitoring row on (the record's ``param_changes``). Its metrics
(:mod:`controller.metrics`) and its health verdict (``server.engine.health``)
judge every base sample and monitoring instant with the limits and omega in
force there: q, dq and u against the limit box of eq:petc_constraints (the
true state when the measurement is noisy), the command u_c against the torque
limits (saturation), and ||xi|| against omega (the barrier of
eq:petc_control_policy). :class:`RunScan` does that once: each
:meth:`RunScan.feed` reads only the rows added since the last and returns
them as :class:`Span` s, one per parameter set, which the metrics and the
verdict both read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .params import PetcParams

__all__ = ["U_TOL", "SAT_TOL", "Span", "NewRows", "RunScan", "parameter_sets"]

U_TOL = 1e-9
"""[N m] A recorded u counts as outside the box only beyond this (the command is clipped to it exactly)."""
SAT_TOL = 1e-12
"""[N m] u_c within this of a torque limit counts as saturated."""


def parameter_sets(
    params: PetcParams, changes: Sequence[tuple[int, PetcParams]], mon_idx: np.ndarray, n_samples: int
) -> list[tuple[int, int, PetcParams]]:
    """(first base sample, first monitoring row, parameters) of each parameter set of a run.

    Args:
        params: The parameters at the start of the run.
        changes: Retunes: (first monitoring row, parameters from there on), in order.
        mon_idx: The base sample of each monitoring row filled so far.
        n_samples: Base samples filled so far (a set that starts at a row not
            filled yet starts after them).

    Raises:
        ValueError: a retune changes T or dt (they apply on reset only).
    """
    n_mon = int(mon_idx.size)
    T, dt = params.law.T, params.dt
    out = [(0, 0, params)]
    for s, (j, p) in enumerate(changes, start=1):
        if p.law.T != T or p.dt != dt:
            raise ValueError(f"retune {s}: T and dt apply on reset only")
        j = min(int(j), n_mon)
        out.append((int(mon_idx[j]) if j < n_mon else n_samples, j, p))
    return out


@dataclass(frozen=True)
class Span:
    """The new rows of one parameter set, as :meth:`RunScan.feed` read them.

    Attributes:
        params: The parameters in force over these rows.
        k0, k1: The base samples [k0, k1).
        j0, j1: The monitoring rows [j0, j1).
        steady: Per sample: t >= T (after the prescribed-time transient), shape (k1 - k0,).
        outside: Per sample, for ``"q"``, ``"dq"``, ``"u"``: outside the limit
            box (q, dq: the plant's true state), shape (k1 - k0,).
        steady_rows: Per row: t >= T, shape (j1 - j0,).
        saturated: Per row: some joint's u_c at a torque limit, shape (j1 - j0,).
        xi_ratio: Per row: ||xi|| / omega, shape (j1 - j0,) (>= 1: a barrier breach).
    """

    params: PetcParams
    k0: int
    k1: int
    j0: int
    j1: int
    steady: np.ndarray
    outside: Mapping[str, np.ndarray]
    steady_rows: np.ndarray
    saturated: np.ndarray
    xi_ratio: np.ndarray


@dataclass(frozen=True)
class NewRows:
    """What one :meth:`RunScan.feed` read.

    Attributes:
        restarted: The scan started over from row 0 (a reader's sums must too).
        spans: The new rows of each parameter set that has some, in order.
        n_samples, n_monitor: The rows read in all, these included.
    """

    restarted: bool
    spans: tuple[Span, ...]
    n_samples: int
    n_monitor: int


class RunScan:
    """The rows of a growing record, read once, split by parameter set and tested against the limits.

    Args:
        params: The run's parameters at its start.

    Rows below the counts fed must not change (a run record's rows are final
    once written). A retune dated into rows already read, or another
    (shorter) record, starts the scan over from the first row:
    :meth:`feed` then says so, and a reader starts its sums over too.
    """

    def __init__(self, params: PetcParams) -> None:
        self.params = params
        self.k = 0
        """Base samples read."""
        self.j = 0
        """Monitoring rows read."""
        self._starts: list[tuple[int, int]] = []  # (first sample, first row) of each set read
        self._noisy = False

    def feed(
        self,
        rec: Mapping[str, np.ndarray],
        changes: Sequence[tuple[int, PetcParams]] = (),
        n_samples: int | None = None,
        n_monitor: int | None = None,
    ) -> NewRows:
        """Read the rows of ``rec`` not read yet.

        Args:
            rec: The run's arrays (``t, q, dq, u, mon_idx, u_c, xi``; ``q_true,
                dq_true`` with noise), filled up to ``n_samples`` / ``n_monitor``.
            changes: The retunes so far, as for :func:`parameter_sets`.
            n_samples, n_monitor: Filled rows (None: the arrays' lengths).

        Raises:
            ValueError: a retune changes T or dt.
        """
        t = np.asarray(rec["t"])
        mon_idx = np.asarray(rec["mon_idx"])
        ns = int(t.size if n_samples is None else n_samples)
        nm = int(mon_idx.size if n_monitor is None else n_monitor)
        mon_idx = mon_idx[:nm]
        noisy = "q_true" in rec
        restarted = False
        if ns < self.k or nm < self.j or (noisy != self._noisy and self.k):
            restarted = self._restart()  # another (shorter) record: not the run read so far
        sets = parameter_sets(self.params, changes, mon_idx, ns)
        # A set whose start moved below what was read (a retune dated into rows judged with
        # other limits) invalidates what was read: start over. Sets that start past it are new.
        if [(k, j) for k, j, _ in sets if k < self.k or j < self.j] != self._starts:
            restarted = self._restart()
        self._noisy = noisy
        q = np.asarray(rec["q_true"] if noisy else rec["q"])
        dq = np.asarray(rec["dq_true"] if noisy else rec["dq"])
        u, u_c, xi = np.asarray(rec["u"]), np.asarray(rec["u_c"]), np.asarray(rec["xi"])
        t_T = self.params.law.T - 0.5 * self.params.dt
        spans = []
        for s, (ks, js, p) in enumerate(sets):
            ke = sets[s + 1][0] if s + 1 < len(sets) else ns
            je = sets[s + 1][1] if s + 1 < len(sets) else nm
            k0, k1 = max(ks, self.k), min(ke, ns)
            j0, j1 = max(js, self.j), min(je, nm)
            if k0 >= k1 and j0 >= j1:
                continue
            k1, j1 = max(k0, k1), max(j0, j1)
            lim = p.limits
            uc = u_c[j0:j1]
            spans.append(
                Span(
                    params=p,
                    k0=k0,
                    k1=k1,
                    j0=j0,
                    j1=j1,
                    steady=t[k0:k1] >= t_T,
                    outside={
                        "q": _outside(q[k0:k1], lim.q_lo, lim.q_hi, 0.0),
                        "dq": _outside(dq[k0:k1], lim.dq_lo, lim.dq_hi, 0.0),
                        "u": _outside(u[k0:k1], lim.u_lo, lim.u_hi, U_TOL),
                    },
                    steady_rows=t[mon_idx[j0:j1]] >= t_T,
                    saturated=np.any((uc <= lim.u_lo + SAT_TOL) | (uc >= lim.u_hi - SAT_TOL), axis=1),
                    xi_ratio=np.linalg.norm(xi[j0:j1], axis=1) / p.law.omega,
                )
            )
        self.k, self.j = ns, nm
        self._starts = [(k, j) for k, j, _ in sets if k < ns or j < nm]
        return NewRows(restarted, tuple(spans), ns, nm)

    def _restart(self) -> bool:
        self.k = self.j = 0
        self._starts = []
        return True


def _outside(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float) -> np.ndarray:
    """Per row of ``x``: some column outside [lo - tol, hi + tol]."""
    return np.any((x < lo - tol) | (x > hi + tol), axis=1)
