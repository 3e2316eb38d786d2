"""Check a run record against the paper's law and trigger, instant by instant.

A record (``server.engine.record``) is self-describing: it holds what the law saw
(``q``, ``dq``, the reference), what it computed (``u_c``, ``chi``, ``xi``),
what the trigger decided (``event``) and what was applied (``u``), plus the
parameters in force at every monitoring instant (``params`` from the start,
``param_changes`` after each retune). :func:`check_record` recomputes every
monitoring instant from the recorded measurements with ``controller.law`` and
``controller.trigger`` and reports the first disagreement. The dashboard's
records (``GET /api/run.npz``, retuned while running) are held to it in the
tests, and so can a user's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller import PetcParams, law, trigger
from server.schema import preset_from_dict

__all__ = ["RecordMismatch", "CheckReport", "check_record", "params_by_instant"]


class RecordMismatch(AssertionError):
    """A recorded value disagrees with the law or the trigger recomputed from the record."""


@dataclass(frozen=True)
class CheckReport:
    """What :func:`check_record` went through.

    Attributes:
        instants: Monitoring instants checked.
        events: Of those, instants with an event (a transmission).
        segments: Parameter sets used (1 + the retunes).
        ties: Instants where ||u_c - u|| equalled the threshold to 1e-9
            (either decision is right there, so the event was not checked).
    """

    instants: int
    events: int
    segments: int
    ties: int


def params_by_instant(
    params: Mapping[str, Any], param_changes: Sequence[Mapping[str, Any]], n_monitor: int
) -> list[tuple[int, PetcParams]]:
    """(first monitoring row, controller parameters) for each parameter set of a run, in order."""
    out = [(0, preset_from_dict(params, source="record params").to_params())]
    for i, ch in enumerate(param_changes):
        j = int(ch["mon_index"])
        if not out[-1][0] <= j <= n_monitor:
            raise RecordMismatch(f"param_changes[{i}].mon_index = {j} is out of order or past row {n_monitor}")
        p = preset_from_dict(ch["params"], source=f"record param_changes[{i}]").to_params()
        if j == out[-1][0]:
            out[-1] = (j, p)
        else:
            out.append((j, p))
    return out


def _close(a: np.ndarray, b: np.ndarray, rtol: float, atol: float) -> bool:
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= atol + rtol * np.abs(np.asarray(b))))


def check_record(
    arrays: Mapping[str, np.ndarray],
    params: Mapping[str, Any],
    param_changes: Sequence[Mapping[str, Any]] = (),
) -> CheckReport:
    """Recompute every monitoring instant of a record and compare.

    At row l (sample k = ``mon_idx[l]``), with the parameters in force there:

    - chi: zero at the first instant, then the exact update of
      ``controller.law.chi_update`` over t_l - t_{l-1} with xi held;
    - xi from eq:petc_transformed_error and eq:petc_filter, u_c from
      eq:petc_control_policy saturated by eq:petc_saturation_function;
    - the event of eq:petc_mechanism: ||u_c - u|| >= alpha ||u|| + beta(t)
      (always at the first instant and in time-triggered mode);
    - the grid: consecutive instants h/dt samples apart (dt in cetc mode);
    - the zero-order hold: ``u`` equals the last transmitted u_c until the
      next instant.

    Raises:
        RecordMismatch: at the first disagreement, naming the row, the time
            and the quantity.
        ValueError: the run used a comparison controller (``baseline``).
    """
    if params.get("baseline"):
        raise ValueError(
            f"check_record checks the paper's law; this run used the comparison controller "
            f"{params['baseline'].get('kind')!r} (controller.baselines), which it does not model"
        )
    t, q, dq, qr, dqr, u = (np.asarray(arrays[k]) for k in ("t", "q", "dq", "q_ref", "dq_ref", "u"))
    mon, u_c, chi, ev, xi = (np.asarray(arrays[k]) for k in ("mon_idx", "u_c", "chi", "event", "xi"))
    segs = params_by_instant(params, param_changes, mon.size)
    if mon.size == 0:
        return CheckReport(0, 0, len(segs), 0)
    e0, de0 = q[0] - qr[0], dq[0] - dqr[0]
    held: np.ndarray | None = None
    ties = 0
    seg = 0
    for l, k in enumerate(mon):
        while seg + 1 < len(segs) and segs[seg + 1][0] <= l:
            seg += 1
        seg_start, p = segs[seg]
        lp, tp, lim = p.law, p.trigger, p.limits
        tk = float(t[k])

        def fail(what: str) -> None:
            raise RecordMismatch(f"monitoring row {l} (sample {int(k)}, t = {tk:.6g} s, parameter set {seg}): {what}")

        if l > 0 and l != seg_start and int(mon[l] - mon[l - 1]) != p.steps_per_monitor:
            fail(f"{int(mon[l] - mon[l - 1])} samples since the last instant, expected h/dt = {p.steps_per_monitor}")
        if l == 0:
            if not np.all(chi[0] == 0.0):
                fail("chi is not zero at the first instant")
        else:
            want = law.chi_update(chi[l - 1], xi[l - 1], tk - float(t[mon[l - 1]]), lp)
            if not _close(chi[l], want, 1e-10, 1e-12):
                fail(f"chi = {chi[l]} but the exact update gives {want}")
        err = law.filtered_error(lp, tk, q[k], dq[k], qr[k], dqr[k], e0, de0)
        if not _close(xi[l], err.xi, 1e-10, 1e-10):
            fail(f"xi = {xi[l]} but eq:petc_filter gives {err.xi}")
        tau, _ = law.barrier_torque(lp, err, chi[l])
        want_uc = law.saturate(tau, lim)
        if not _close(u_c[l], want_uc, 1e-9, 1e-9):
            fail(f"u_c = {u_c[l]} but eq:petc_control_policy gives {want_uc}")
        if l == 0 or tp.mode == "time" or held is None:
            if not ev[l]:
                fail("no event, but the first instant and time-triggered mode always transmit")
        else:
            gap = float(np.linalg.norm(u_c[l] - held))
            thr = trigger.threshold(tp, lp.T, tk, held)
            if abs(gap - thr) <= 1e-9 * max(1.0, thr):
                ties += 1
            elif bool(ev[l]) != (gap >= thr):
                fail(f"event = {bool(ev[l])} but ||u_c - u|| = {gap:.6g} vs alpha ||u|| + beta = {thr:.6g} (eq:petc_mechanism)")
        if ev[l]:
            held = u_c[l].copy()
        k_next = int(mon[l + 1]) if l + 1 < mon.size else min(t.size, u.shape[0])
        if not np.array_equal(u[k:k_next], np.broadcast_to(held, (k_next - k, held.size))):
            fail("the applied u is not the last transmitted u_c (zero-order hold)")
    return CheckReport(instants=int(mon.size), events=int(np.count_nonzero(ev)), segments=len(segs), ties=ties)
