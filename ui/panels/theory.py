"""The Theory tab: each bound of the paper beside what the run measured (and the figures the other panels show)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from server.live.session import Snapshot
from server.studies.bounds import TheoryNotApplicable

from ._format import g4, ms
from .base import Panel, PanelContext

__all__ = ["TheoryPanel", "theory_markdown", "THEORY_PERIOD_S", "THEORY_ROWS", "H_STAR_MEANING"]

THEORY_PERIOD_S = 2.0
"""[s] Between updates of the Theory tab (a pass over the record each)."""


class TheoryPanel(Panel):
    """The "Theory" tab of the side panel.

    It publishes the figures as ``ctx.theory`` (None while the theory does
    not apply, e.g. to a comparison controller): the status line shows the
    bound a, the note under h compares h with h*.

    Args:
        ctx: The page's shared context.
        side: The side panel the tab goes in.
        source: Returns the theory's figures for the current run
            (``server.studies.bounds.LiveTheory``), or None when there are
            none yet; raises ``ValueError`` when the theory does not apply.
    """

    name = "theory"
    period_s = THEORY_PERIOD_S

    def __init__(self, ctx: PanelContext, side: viser.PanelHandle, source: Callable[[], dict[str, Any] | None]) -> None:
        super().__init__(ctx)
        self._side = side
        self._source = source

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        with self._keep(self._side.add_tab("Theory")):
            self.md = gui.add_markdown("_waiting for the first monitoring instants_")

    def teardown(self) -> None:
        self.ctx.theory = None
        super().teardown()

    def update(self, snap: Snapshot) -> None:
        try:
            th = self._source()
        except TheoryNotApplicable as e:  # a comparison controller is running
            note = f"_{e}._"
            if note != self.md.content:
                self.md.content = note
            self.ctx.theory = None
            return
        if th is None or th.get("run_id", snap.run_id) != snap.run_id:
            return
        self.ctx.theory = th
        md = theory_markdown(th)
        if md != self.md.content:
            self.md.content = md


THEORY_ROWS: tuple[tuple[str, str, str], ...] = (
    ("prescribed error bound", "‖[e; ė]‖ after T < ε̄", "thm:petc_stab"),
    ("bound on ‖ξ‖ (barrier never reached)", "‖ξ‖/ω < a", "Remark rm2"),
    ("bound on ξ's rate", "‖ξ̇‖ ≤ l₁ [rad/s²]", "bound on chidot"),
    ("minimum inter-event time", "MIET > ν [ms]", "eq:petc_MIET"),
    ("largest admissible h", "h < h* [ms]", "eq:petc_MXIET"),
)
"""The Theory tab's rows: (readable name, the inequality, the paper's label), in table order."""

H_STAR_MEANING = (
    "h* is a *sufficient* bound from the proof of thm:petc_upper_bound_h: an h below it is covered by the theorem, "
    "an h above it is not thereby wrong. Being built from worst-case model constants it is very conservative "
    "(far below the h that works in practice, e.g. the paper's 0.2 ms)."
)


def theory_markdown(th: dict[str, Any]) -> str:
    """The Theory tab: each bound of the paper, by a readable name, beside what the run measured.

    The paper's label (``thm:petc_stab``, ``Remark rm2``, ...) is in the last
    column, in code font; docs/paper-map.md §5 states each.
    """
    m = th["measured"]
    values = (
        (g4(th["eps_bar"]), g4(m.get("max_error_after_T"))),
        (g4(th["a"]), g4(m["max_xi_over_omega"])),
        (g4(th["l_1"]), g4(m["max_dxi"])),
        (ms(th["nu_s"]), ms(m["iet_min_s"])),
        (ms(th["h_star_s"]), ms(th["h_s"])),
    )
    lines = ["| bound | theory | this run | paper |", "|---|---|---|---|"]
    for (name, ineq, label), (theory, run) in zip(THEORY_ROWS, values):
        lines.append(f"| **{name}**: {ineq} | {theory} | {run} | `{label}` |")
    lines += [
        "",
        H_STAR_MEANING,
        "",
        f"Model constants (Properties prope2–prope3): m_lo {g4(th['m_lo'])}, m_hi {g4(th['m_hi'])} kg m², "
        f"c̄ {g4(th['c_bar'])}, ḡ {g4(th['g_bar_seen'])} N m — sampled over {th['samples']} states of the "
        "constraint box: an estimate, not a guaranteed bound.",
        f"r = {g4(m['r'])} and a₀ = {g4(m['max_xi_over_omega'])} are the values this run implies (the proofs leave them open). "
        "The proofs' bounds are expected to be very conservative.",
    ]
    return "\n".join(lines)
