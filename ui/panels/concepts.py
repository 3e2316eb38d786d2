"""The Concepts tab: what the page shows, written out, with the live values of the run.

Four parts, top to bottom:

1. **The law and the trigger rule** (:func:`law_markdown`): the errors, the
   time-base generator, the transformed and filtered errors, the barrier,
   the saturation and the periodic event trigger, in plain notation with the
   settings in force (docs/paper-map.md §2 and §3 state them in full).
2. **Now** (:func:`live_markdown`): at the last monitoring instant of the
   run, the two sides of the trigger test ``||u_c - u||`` against
   ``alpha ||u|| + beta(t)`` (from ``controller.trigger``, as the Plots tab
   draws them), ``||xi||`` against ``omega`` and the time-base generator's
   values. The numbers are those of the record ``GET /api/run.npz`` holds,
   and ``||xi||`` is ``GET /api/state``'s ``xi_norm``.
3. **Two small charts** (uPlot): p1(t), p2(t) and beta(t) over [0, T] (a
   little past T, where they vanish), redrawn when T or beta0 change.
4. **The scene's legend** (:data:`SCENE_LEGEND`): the ghost arm, the trails,
   the joint rings, the end-effector marker, the event counter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from controller.tbg import tbg
from controller.trigger import beta, gap_and_threshold
from server.live.session import Snapshot
from server.schema import units

from .._plots import point_series
from .base import Panel, PanelContext

__all__ = [
    "ConceptsPanel",
    "TriggerNow",
    "trigger_now",
    "last_event_row",
    "law_markdown",
    "live_markdown",
    "tbg_curves",
    "SCENE_LEGEND",
    "CONCEPTS_PERIOD_S",
    "LIVE_DIGITS",
]

CONCEPTS_PERIOD_S = 0.25
"""[s] Between two refreshes of the live values."""

LIVE_DIGITS = 6
"""Significant digits of the live values (enough to compare them with the REST API's)."""

_CURVE_POINTS = 121
_PAST_T = 1.2
"""The charts run to 1.2 T: past T, p1, p2 and beta stay 0."""
_P1_COLOR, _P2_COLOR, _BETA_COLOR, _NOW_COLOR = "#1c7ed6", "#2b8a3e", "#0c8599", "#e03131"  # violet is A's (ui._plots)


def _num(x: float, unit: str = "") -> str:
    return units.fmt(x, f".{LIVE_DIGITS}g", unit=unit, missing="–")


@dataclass(frozen=True)
class TriggerNow:
    """The trigger test and the barrier at one monitoring instant (all from the run record).

    Attributes:
        row: The monitoring row (``n_monitor - 1``).
        t: [s] The instant.
        gap: [N m] ``||u_c - u||``, the left side of the test (u: the input held before the instant).
        u_norm: [N m] ``||u||``.
        alpha: The relative threshold in force.
        beta0: [N m/s] The slope of the absolute threshold in force.
        beta: [N m] ``beta(t)``.
        threshold: [N m] ``alpha ||u|| + beta(t)``, the right side.
        event: Whether u_c was transmitted at the instant (the record's ``event``).
        xi_norm: ``||xi||`` at the instant.
        omega: The barrier radius in force.
        p1, p2: The time-base generator at t (p2 in s).
        T: [s] The prescribed time.
        mode: ``trigger.mode`` of the run (``time``: every instant is an event, the test is not used).
        first: The run's first instant (t = 0), always an event.
    """

    row: int
    t: float
    gap: float
    u_norm: float
    alpha: float
    beta0: float
    beta: float
    threshold: float
    event: bool
    xi_norm: float
    omega: float
    p1: float
    p2: float
    T: float
    mode: str
    first: bool


def last_event_row(snap: Snapshot) -> int | None:
    """The monitoring row of the last event of ``snap``'s run (None before the first)."""
    ev = np.flatnonzero(snap.record.arrays["event"][: int(snap.n_monitor)])
    return int(ev[-1]) if ev.size else None


def trigger_now(snap: Snapshot, row: int | None = None) -> TriggerNow | None:
    """The trigger test of eq:petc_mechanism and ||xi|| against omega at a monitoring row of ``snap``.

    ``row``: the last monitoring instant when None. None before the first
    instant. The held input u is the record's u one base sample before the
    instant (zeros at t = 0), alpha, beta0 and omega those in force at that
    row (``RunRecord.in_force``): the same arithmetic as the Plots tab's
    trigger chart.
    """
    nm = int(snap.n_monitor)
    if nm < 1:
        return None
    rec = snap.record
    a = rec.arrays
    j = nm - 1 if row is None else int(row)
    if not 0 <= j < nm:
        raise IndexError(f"monitoring row {j} is outside the filled rows 0..{nm - 1}")
    k = int(a["mon_idx"][j])
    u_c = np.asarray(a["u_c"][j], dtype=float)
    u = np.asarray(a["u"][k - 1], dtype=float) if k > 0 else np.zeros_like(u_c)
    t = float(a["t"][k])
    rows = np.array([j])
    alpha = float(rec.in_force(rows, "trigger", "alpha")[0])
    beta0 = float(rec.in_force(rows, "trigger", "beta0")[0])
    omega = float(rec.in_force(rows, "controller", "omega")[0])
    T = float(rec.params["controller"]["T"])  # reset-only: the run's own
    gap, thr = gap_and_threshold(u_c[None, :], u[None, :], np.array([t]), alpha=alpha, beta0=beta0, T=T)
    g = tbg(t, T)
    return TriggerNow(
        row=j,
        t=t,
        gap=float(gap[0]),
        u_norm=float(np.linalg.norm(u)),
        alpha=alpha,
        beta0=beta0,
        beta=float(beta(t, beta0, T)),
        threshold=float(thr[0]),
        event=bool(a["event"][j]),
        xi_norm=float(np.linalg.norm(a["xi"][j])),
        omega=omega,
        p1=g.p1,
        p2=g.p2,
        T=T,
        mode=str(rec.params["trigger"]["mode"]),
        first=k == 0,
    )


def law_markdown(preset: Any) -> str:
    """The law, the filtered error, the barrier and the trigger rule, with the settings of ``preset`` in force."""
    c, tr = preset.controller, preset.trigger
    K = np.atleast_1d(np.asarray(c.K, dtype=float))
    k_txt = f"K = {K[0]:g} 1/s" if np.all(K == K[0]) else f"K = diag({', '.join(f'{v:g}' for v in K)}) 1/s"
    mode = {"petc": "", "cetc": " (mode cetc: checked at every base sample)", "time": " (mode time: u ← u_c at every instant)"}
    baseline = getattr(preset, "baseline", None)
    note = (
        [f"_This run uses the comparison controller {baseline.kind}; below is the paper's law, which it replaces._", ""]
        if baseline is not None
        else []
    )
    return "\n".join(
        note
        + [
            "**The law** (eq:petc_control_policy), evaluated at every monitoring instant t = l·h:",
            "",
            "- tracking error: e = q − q_r, ė = q̇ − q̇_r (q_r: the reference, the ghost arm)",
            f"- time-base generator (eq:petc_TBG): p₁(t), p₂(t), quintics on [0, T], T = {c.T:g} s; "
            "p₁(0) = 1, p₂′(0) = 1, both 0 from T on (chart below)",
            "- transformed error (eq:petc_transformed_error): ε = e − (p₁ e(0) + p₂ ė(0)): 0 at t = 0, equal to e from T on",
            f"- **filtered error** (eq:petc_filter): ξ = ε̇ + K ε, {k_txt}",
            f"- **barrier**: Π = ρ‖ξ‖ / (ω − ‖ξ‖), ρ = {c.rho:g} N m, ω = {c.omega:g} rad/s: the gain grows without bound "
            "as ‖ξ‖ nears ω, which keeps ‖ξ‖ < ω (a run that reaches it counts a breach)",
            "- torque: τ_c = −ρ (Υ + √2 ‖χ‖) ξ / (ω − ‖ξ‖), Υ = 4 max{1, ‖ε‖, ‖ε̇‖, ‖ε‖‖ε̇‖}, "
            f"χ̇ = −γ₁ χ + γ₁ γ₂ J ξ (γ₁ = {c.gamma1:g}, γ₂ = {c.gamma2:g})",
            "- saturation (eq:petc_saturation_function): u_c = τ_c clipped to [u_lo, u_hi], joint by joint",
            "",
            f"**The trigger rule** (eq:petc_mechanism){mode.get(tr.mode, '')}: every h = {1e3 * tr.h:g} ms, "
            "u ← u_c (an event, a transmission) iff",
            "",
            "**‖u_c − u‖ ≥ α ‖u‖ + β(t)**,  with β(t) = β₀ (T − t) before T, 0 after,",
            "",
            f"α = {tr.alpha:g}, β₀ = {tr.beta0:g} N m/s; between events the input u is held (zero-order hold). "
            "Details: docs/paper-map.md §2, §3.",
        ]
    )


def live_markdown(
    now: TriggerNow | None, *, last_event: TriggerNow | None = None, last_event_t: float = math.nan, baseline: str | None = None
) -> str:
    """The live values at the last monitoring instant, as a table; then the test at the last event, when given."""
    if baseline:
        return f"_This run uses the comparison controller {baseline}: the paper's trigger test and ξ do not apply._"
    if now is None:
        return "_waiting for the first monitoring instant_"
    if now.first:
        verdict = "yes (t = 0 is always an event)"
    elif now.mode == "time":
        verdict = "yes (mode time: every instant)"
    else:
        verdict = "**yes**: left ≥ right" if now.event else "no: left < right, u is held"
    ratio = now.xi_norm / now.omega if now.omega > 0 else math.nan
    rows = [
        ("monitoring instant t", _num(now.t, "s")),
        ("left: ‖u_c − u‖", _num(now.gap, "N m")),
        ("right: α ‖u‖ + β(t)", _num(now.threshold, "N m")),
        ("  α ‖u‖", f"{now.alpha:g} × {_num(now.u_norm)} = {_num(now.alpha * now.u_norm, 'N m')}"),
        ("  β(t) = β₀ (T − t)⁺", _num(now.beta, "N m")),
        ("event at this instant", verdict),
        ("‖ξ‖", _num(now.xi_norm)),
        ("ω (barrier radius)", f"{now.omega:g} (‖ξ‖/ω = {100 * ratio:.3g} %)"),
        ("p₁(t), p₂(t)", f"{_num(now.p1)}, {_num(now.p2, 's')}"),
        ("last event at", _num(last_event_t, "s")),
    ]
    lines = ["**Now**, at the last monitoring instant:", "", "| | |", "|---|---|"]
    lines += [f"| {a} | {b} |" for a, b in rows]
    ev = last_event
    if ev is not None and not ev.first and ev.mode != "time":
        lines += [
            "",
            f"At the last event (t = {_num(ev.t, 's')}) the test fired: ‖u_c − u‖ = {_num(ev.gap, 'N m')} "
            f"≥ α ‖u‖ + β(t) = {_num(ev.threshold, 'N m')}, and u became u_c.",
        ]
    return "\n".join(lines)


def tbg_curves(T: float, beta0: float, *, points: int = _CURVE_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, p1, p2, beta) on [0, 1.2 T]: the time-base generator (eq:petc_TBG) and beta(t) of eq:petc_mechanism."""
    t = np.linspace(0.0, _PAST_T * T, points)
    g = [tbg(float(x), T) for x in t]
    p1 = np.array([v.p1 for v in g])
    p2 = np.array([v.p2 for v in g])
    return t, p1, p2, np.asarray(beta(t, beta0, T), dtype=float)


SCENE_LEGEND = "\n".join(
    [
        "**The scene**:",
        "",
        "- the solid arm: the robot, q(t) (the plant, MuJoCo)",
        "- the translucent blue arm (ghost): the reference posture q_r(t) the law tracks",
        "- the translucent violet arm, while a run is pinned as A (Runs tab): A's posture at the same sim time",
        "- the orange trail: the end effector's path; the blue trail: the reference's",
        "- the ring at each joint: its margin to the position limits [q_lo, q_hi]: green from 20 % of the range, "
        "orange at 10 %, red at 2 % and beyond the limit",
        "- the sphere at the end effector: flashes yellow at each event (a transmission of u_c), "
        "glows orange and grows with the event rate",
        "- the label above the arm: the run's health verdict (Run tab), its events so far and its transmission "
        "(events over base samples, as in the Metrics tab)",
    ]
)
"""What each element of the 3D scene (``ui._scene.ArmScene``) means."""


class ConceptsPanel(Panel):
    """The "Concepts" tab of the side panel.

    Args:
        ctx: The page's shared context.
        side: The side panel the tab goes in.
        period_s: [s] Between two refreshes of the live values.

    Attributes:
        law_md: The law and the trigger rule (with the settings in force).
        live_md: The live values at the last monitoring instant.
        tbg_plot, beta_plot: The charts of p1, p2 and of beta over [0, 1.2 T], with a
            point "now" on p1 and on beta at the last monitoring instant.
        legend_md: The scene's legend.
        now: The values :attr:`live_md` shows (None before the first instant).
    """

    name = "concepts"

    def __init__(self, ctx: PanelContext, side: viser.PanelHandle, *, period_s: float = CONCEPTS_PERIOD_S) -> None:
        super().__init__(ctx)
        self._side = side
        self.period_s = period_s
        self.now: TriggerNow | None = None
        self._curves_key: tuple[float, float] | None = None
        self._curves: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._now_index = -1  # the grid point the "now" marks sit on (-1: not drawn yet)
        self._law_of: Any = None  # the settings the law's text was written for

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        z = np.zeros(2)
        nan = np.array([0.0, np.nan])  # never NaN throughout (see _mark_now)
        x_axis = uplot.Axis(label="t [s]")
        x_scale = {"x": uplot.Scale(time=False, auto=True)}
        with self._keep(self._side.add_tab("Concepts")):
            self.law_md = gui.add_markdown(law_markdown(snap.preset))
            self._law_of = snap.preset
            self.live_md = gui.add_markdown("_waiting for the first monitoring instant_")
            self.tbg_plot = gui.add_uplot(
                (z, z, z, nan),
                (
                    uplot.Series(label="t [s]"),
                    uplot.Series(label="p1(t)", stroke=_P1_COLOR, width=1.5, scale="y"),
                    uplot.Series(label="p2(t) [s]", stroke=_P2_COLOR, width=1.5, scale="y"),
                    point_series("now", _NOW_COLOR, size=8),
                ),
                title="Time-base generator p1, p2 (0 from T on)",
                scales={**x_scale, "y": uplot.Scale(auto=True)},
                axes=(x_axis, uplot.Axis(scale="y")),
                legend=uplot.Legend(show=True),
                aspect=2.2,
            )
            self.beta_plot = gui.add_uplot(
                (z, z, nan),
                (
                    uplot.Series(label="t [s]"),
                    uplot.Series(label="beta(t) [N m]", stroke=_BETA_COLOR, width=1.5, scale="y"),
                    point_series("now", _NOW_COLOR, size=8),
                ),
                title="Absolute threshold beta(t) = beta0 (T - t), 0 from T on",
                scales={**x_scale, "y": uplot.Scale(auto=True)},
                axes=(x_axis, uplot.Axis(scale="y", label="[N m]")),
                legend=uplot.Legend(show=True),
                aspect=2.2,
            )
            self.legend_md = gui.add_markdown(SCENE_LEGEND)
        self._draw_curves(snap)

    def sync(self, snap: Snapshot) -> None:
        self._follow_settings(snap)

    def _follow_settings(self, snap: Snapshot) -> None:
        """The law's text and the curves for the settings in force, when they changed.

        Called at every update too: a change typed while paused is in force only
        once the next step runs it, and that step bumps no settings version
        (the sync had shown the settings still in force: a step after an edit
        kept the old alpha on the tab).
        """
        if snap.preset is self._law_of:
            return
        self._law_of = snap.preset
        md = law_markdown(snap.preset)
        if md != self.law_md.content:
            self.law_md.content = md
        self._draw_curves(snap)

    def update(self, snap: Snapshot) -> None:
        self._follow_settings(snap)
        baseline = (snap.record.params or {}).get("baseline")
        self.now = None if baseline else trigger_now(snap)
        last = None
        if self.now is not None:
            row = last_event_row(snap)
            last = self.now if row == self.now.row else (trigger_now(snap, row) if row is not None else None)
        md = live_markdown(
            self.now, last_event=last, last_event_t=snap.last_event_t, baseline=baseline.get("kind") if baseline else None
        )
        if md != self.live_md.content:
            self.live_md.content = md
        self._mark_now(self.now.t if self.now is not None else math.nan)

    def _mark_now(self, t: float) -> None:
        """Move the "now" points to the grid point nearest ``t``; sent only when they move.

        Before the first instant they sit at t = 0, past the charts' end at
        its last point: never nowhere, as uPlot draws no chart at all for a
        series that is NaN throughout.
        """
        if self._curves is None:
            return
        tt, p1, _, b = self._curves
        i = int(np.argmin(np.abs(tt - t))) if math.isfinite(t) else 0
        if i == self._now_index:
            return
        self._now_index = i
        on = np.arange(tt.size) == i
        self.tbg_plot.data = (*self.tbg_plot.data[:3], np.where(on, p1, np.nan))
        self.beta_plot.data = (*self.beta_plot.data[:2], np.where(on, b, np.nan))

    def _draw_curves(self, snap: Snapshot) -> None:
        """The two charts for the settings in force; only when T or beta0 changed."""
        key = (float(snap.preset.controller.T), float(snap.preset.trigger.beta0))
        if key == self._curves_key:
            return
        self._curves_key = key
        self._curves = t, p1, p2, b = tbg_curves(*key)
        nan = np.full_like(t, np.nan)
        self.tbg_plot.data = (t, p1, p2, nan)
        self.beta_plot.data = (t, b, nan)
        self._now_index = -1
        self._mark_now(self.now.t if self.now is not None else math.nan)
