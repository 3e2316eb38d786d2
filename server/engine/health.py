"""The health verdict of a run: green, amber or red, with what went wrong, when, and the likely cause.

A pure reading of the run record's arrays (``server.engine.record``) with the
parameters in force, judged with the same definitions as
``controller.metrics.summarize`` (limits and omega in force at each sample
and instant, steady state from t = T):

============== ============================================================ ===============================
kind           what                                                          level
============== ============================================================ ===============================
``breach``     barrier breach, ||xi|| >= omega at a monitoring instant       red (any time)
``q``          q outside [q_lo, q_hi] (the plant's state) at a base sample   red from T on; amber before
``dq``         dq outside [dq_lo, dq_hi]                                     red from T on; amber before
``u``          u beyond [u_lo, u_hi] (the saturation prevents it)            red from T on; amber before
``saturation`` u_c at a torque limit at a monitoring instant                 red from T on; info before
``chattering`` events at more than 90 % of the instants of a 1 s window      amber
               lying after T
``xi_near``    0.8 < ||xi|| / omega < 1 (a thin margin to the barrier)       amber
``floor``      two events one monitoring period h apart after T: the         amber
               smallest inter-event time is h, the trigger at its floor
``before_T``   the run ends before T: nothing after T is checked             amber
============== ============================================================ ===============================

Saturation before T is shown but does not colour the verdict: the law's
saturation (eq:petc_saturation_function) is part of its design, and the
paper's own cases saturate in their first fraction of a second while the
time-base generator is steep. Violations before T ("the start-up
transient", the prescribed-time convergence of eq:petc_TBG) are amber.

A run that ends before T (a 2 s run of a case with T = 4 s) has no steady
state: "no limit violation, no saturation after T" would be true of nothing,
so such a run is amber, saying it ended before T and that nothing after T
was checked (:attr:`HealthMonitor.duration` tells the monitor when the run ends).

The two thin margins name the margin and the setting that sets it (the
finding's ``setting``): ``xi_near`` gives max ||xi|| / omega against
:data:`XI_NEAR` and names the barrier's radius and gain (``controller.omega``,
``controller.rho``; the paper's h* = (1 - a) omega / l_1 shrinks as
a = max ||xi|| / omega nears 1, eq:petc_MXIET); ``floor`` counts the events
one period after the one before once both lie after T (in the transient the
time-base generator is steep and the trigger fires at every instant by
design) and names ``trigger.h``, the floor of every inter-event time. A run
of a comparison controller is not judged on the floor: its trigger is its
own (docs/paper-map.md §8, §9).

A red verdict names the setting that most likely caused it, from the first
red finding (earliest first time) and the settings:

1. a breach or a limit violation while the trigger fired at >= 90 % of the
   instants from t = 0 up to it: the trigger cannot transmit more often,
   the law is sampled too rarely for its gains: h is too large (compared
   with the paper's h when known); try h / 2 or less;
2. any other breach: omega too small for the error that ||xi|| reached;
3. saturation after T: torque limits hit, lower K or rho;
4. a limit violation after T: the state constraint did not hold; lower K or
   rho, and check that the reference keeps inside the limits;
5. with a comparison controller running, whatever came first: that
   controller (it has no barrier or state constraint of its own).

:class:`HealthMonitor` reads a record incrementally (only the rows added
since its last call); the rows are split by parameter set and tested against
the limit boxes by ``controller.scan.RunScan``, the same pass the metrics
read (the live session feeds one scan per run to both); :func:`health` is
one monitor fed once.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from controller.params import PetcParams
from controller.scan import NewRows, RunScan

__all__ = ["Finding", "Health", "HealthMonitor", "health", "LEVELS", "CHATTER_WINDOW_S", "CHATTER_FRACTION", "XI_NEAR"]

LEVELS = ("green", "amber", "red")
"""Verdict levels, best first."""
CHATTER_WINDOW_S = 1.0
"""[s] Window of the chattering test."""
CHATTER_FRACTION = 0.9
"""Share of a window's monitoring instants with an event above which the run chatters."""
XI_NEAR = 0.8
"""||xi|| / omega above which (below 1) the barrier is close: a thin margin, amber."""
H_CAUSE_FRACTION = 0.9
"""Share of instants with an event before the first red finding above which h is blamed."""

_SEVERITY = {"info": -1, "green": 0, "amber": 1, "red": 2}
_DOTS = {"green": "🟢", "amber": "🟠", "red": "🔴"}


@dataclass(frozen=True)
class Finding:
    """One thing the verdict found.

    Attributes:
        kind: ``breach``, ``q``, ``dq``, ``u``, ``saturation``, ``chattering``, ``xi_near``, ``floor``, ``before_T``.
        level: ``red``, ``amber`` or ``info`` (shown, does not colour the verdict).
        count: Base samples (``q``, ``dq``, ``u``) or monitoring instants (the others; 0 for ``before_T``).
        first_s: [s] Simulated time of the first one (``before_T``: when the run ends).
        text: One line for a reader.
        phase: ``steady`` (t >= T), ``transient`` (t < T) or ``run`` (either).
        setting: For a thin margin (``xi_near``, ``floor``), the dotted path(s) of the setting(s)
            that set it, comma-separated (``controller.omega, controller.rho``; ``trigger.h``); else "".
    """

    kind: str
    level: str
    count: int
    first_s: float
    text: str
    phase: str = "run"
    setting: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "level": self.level,
            "count": self.count,
            "first_s": self.first_s,
            "text": self.text,
            "phase": self.phase,
            "setting": self.setting,
        }


@dataclass(frozen=True)
class Health:
    """The verdict.

    Attributes:
        level: ``green``, ``amber`` or ``red``.
        findings: Worst first (level, then earliest).
        cause: For red, the setting that most likely caused it (one line); else "".
        t_s: [s] Simulated time judged up to.
    """

    level: str
    findings: tuple[Finding, ...] = ()
    cause: str = ""
    t_s: float = 0.0

    @property
    def dot(self) -> str:
        """🟢, 🟠 or 🔴."""
        return _DOTS[self.level]

    @property
    def worst(self) -> Finding | None:
        """The finding that sets the level (None when green)."""
        return self.findings[0] if self.findings and self.findings[0].level != "info" else None

    def headline(self) -> str:
        """One line: the dot, the level and the worst finding with its count and first time."""
        w = self.worst
        if w is None:
            return f"{self.dot} healthy: no breach, no limit violation, no saturation after T, no chattering, no thin margin"
        more = len([f for f in self.findings if f.level != "info"]) - 1
        return f"{self.dot} {self.level}: {w.text}" + (f" (+{more} more)" if more > 0 else "")

    def short(self) -> str:
        """A few words: ``healthy``, or the worst finding without its details (the scene's label):
        ``4,107 velocity-limit violations``, ``12 barrier breaches``."""
        w = self.worst
        return "healthy" if w is None else re.split(r" \(| \[", w.text)[0]

    def as_dict(self) -> dict[str, Any]:
        """JSON-safe (``GET /api/state``'s ``health``)."""
        return {
            "level": self.level,
            "headline": self.headline(),
            "cause": self.cause,
            "t_s": self.t_s,
            "findings": [f.as_dict() for f in self.findings],
        }


@dataclass
class _Tally:
    count: int = 0
    first_s: float = math.inf

    def add(self, t: np.ndarray, bad: np.ndarray) -> None:
        idx = np.flatnonzero(bad)
        if idx.size:
            self.count += int(idx.size)
            self.first_s = min(self.first_s, float(t[idx[0]]))


_PHASES = ("transient", "steady")


def _tallies() -> dict[str, _Tally]:
    return {p: _Tally() for p in _PHASES}


@dataclass
class HealthMonitor:
    """The verdict of a record read incrementally.

    Args:
        params: The parameters at the start of the run.
        changes: Retunes (first monitoring row, parameters from there on), as
            for ``controller.metrics.summarize``; more may be appended
            between calls (rows already read keep the parameters they had).
        paper_h: [s] The paper's monitoring period for this case, if known
            (named in the cause of a red verdict).
        baseline: The comparison controller that runs (``wang2022``, ``chen2023``), or None for
            the paper's law: its record has no ||xi|| and its cause names it instead of the settings.
        duration: [s] When the run ends (its simulated duration), or None if unknown. Before T:
            the ``before_T`` finding (amber), from the start, since nothing after T will be checked.
    """

    params: PetcParams
    changes: Sequence[tuple[int, PetcParams]] = ()
    paper_h: float | None = None
    baseline: str | None = None
    duration: float | None = None
    _k: int = 0  # samples read
    _j: int = 0  # monitoring instants read
    _viol: dict[str, dict[str, _Tally]] = field(default_factory=lambda: {k: _tallies() for k in ("q", "dq", "u")})
    _sat: dict[str, _Tally] = field(default_factory=_tallies)
    _breach: _Tally = field(default_factory=_Tally)
    _near: _Tally = field(default_factory=_Tally)
    _chatter: _Tally = field(default_factory=_Tally)
    _chatter_worst: float = 0.0
    _floor: _Tally = field(default_factory=_Tally)
    _xi_max: float = 0.0
    _t_end: float = 0.0
    _arrays: Mapping[str, np.ndarray] = field(default_factory=dict)
    _share: tuple[float, float] | None = None
    _scan: RunScan | None = None  # for feed(); take() reads another's

    def _sets(self) -> list[tuple[int, PetcParams]]:
        return [(0, self.params), *((int(j), p) for j, p in self.changes)]

    def feed(self, arrays: Mapping[str, np.ndarray], n_samples: int | None = None, n_monitor: int | None = None) -> HealthMonitor:
        """Read the rows added since the last call (rows below ``n_samples`` / ``n_monitor`` must be final)."""
        ns = int(np.asarray(arrays["t"]).size if n_samples is None else n_samples)
        nm = int(np.asarray(arrays["mon_idx"]).size if n_monitor is None else n_monitor)
        if ns < self._k or nm < self._j:
            raise ValueError("the record shrank: feed a new HealthMonitor for a new run")
        if self._scan is None:
            self._scan = RunScan(self.params)
        return self.take(arrays, self._scan.feed(arrays, self.changes, ns, nm))

    def take(self, arrays: Mapping[str, np.ndarray], new: NewRows) -> HealthMonitor:
        """Add the rows a :class:`~controller.scan.RunScan` of this run read from ``arrays``; returns self.

        For readers that share one scan (the live session's metrics and this
        verdict read each new row once); :meth:`feed` is this with a scan of its own.
        """
        if new.restarted:  # a retune dated into rows already judged: judge them all again
            self._zero()
        t = np.asarray(arrays["t"])
        for sp in new.spans:
            if sp.k1 > sp.k0:
                ts = t[sp.k0 : sp.k1]
                for name in ("q", "dq", "u"):
                    bad = sp.outside[name]
                    if bad.any():
                        self._viol[name]["transient"].add(ts, bad & ~sp.steady)
                        self._viol[name]["steady"].add(ts, bad & sp.steady)
            if sp.j1 > sp.j0:
                tm = t[np.asarray(arrays["mon_idx"])[sp.j0 : sp.j1]]
                steady, ratio = sp.steady_rows, sp.xi_ratio
                self._sat["transient"].add(tm, sp.saturated & ~steady)
                self._sat["steady"].add(tm, sp.saturated & steady)
                self._breach.add(tm, ratio >= 1.0)
                self._near.add(tm, (ratio > XI_NEAR) & (ratio < 1.0))
                self._xi_max = max(self._xi_max, float(ratio.max()))
        ns, nm = new.n_samples, new.n_monitor
        if nm > self._j:
            t_T = self.params.law.T - 0.5 * self.params.dt
            mon_idx, event = np.asarray(arrays["mon_idx"]), np.asarray(arrays["event"])
            self._chattering(t, mon_idx, event, self._j, nm, t_T)
            if self.baseline is None:
                self._at_floor(t, mon_idx, event, self._j, nm, t_T)
        self._k, self._j = ns, nm
        self._t_end = float(t[ns - 1] + self.params.dt) if ns else 0.0
        self._arrays = arrays
        return self

    def _zero(self) -> None:
        """Forget every row read (the scan starts over)."""
        fresh = HealthMonitor(self.params)
        for f in fields(self):
            if f.name.startswith("_") and f.name != "_scan":
                setattr(self, f.name, getattr(fresh, f.name))

    def _chattering(self, t: np.ndarray, mon_idx: np.ndarray, event: np.ndarray, j0: int, j1: int, t_T: float) -> None:
        """The 1 s windows ending at the new instants j0..j1-1 and lying after T (reads only those rows and one window before)."""
        t_first = float(t[mon_idx[j0]]) - CHATTER_WINDOW_S
        if float(t[mon_idx[j1 - 1]]) - CHATTER_WINDOW_S < t_T:
            return
        k_lo = int(np.searchsorted(t, t_first - self.params.dt, side="left"))
        base = int(np.searchsorted(mon_idx[:j1], k_lo, side="left"))
        tm = t[mon_idx[base:j1]]  # rows base..j1-1
        start_t = tm[j0 - base :] - CHATTER_WINDOW_S
        ok = start_t >= t_T
        jj = np.arange(j0, j1)[ok] - base
        lo = np.searchsorted(tm, start_t[ok], side="left")
        cs = np.concatenate(([0], np.cumsum(event[base:j1], dtype=np.int64)))
        frac = (cs[jj + 1] - cs[lo]) / (jj + 1 - lo)
        self._chatter.add(tm[jj], frac > CHATTER_FRACTION)
        self._chatter_worst = max(self._chatter_worst, float(frac.max()))

    def _at_floor(self, t: np.ndarray, mon_idx: np.ndarray, event: np.ndarray, j0: int, j1: int, t_T: float) -> None:
        """The new instants j0..j1-1 with an event one period after an event, both after T (reads one row before)."""
        lo = max(j0, 1)
        if j1 <= lo:
            return
        e = np.asarray(event[lo - 1 : j1], dtype=bool)
        tm = t[mon_idx[lo - 1 : j1]]
        self._floor.add(tm[1:], e[1:] & e[:-1] & (tm[:-1] >= t_T))

    def _event_share_until(self, t_s: float) -> float:
        """Share of the instants from t = 0 to ``t_s`` (inclusive) with an event (cached: those rows are final)."""
        if self._share is None or self._share[0] != t_s:
            a = self._arrays
            mon_idx = np.asarray(a["mon_idx"])[: self._j]
            n = int(np.searchsorted(mon_idx, np.searchsorted(np.asarray(a["t"]), t_s, side="right"), side="left"))
            self._share = (t_s, float(np.count_nonzero(np.asarray(a["event"])[:n])) / n if n else 0.0)
        return self._share[1]

    def verdict(self) -> Health:
        """The verdict of the rows read so far."""
        found: list[Finding] = []
        T = self.params.law.T
        omega = self._current().law.omega
        b = self._breach
        if b.count:
            found.append(
                Finding(
                    "breach",
                    "red",
                    b.count,
                    b.first_s,
                    f"{b.count:,} barrier breaches (‖xi‖ ≥ omega; max {self._xi_max:.3g} omega)",
                )
            )
        units = {"q": "q", "dq": "velocity", "u": "torque"}
        for name, by_phase in self._viol.items():
            for phase in _PHASES:
                tal = by_phase[phase]
                if tal.count:
                    when = "after T" if phase == "steady" else f"before T = {T:g} s"
                    found.append(
                        Finding(
                            name,
                            "red" if phase == "steady" else "amber",
                            tal.count,
                            tal.first_s,
                            f"{tal.count:,} {units[name]}-limit violations [samples] {when}",
                            phase,
                        )
                    )
        s = self._sat["steady"]
        if s.count:
            found.append(
                Finding("saturation", "red", s.count, s.first_s, f"u saturated at {s.count:,} instants after T", "steady")
            )
        s = self._sat["transient"]
        if s.count:
            found.append(
                Finding(
                    "saturation",
                    "info",
                    s.count,
                    s.first_s,
                    f"u saturated at {s.count:,} instants before T (by design while the time-base generator is steep)",
                    "transient",
                )
            )
        c = self._chatter
        if c.count:
            found.append(
                Finding(
                    "chattering",
                    "amber",
                    c.count,
                    c.first_s,
                    f"chattering: events at up to {100 * self._chatter_worst:.0f} % of the instants of a "
                    f"{CHATTER_WINDOW_S:g} s window after T ({c.count:,} instants)",
                    "steady",
                )
            )
        n = self._near
        if n.count and not b.count:
            found.append(self._xi_near(n, omega))
        f = self._floor
        if f.count:
            found.append(self._floor_finding(f))
        short = self._before_T()
        if short is not None:
            found.append(short)
        found.sort(key=lambda f: (-_SEVERITY[f.level], f.first_s))
        level = max((f.level for f in found if f.level != "info"), key=_SEVERITY.__getitem__, default="green")
        cause = self._cause([f for f in found if f.level == "red"]) if level == "red" else ""
        return Health(level=level, findings=tuple(found), cause=cause, t_s=self._t_end)

    def _xi_near(self, n: _Tally, omega: float) -> Finding:
        """The ``xi_near`` finding: max ||xi|| / omega above :data:`XI_NEAR`, the barrier and its settings named."""
        return Finding(
            "xi_near",
            "amber",
            n.count,
            n.first_s,
            f"max ‖xi‖ / omega = {self._xi_max:.2f} (> {XI_NEAR:g} at {n.count:,} instant{'s' if n.count != 1 else ''}; "
            f"omega = {omega:g} rad/s): "
            "the barrier is close; raise controller.omega (its radius) or controller.rho (its gain), "
            "or transmit more often (lower trigger.alpha)",
            setting="controller.omega, controller.rho",
        )

    def _floor_finding(self, f: _Tally) -> Finding:
        """The ``floor`` finding: events one period h apart after T, ``trigger.h`` named."""
        h = self._current().trigger.h
        return Finding(
            "floor",
            "amber",
            f.count,
            f.first_s,
            f"trigger at its floor (min inter-event time after T = h = {_ms(h)}: {f.count:,} events one period "
            "after the last): trigger.h sets the floor, and the trigger may have wanted to fire sooner; "
            "lower h, or space the events with a larger trigger.alpha or beta0",
            "steady",
            setting="trigger.h",
        )

    def _before_T(self) -> Finding | None:
        """The ``before_T`` finding when the run ends before T (None otherwise, or when its end is unknown)."""
        T, end = self.params.law.T, self.duration
        if end is None or end >= T - 0.5 * self.params.dt:
            return None
        ended = self._t_end >= end - 0.5 * self.params.dt
        done = "ended" if ended else "ends"
        checked = "was" if ended else "will be"
        return Finding(
            "before_T",
            "amber",
            0,
            float(end),
            f"the run {done} before T (at t = {end:g} s, T = {T:g} s): nothing after T {checked} checked "
            "(limits and saturation in the steady state, chattering)",
            "steady",
        )

    def _current(self) -> PetcParams:
        sets = self._sets()
        return next((p for j, p in reversed(sets) if j <= self._j), self.params)

    def _cause(self, red: list[Finding]) -> str:
        first = min(red, key=lambda f: f.first_s)
        p = self._current()
        if self.baseline is not None:
            return (
                f"the comparison controller {self.baseline} runs, not the paper's law: it has no barrier or state "
                "constraint of its own (docs/paper-map.md §8, §9); its gains and trigger set this"
            )
        h = p.trigger.h
        if first.kind in ("breach", "q", "dq", "u"):
            share = self._event_share_until(first.first_s)
            if share >= H_CAUSE_FRACTION:
                vs = ""
                if self.paper_h is not None and h > 1.5 * self.paper_h:
                    vs = f" is {h / self.paper_h:.3g}x the paper's {_ms(self.paper_h)}"
                what = "breach" if first.kind == "breach" else f"{first.kind} violation"
                return (
                    f"h = {_ms(h)}{vs}: the trigger fired at {100 * share:.0f} % of the instants before the first "
                    f"{what} (t = {first.first_s:.3g} s) and could not keep up: "
                    f"it samples too rarely for these gains; try h <= {_ms(h / 2)}"
                )
        if first.kind == "breach":
            return (
                f"omega = {p.law.omega:g} rad/s too small for the error: ‖xi‖ reached {self._xi_max:.3g} omega "
                f"(first breach at t = {first.first_s:.3g} s; a kick or a disturbance beyond the law's margin?); "
                "raise controller.omega or lower the disturbance"
            )
        if first.kind == "saturation":
            return "torque limits hit after T: the law asks for more than u_lo / u_hi allow; lower K or rho"
        return (
            f"{first.kind} limits left after T (first at t = {first.first_s:.3g} s): the state constraint did not hold; "
            "lower K or rho, and check that the reference keeps inside the limits"
        )


def _ms(h: float) -> str:
    return f"{h * 1e3:.3g} ms"


def health(
    record_or_arrays: Any,
    params: PetcParams,
    t_now: float | None = None,
    *,
    changes: Sequence[tuple[int, PetcParams]] | None = None,
    paper_h: float | None = None,
    baseline: str | None = None,
    duration: float | None = None,
) -> Health:
    """The verdict of a run record.

    Args:
        record_or_arrays: A ``RunRecord`` (its filled part), a ``LoadedRun``, or a mapping of
            the record's arrays (``t, q, dq, u, mon_idx, u_c, event, xi``; ``q_true, dq_true`` with noise).
        params: The parameters at the start of the run.
        t_now: [s] Judge the samples before this time only (None: the whole record).
        changes: Retunes as for ``controller.metrics.summarize``; None: from the record's
            ``param_changes`` if it has them.
        paper_h: [s] The paper's h for this case, named in a red verdict's cause.
        baseline: The comparison controller of the run, if one ran (see :class:`HealthMonitor`).
        duration: [s] When the run ends (see :class:`HealthMonitor`); None: unknown (a record's filled
            part may be a run still going).
    """
    arrays: Mapping[str, np.ndarray]
    rec_changes: list[dict[str, Any]] = []
    if hasattr(record_or_arrays, "view"):
        arrays = record_or_arrays.view()
        rec_changes = list(getattr(record_or_arrays, "param_changes", []))
    elif hasattr(record_or_arrays, "arrays"):
        arrays = record_or_arrays.arrays
        rec_changes = list(getattr(record_or_arrays, "param_changes", []))
    else:
        arrays = record_or_arrays
    if changes is None:
        changes = _changes_of(rec_changes)
    t = np.asarray(arrays["t"])
    ns = int(t.size)
    nm = int(np.asarray(arrays["mon_idx"]).size)
    if t_now is not None:
        ns = int(np.searchsorted(t, t_now - 0.5 * params.dt, side="left"))
        nm = int(np.searchsorted(np.asarray(arrays["mon_idx"])[:nm], ns, side="left"))
    return HealthMonitor(params, changes, paper_h, baseline, duration).feed(arrays, ns, nm).verdict()


def _changes_of(param_changes: list[dict[str, Any]]) -> list[tuple[int, PetcParams]]:
    if not param_changes:
        return []
    from server.schema import preset_from_dict

    return [(int(c["mon_index"]), preset_from_dict(c["params"], source="param_changes").to_params()) for c in param_changes]
