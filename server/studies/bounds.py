"""The paper's bounds beside what a run measured (``petc bounds``, ``GET /api/theory``).

Three parts:

- the model constants of Properties prope2-prope3, sampled over the preset's
  constraint box with pinocchio on the project's own MJCF
  (``server.studies.model_constants``);
- the bounds of Theorem thm:petc_stab, Remark rm2, Theorem thm:petc_miet and
  Proposition thm:petc_upper_bound_h (``controller.theory``), with the two
  quantities the derivation leaves open taken from a run: r, the smallest
  diagonal entry of the saturation matrix S over the run's instants, and
  a_0, the largest ||xi|| / omega;
- what the run measured: the smallest inter-event time (against nu), the
  largest ||xi|| / omega (against a), the largest ||dxi/dt|| (against l_1),
  the monitoring period h (against h*).

A sampled constant is an estimate, not a guaranteed bound; and the proofs'
bounds are expected to be very conservative (docs/paper-map.md §5). Both are said in the
output.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, is_dataclass
from typing import Any

import numpy as np

from controller import law
from controller.params import PetcParams
from server.schema import label_of

__all__ = [
    "Measured",
    "measured_from_record",
    "saturation_floor",
    "theory_for_run",
    "compute_bounds",
    "h_star_for_preset",
    "format_bounds",
    "LiveTheory",
    "TheoryNotApplicable",
]


class TheoryNotApplicable(ValueError):
    """The run does not use the paper's law (a comparison controller), so its theory says nothing."""


@dataclass(frozen=True)
class Measured:
    """What a run measured, to set beside the theory's bounds.

    Attributes:
        duration_s: [s] Simulated time the figures cover.
        iet_min_s: [s] Smallest inter-event time (against nu, eq:petc_MIET); None with < 2 events.
        max_xi_over_omega: Largest ||xi|| / omega over the instants (a_0; against a of Remark rm2).
        max_dxi: [rad/s^2] Largest ||xi(t_l) - xi(t_{l-1})|| / (t_l - t_{l-1}) over
            consecutive instants (a lower estimate of max ||dxi/dt||; against l_1).
        r: Smallest diagonal entry of S(tau_c) = u_c / tau_c over the instants
            (1 where no joint saturated); the r of the proof of thm:petc_stab.
        h_s: [s] The monitoring period used (h, against h* of eq:petc_MXIET).
        events: Events in the run.
        barrier_breaches: Instants with ||xi|| >= omega.
    """

    duration_s: float
    iet_min_s: float | None
    max_xi_over_omega: float
    max_dxi: float
    r: float
    h_s: float
    events: int
    barrier_breaches: int


def saturation_floor(arrays: Mapping[str, np.ndarray], params: PetcParams) -> float:
    """r: the smallest u_c,i / tau_c,i over the run's instants (S of eq:petc_saturation_function).

    Only instants where some joint sits at a torque limit can have S_ii < 1,
    so tau_c is recomputed (eq:petc_control_policy, from the recorded
    measurements and chi) at those instants only.
    """
    t, q, dq, qr, dqr = (np.asarray(arrays[k]) for k in ("t", "q", "dq", "q_ref", "dq_ref"))
    mon, u_c, chi = (np.asarray(arrays[k]) for k in ("mon_idx", "u_c", "chi"))
    lim = params.limits
    at_limit = np.any((u_c <= lim.u_lo + 1e-12) | (u_c >= lim.u_hi - 1e-12), axis=1)
    if mon.size == 0 or not np.any(at_limit):
        return 1.0
    lp = params.law
    e0, de0 = q[0] - qr[0], dq[0] - dqr[0]
    r = 1.0
    for l in np.flatnonzero(at_limit):
        k = mon[l]
        err = law.filtered_error(lp, float(t[k]), q[k], dq[k], qr[k], dqr[k], e0, de0)
        tau, _ = law.barrier_torque(lp, err, chi[l])
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(np.abs(tau) > 0, u_c[l] / tau, 1.0)
        r = min(r, float(np.min(s)))
    return r


def measured_from_record(arrays: Mapping[str, np.ndarray], params: PetcParams) -> Measured:
    """The run's counterparts of the bounds (see :class:`Measured`)."""
    t = np.asarray(arrays["t"])
    mon = np.asarray(arrays["mon_idx"])
    ev = np.asarray(arrays["event"]).astype(bool)
    xi = np.asarray(arrays["xi"])
    omega = params.law.omega
    xi_norm = np.linalg.norm(xi, axis=1) if mon.size else np.zeros(0)
    iet = np.diff(mon[ev]) * params.dt
    if mon.size > 1:
        dt_mon = np.diff(t[mon])
        dxi = np.linalg.norm(np.diff(xi, axis=0), axis=1) / dt_mon
        max_dxi = float(dxi.max())
    else:
        max_dxi = 0.0
    return Measured(
        duration_s=float(t.size * params.dt),
        iet_min_s=float(iet.min()) if iet.size else None,
        max_xi_over_omega=float(xi_norm.max() / omega) if xi_norm.size else 0.0,
        max_dxi=max_dxi,
        r=saturation_floor(arrays, params),
        h_s=params.h_eff,
        events=int(ev.sum()),
        barrier_breaches=int(np.count_nonzero(xi_norm >= omega)),
    )


def _plain(x: Any) -> Any:
    if is_dataclass(x):
        return {k: _plain(v) for k, v in asdict(x).items()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _max_error_after_T(arrays: Mapping[str, np.ndarray], T: float) -> float | None:
    """max over t >= T of ||[e; de]||, the measured counterpart of eps_bar (thm:petc_stab)."""
    t = np.asarray(arrays["t"])
    steady = t >= T
    if not np.any(steady):
        return None
    e = np.asarray(arrays["q"])[steady] - np.asarray(arrays["q_ref"])[steady]
    de = np.asarray(arrays["dq"])[steady] - np.asarray(arrays["dq_ref"])[steady]
    return float(np.max(np.sqrt(np.sum(e * e, axis=1) + np.sum(de * de, axis=1))))


_CONSTANTS_CACHE: dict[tuple, Any] = {}


def _constants(preset: Any, samples: int, seed: int) -> Any:
    """The sampled model constants, kept per (plant, box, samples, seed): the box does not change often."""
    from server.studies.model_constants import estimate_constants

    key = (
        json.dumps(preset.resolved()["plant"], sort_keys=True),
        tuple(map(tuple, (preset.limits.q_lo, preset.limits.q_hi, preset.limits.dq_lo, preset.limits.dq_hi))),
        int(samples),
        int(seed),
    )
    hit = _CONSTANTS_CACHE.get(key)
    if hit is None:
        hit = estimate_constants(preset, samples=samples, seed=seed)
        if len(_CONSTANTS_CACHE) > 16:
            _CONSTANTS_CACHE.clear()
        _CONSTANTS_CACHE[key] = hit
    return hit


def prepare_theory(preset: Any, *, samples: int = 10_000, seed: int = 0) -> None:
    """Sample the model constants :func:`theory_for_run` of ``preset``'s runs will use (cached), now: a real arm's
    session does it before the arm moves (``ArmMode.prepare``)."""
    _constants(preset, samples, seed)


def theory_for_run(preset: Any, arrays: Mapping[str, np.ndarray], *, samples: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """The bounds for ``preset`` with r and a_0 from the run ``arrays``, beside what it measured.

    Args:
        preset: The validated preset in force (its controller, trigger, limits, plant).
        arrays: A run record's filled arrays (``RunRecord.view()``), at least one instant.
        samples: (q, dq) samples of the constraint box for the model constants.
        seed: Their seed.

    Returns:
        A JSON-safe dict; the keys ``model_path``, ``samples``, ``m_lo``,
        ``m_hi``, ``c_bar``, ``g_bar``, ``eps_bar``, ``a``, ``l_1``, ``l_M``,
        ``nu_s``, ``h_star_s`` and the object ``measured`` are kept for
        outside tools.
    """
    from controller import theory
    from server.studies.model_constants import reference_bounds

    if getattr(preset, "baseline", None) is not None:
        raise TheoryNotApplicable(f"the bounds are those of the paper's law; this run uses {label_of(preset)}")
    params = preset.to_params()
    mc = _constants(preset, samples, seed)
    measured = measured_from_record(arrays, params)
    rb = reference_bounds(np.asarray(arrays["q_ref"]), np.asarray(arrays["dq_ref"]), params.dt)
    # With the FR3's own gravity compensation the law sees only the payload's weight.
    g_seen = mc.g_bar_compensated if mc.g_bar_compensated is not None else mc.g_bar
    constants = {k: getattr(mc, k) for k in ("m_lo", "m_hi", "l_lo", "l_bar", "c_bar", "f_bar")}
    constants["g_bar"] = g_seen
    q, dq, qr, dqr = (np.asarray(arrays[k]) for k in ("q", "dq", "q_ref", "dq_ref"))
    d = preset.resolved()["disturbance"]["d"]
    tb = theory.bounds(
        params,
        constants,
        d_bar=float(np.linalg.norm(d)),
        dq_r_max=rb.dq_r_max,
        ddq_r_max=rb.ddq_r_max,
        r=measured.r,
        a_0=measured.max_xi_over_omega,
        e0_norm=float(np.linalg.norm(q[0] - qr[0])),
        de0_norm=float(np.linalg.norm(dq[0] - dqr[0])),
    )
    notes = [
        f"model constants: a sampled estimate over {mc.samples} states of the constraint box (seed {mc.seed}), "
        "not a guaranteed bound",
        "||e(0)||, ||de(0)||: this run's initial error",
    ]
    if mc.g_bar_compensated is not None:
        notes.append(f"g_bar = {g_seen:.4g} N m: the gravity the law sees (the plant compensates the arm's own)")
    max_err = _max_error_after_T(arrays, params.law.T)
    out = {
        "preset": preset.name,
        "model": mc.model,
        "model_path": str(mc.model_path),
        "samples": mc.samples,
        "seed": mc.seed,
        "m_lo": mc.m_lo,
        "m_hi": mc.m_hi,
        "l_bar": mc.l_bar,
        "c_bar": mc.c_bar,
        "g_bar": mc.g_bar,
        "g_bar_seen": g_seen,
        "f_bar": mc.f_bar,
        "f_coulomb": mc.f_coulomb,
        "constants_s": mc.seconds,
        "dq_r_max": rb.dq_r_max,
        "ddq_r_max": rb.ddq_r_max,
        "eps_bar": tb.eps_bar,
        "delta_bar": tb.delta_bar,
        "kappa": tb.kappa,
        "a": tb.a,
        "xi_bound": tb.xi_bound,
        "l_1": tb.l_1,
        "l_2": tb.l_2,
        "l_3": tb.l_3,
        "l_4": tb.l_4,
        "l_M": tb.l_M,
        "nu_s": tb.nu,
        "h_star_s": tb.h_star,
        "h_s": tb.h,
        "h_below_h_star": tb.h_below_h_star,
        "measured": {**_plain(measured), "max_error_after_T": max_err},
        "notes": notes + list(tb.notes),
    }
    return _plain(out)


def compute_bounds(preset: Any, *, samples: int = 10_000, seed: int = 0, duration: float | None = None) -> dict[str, Any]:
    """Run ``preset`` headless and compute :func:`theory_for_run` on the record (``petc bounds``)."""
    from server.engine.simulation import simulate

    result = simulate(preset, duration=duration)
    out = theory_for_run(preset, result.record.view(), samples=samples, seed=seed)
    out["run_s"] = result.metrics["sim_s"]
    return out


def h_star_for_preset(preset: Any) -> float | None:
    """[s] h* (eq:petc_MXIET) for a preset, from a run of it; None if the theory gives none."""
    return compute_bounds(preset)["h_star_s"]


def format_bounds(b: Mapping[str, Any]) -> str:
    """The readable ``petc bounds`` table: constants, then each bound beside what the run measured."""

    def f(x: Any, spec: str = ".4g") -> str:
        return "-" if x is None else format(x, spec)

    m = b["measured"]
    lines = [
        f"{b['preset']}: model constants (Properties prope2-prope3) from {b['model_path']}",
        f"  sampled over {b['samples']} states of the constraint box, seed {b['seed']} "
        f"({b['constants_s']:.2f} s): an estimate, not a guaranteed bound",
        f"  m_lo {f(b['m_lo'])} kg m^2   m_hi {f(b['m_hi'])} kg m^2   l_bar = 1/m_lo {f(b['l_bar'])}",
        f"  c_bar {f(b['c_bar'])} kg m^2   g_bar {f(b['g_bar'])} N m   f_bar {f(b['f_bar'])} N m s"
        + (f"   (Coulomb friction {f(b['f_coulomb'])} N m, not covered by f_bar)" if b.get("f_coulomb") else ""),
        "",
        f"bounds, with r = {f(m['r'])} and a_0 = {f(m['max_xi_over_omega'])} from a {f(m['duration_s'], 'g')} s run:",
        f"  {'':56}{'theory':>12}  {'measured':>12}",
    ]
    rows = [
        ("||[e; de]|| for t >= T < eps_bar (thm:petc_stab)", b["eps_bar"], m.get("max_error_after_T")),
        ("||xi|| / omega < a (Remark rm2)", b["a"], m["max_xi_over_omega"]),
        ("||dxi/dt|| <= l_1 [rad/s^2] (proof of thm:petc_miet)", b["l_1"], m["max_dxi"]),
        ("MIET > nu [s] (eq:petc_MIET)", b["nu_s"], m["iet_min_s"]),
        ("h < h* [s] (eq:petc_MXIET)", b["h_star_s"], b["h_s"]),
    ]
    for label, th, me in rows:
        lines.append(f"  {label:56}{f(th):>12}  {f(me):>12}")
    verdict = b.get("h_below_h_star")
    if verdict is False:
        lines.append("  h > h*: Proposition thm:petc_upper_bound_h does not cover this monitoring period")
    lines.append("")
    lines.append("notes:")
    lines.extend(f"  - {n}" for n in b["notes"])
    return "\n".join(lines)


class LiveTheory:
    """:func:`theory_for_run` of a live session's run so far, recomputed at most every ``max_age_s``.

    Shared by ``GET /api/theory`` and the dashboard's Theory panel. The model
    constants are sampled once per plant and box (about 0.1-0.4 s the first
    time); each update then costs a pass over the record (~10 ms). With
    retunes during the run, the bounds use the parameters in force now and
    the measured figures cover the whole run. Thread-safe.
    """

    def __init__(self, session: Any, *, max_age_s: float = 1.0, samples: int = 10_000) -> None:
        import threading

        self._session = session
        self._max_age_s = float(max_age_s)
        self._samples = int(samples)
        self._lock = threading.Lock()
        self._cached: tuple[tuple[int, int], float, dict[str, Any] | None] | None = None

    def __call__(self) -> dict[str, Any] | None:
        """The bounds and the measured figures; None before the run has two monitoring instants.

        Raises:
            TheoryNotApplicable: the run uses a comparison controller.
        """
        import time

        snap = self._session.snapshot()
        if snap.n_monitor < 2:
            return None
        now = time.monotonic()
        with self._lock:
            c = self._cached
            if c is not None and c[0][0] == snap.run_id and (c[0][1] == snap.n_monitor or now - c[1] < self._max_age_s):
                return c[2]
            out = theory_for_run(snap.preset, snap.view(), samples=self._samples)
            out["run_id"] = snap.run_id
            out["t"] = snap.t
            self._cached = ((snap.run_id, snap.n_monitor), now, out)
            return out
