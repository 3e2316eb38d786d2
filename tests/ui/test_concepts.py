"""The Concepts tab: the law written out, the live trigger test from the record, the charts, the scene legend; Theory names."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from controller.trigger import held_input
from server.live.api.routes.status import state_of
from server.schema.store import UserPresets
from ui.dashboard import Dashboard
from ui.panels.base import PanelContext
from ui.panels.concepts import SCENE_LEGEND, ConceptsPanel, live_markdown, tbg_curves, trigger_now
from ui.panels.theory import H_STAR_MEANING, THEORY_ROWS, theory_markdown


@pytest.fixture
def session(live_session):
    return live_session("iiwa14_paper")


def _run(session, wait_for, periods=40):
    session.step(periods)
    session.start()
    wait_for(lambda: session.snapshot().n_monitor == periods, what=f"{periods} periods")
    return session.snapshot()


def test_the_trigger_test_now_is_the_records_last_instant(session, wait_for):
    snap = _run(session, wait_for)
    now = trigger_now(snap)
    a = snap.view()
    j = snap.n_monitor - 1
    assert now.row == j and now.t == pytest.approx(a["t"][a["mon_idx"][j]])
    # The held input, independently: the last transmitted u_c before row j (controller.trigger.held_input).
    u = held_input(a["u_c"], a["event"], np.zeros(snap.record.arrays["u_c"].shape[1]))[j]
    tr = snap.preset.trigger
    assert now.gap == pytest.approx(np.linalg.norm(a["u_c"][j] - u))
    T = snap.preset.controller.T
    assert now.threshold == pytest.approx(tr.alpha * np.linalg.norm(u) + tr.beta0 * (T - now.t))
    assert now.event == bool(a["event"][j]) == (now.gap >= now.threshold)
    assert now.xi_norm == pytest.approx(snap.xi_norm) and now.omega == snap.preset.controller.omega
    state = state_of(session)  # what GET /api/state says for the same (paused) instant
    assert state["xi_norm"] == pytest.approx(now.xi_norm, rel=1e-12)
    assert state["params"]["trigger"]["alpha"] == now.alpha and state["params"]["controller"]["omega"] == now.omega
    md = live_markdown(now)
    assert f"{now.gap:.6g} N m" in md and f"{now.threshold:.6g} N m" in md and f"{now.xi_norm:.6g}" in md


def test_no_trigger_test_before_the_first_instant_nor_for_a_comparison_controller(session):
    assert trigger_now(session.snapshot()) is None
    assert "waiting" in live_markdown(None)
    assert "wang2022" in live_markdown(None, baseline="wang2022") and "do not apply" in live_markdown(None, baseline="wang2022")


def test_the_tbg_and_beta_curves():
    t, p1, p2, b = tbg_curves(4.0, 0.5)
    assert t[0] == 0.0 and t[-1] == pytest.approx(4.8)
    assert p1[0] == 1.0 and p2[0] == 0.0 and b[0] == pytest.approx(2.0)
    past = t > 4.0
    assert np.all(p1[past] == 0) and np.all(p2[past] == 0) and np.all(b[past] == 0)
    assert np.all(np.diff(p1[~past]) <= 1e-12)  # p1 falls from 1 to 0


def test_the_panel_shows_the_law_the_live_values_and_the_legend(server, session, wait_for):
    ctx = PanelContext(server, session, log=logging.getLogger("tests.ui.concepts"))
    side = server.gui.add_panel()
    panel = ConceptsPanel(ctx, side)
    panel.setup(server.gui, session.snapshot())
    law = panel.law_md.content
    for s in ("ξ = ε̇ + K ε", "ω − ‖ξ‖", "‖u_c − u‖ ≥ α ‖u‖ + β(t)", "α = 0.0029", "h = 0.2 ms", "T = 4 s"):
        assert s in law, s
    assert "ghost" in panel.legend_md.content and "ring" in panel.legend_md.content and "trail" in panel.legend_md.content
    assert panel.legend_md.content == SCENE_LEGEND
    t = np.asarray(panel.tbg_plot.data[0])
    assert t[-1] == pytest.approx(1.2 * 4.0) and np.asarray(panel.tbg_plot.data[1])[0] == 1.0
    snap = _run(session, wait_for)
    panel.update(snap)
    assert panel.now is not None and f"{panel.now.gap:.6g} N m" in panel.live_md.content
    session.patch({"trigger": {"beta0": 0.5}})
    session.step(1)
    wait_for(lambda: session.snapshot().preset.trigger.beta0 == 0.5, what="beta0 in force")
    with ctx.lock, ctx.quiet():
        panel.sync(session.snapshot())
    assert np.asarray(panel.beta_plot.data[1])[0] == pytest.approx(0.5 * 4.0)  # the chart follows beta0
    assert "β₀ = 0.5 N m/s" in panel.law_md.content
    panel.teardown()


def test_the_dashboard_has_a_concepts_tab(server, session, tmp_path):
    d = Dashboard(server, session, store=UserPresets(tmp_path))
    try:
        assert isinstance(d.concepts, ConceptsPanel) and d.concepts.now is None  # built; nothing ran yet
    finally:
        d.stop()


def test_theory_rows_have_readable_names_and_the_papers_label_beside():
    th = {
        "eps_bar": 12.5,
        "a": 0.9,
        "l_1": 3.0e4,
        "nu_s": 1e-9,
        "h_star_s": 1e-10,
        "h_s": 2e-4,
        "m_lo": 1e-3,
        "m_hi": 3.9,
        "c_bar": 2.0,
        "g_bar_seen": 55.4,
        "samples": 10000,
        "measured": {"max_error_after_T": 0.02, "max_xi_over_omega": 0.7, "max_dxi": 1338.0, "iet_min_s": 2e-4, "r": 0.85},
    }
    md = theory_markdown(th)
    names = [name for name, _, _ in THEORY_ROWS]
    for name in ("prescribed error bound", "minimum inter-event time", "largest admissible h"):
        assert name in names
    for name, _, label in THEORY_ROWS:
        assert f"**{name}**" in md and f"`{label}`" in md
        row = next(ln for ln in md.splitlines() if f"**{name}**" in ln)
        assert row.index(name) < row.index(label)  # the name first, the label after
    assert "sufficient" in H_STAR_MEANING and "very conservative" in H_STAR_MEANING and H_STAR_MEANING in md


def test_the_test_at_the_last_event_fired(session, wait_for):
    from ui.panels.concepts import last_event_row

    snap = _run(session, wait_for, periods=200)
    row = last_event_row(snap)
    assert row is not None and snap.view()["event"][row] and not snap.view()["event"][row + 1 :].any()
    ev = trigger_now(snap, row)
    assert ev.event and ev.gap >= ev.threshold and ev.t == pytest.approx(snap.last_event_t)
    md = live_markdown(trigger_now(snap), last_event=ev)
    assert f"At the last event (t = {ev.t:.6g} s) the test fired" in md
    with pytest.raises(IndexError):
        trigger_now(snap, snap.n_monitor)


def test_the_charts_mark_now(server, session, wait_for):
    ctx = PanelContext(server, session, log=logging.getLogger("tests.ui.concepts"))
    panel = ConceptsPanel(ctx, server.gui.add_panel())
    panel.setup(server.gui, session.snapshot())
    first = np.asarray(panel.tbg_plot.data[3])  # nothing ran: the mark at t = 0 (an all-NaN series blanks the chart)
    assert np.flatnonzero(~np.isnan(first)).tolist() == [0] and first[0] == 1.0
    snap = _run(session, wait_for, periods=2000)  # 0.4 s
    panel.update(snap)
    t, now_p1 = np.asarray(panel.tbg_plot.data[0]), np.asarray(panel.tbg_plot.data[3])
    (i,) = np.flatnonzero(~np.isnan(now_p1))
    assert abs(t[i] - panel.now.t) <= (t[1] - t[0]) / 2 + 1e-12
    assert now_p1[i] == np.asarray(panel.tbg_plot.data[1])[i]
    b_now = np.asarray(panel.beta_plot.data[2])
    assert np.flatnonzero(~np.isnan(b_now)).tolist() == [i] and b_now[i] == np.asarray(panel.beta_plot.data[1])[i]
    panel._mark_now(100.0)  # past the charts' end: at their last point, not gone
    assert np.flatnonzero(~np.isnan(np.asarray(panel.beta_plot.data[2]))).tolist() == [len(t) - 1]
    panel.teardown()


def test_the_law_says_when_a_comparison_controller_replaces_it():
    from server.schema import load_preset
    from ui.panels.concepts import law_markdown

    assert "comparison controller wang2022" in law_markdown(load_preset("iiwa14_wang2022"))
    paper = law_markdown(load_preset("iiwa14_paper"))
    assert "comparison controller" not in paper and "ω = 25 rad/s" in paper and "ρ = 12.5 N m" in paper


def test_the_law_follows_a_change_made_while_paused_once_a_step_runs_it(dash, session, wait_for):
    """Paused, alpha typed, one step: the step runs the new alpha and bumps no settings version; the tab follows."""
    _run(session, wait_for)
    dash.update_once(force=True)
    concepts = dash.concepts
    assert "α = 0.0029" in concepts.law_md.content
    session.patch({"trigger": {"alpha": 0.05, "beta0": 0.5}})
    dash.update_once(force=True)
    assert session.snapshot().preset.trigger.alpha == 0.0029  # typed, not yet in force: the tab says what runs
    assert "α = 0.0029" in concepts.law_md.content
    session.step(1)
    wait_for(lambda: session.snapshot().preset.trigger.alpha == 0.05, what="alpha in force")
    dash.update_once(force=True)
    assert "α = 0.05" in concepts.law_md.content and "β₀ = 0.5 N m/s" in concepts.law_md.content
    assert np.asarray(concepts.beta_plot.data[1])[0] == pytest.approx(0.5 * 4.0)  # the chart too
    assert concepts.now.alpha == 0.05 and "0.05 ×" in concepts.live_md.content
