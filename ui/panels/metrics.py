"""The Metrics tab: ``session.metrics()`` and the latest state, as a table."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser

from server.live.session import Snapshot

from ._format import fmt, ms
from .base import Panel, PanelContext

__all__ = ["MetricsPanel", "metrics_markdown"]


class MetricsPanel(Panel):
    """The "Metrics" tab of the side panel.

    Args:
        ctx: The page's shared context.
        side: The side panel the tab goes in.
        period_s: [s] Between two refreshes.
    """

    name = "metrics"

    def __init__(self, ctx: PanelContext, side: viser.PanelHandle, *, period_s: float = 0.5) -> None:
        super().__init__(ctx)
        self._side = side
        self.period_s = period_s

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        with self._keep(self._side.add_tab("Metrics")):
            self.md = gui.add_markdown("_waiting for the first samples_")

    def update(self, snap: Snapshot) -> None:
        if snap.n_samples == 0:
            return
        md = metrics_markdown(self.ctx.session.metrics(), snap)
        if md != self.md.content:
            self.md.content = md


def _margin(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, int]:
    """Smallest distance of ``x`` to its box (negative: outside), and the joint (0-based)."""
    m = np.minimum(x - lo, hi - x)
    i = int(np.argmin(m))
    return float(m[i]), i


def metrics_markdown(m: dict[str, Any], snap: Snapshot) -> str:
    """The metrics table: ``m`` (``session.metrics()``) and the latest state of ``snap``."""
    lim = snap.preset.limits
    rmse = [x for x in m.get("rmse_q_deg", []) if math.isfinite(x)]
    if rmse:
        j = int(np.argmax(m["rmse_q_deg"]))
        rmse_s = f"{max(rmse):.3g} deg (j{j + 1})"
    else:
        rmse_s = f"– (from t = T = {snap.preset.controller.T:g} s)"
    rmse_dq = [x for x in m.get("rmse_dq_deg_s", []) if math.isfinite(x)]
    rmse_dq_s = f"{max(rmse_dq):.3g} deg/s" if rmse_dq else "–"
    mq, jq = _margin(snap.q, np.asarray(lim.q_lo), np.asarray(lim.q_hi))
    mdq, jdq = _margin(snap.dq, np.asarray(lim.dq_lo), np.asarray(lim.dq_hi))
    u_last = snap.record.arrays["u"][snap.n_samples - 1]
    mu, ju = _margin(u_last, np.asarray(lim.u_lo), np.asarray(lim.u_hi))
    v = m.get("violations", {})
    omega = snap.preset.controller.omega
    rows = [
        ("events", f"{m.get('events', 0)} · {fmt(m.get('transmission_pct'), '%', 4)} of samples"),
        (
            "inter-event time min / mean / max",
            f"{ms(m.get('iet_min_s'))} / {ms(m.get('iet_mean_s'))} / {ms(m.get('iet_max_s'))} ms",
        ),
        ("steady-state RMSE q (max joint)", rmse_s),
        ("steady-state RMSE dq (max)", rmse_dq_s),
        ("‖xi‖ / omega now · max", f"{snap.xi_norm / omega:.3f} · {fmt(m.get('max_xi_over_omega'))}"),
        ("barrier breaches", str(m.get("barrier_breaches", 0))),
        ("margin to q limits (now)", f"{mq:.3g} rad (j{jq + 1})"),
        ("margin to dq limits (now)", f"{mdq:.3g} rad/s (j{jdq + 1})"),
        ("margin to u limits (now)", f"{mu:.3g} N m (j{ju + 1})"),
        ("violations q / dq / u [samples]", f"{v.get('q', 0)} / {v.get('dq', 0)} / {v.get('u', 0)}"),
    ]
    paper = snap.preset.paper
    if paper is not None and paper.transmission_pct is not None:
        rows.append(("paper: transmission · mean IET", f"{paper.transmission_pct:g} % · {ms(paper.iet_mean_s)} ms"))
    body = "\n".join(f"| {k} | {val} |" for k, val in rows)
    md = f"| metric | value |\n|---|---|\n{body}\n\n_run {snap.run_id}, {m.get('sim_s', snap.t):.2f} s simulated_"
    note = _evaluated_with_note(m.get("evaluated_with"))
    return md + (f"\n\n*{note}*" if note else "")


def _evaluated_with_note(value: Any) -> str:
    """The metrics' ``evaluated_with`` (which parameters the violations and breaches were judged with), as text.

    The session may or may not say (a text, or a mapping of names to values); "" when it does not.
    """
    if value is None or (isinstance(value, (str, dict)) and not value):
        return ""
    if isinstance(value, dict):
        text = ", ".join(f"{k} = {v}" for k, v in value.items())
    else:
        text = str(value)
    text = " ".join(text.replace("*", "×").replace("`", "'").split())  # one line, no markup of its own
    return f"Violations and barrier breaches evaluated with: {text}"
