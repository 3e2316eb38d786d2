"""The dashboard's panels one by one: each is built, updated and torn down on its own, on a real viser server.

A panel's teardown removes every GUI element (and scene node) it added; the
controls panel builds its folders from the fields the schema lists for them.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import viser

import ui.panels.controls as controls_module
from server.schema.store import UserPresets
from ui._controls import field_meta
from ui.dashboard import Dashboard
from ui.panels import (
    ComparisonPanel,
    ControlsPanel,
    MetricsPanel,
    PanelContext,
    PlotsPanel,
    PresetsPanel,
    RunPanel,
    ScenePanel,
    TheoryPanel,
)


@pytest.fixture
def session(live_session):
    return live_session("iiwa14_hold")


@pytest.fixture
def ctx(server, session):
    return PanelContext(server, session, log=logging.getLogger("tests.ui.panels"))


def _gui_state(server: viser.ViserServer) -> tuple[frozenset, ...]:
    """What the page holds: top-level elements, inputs, containers, panels, scene nodes."""
    gui = server.gui
    return (
        frozenset(gui._container_handle_from_uuid["root"]._children),
        frozenset(gui._gui_input_handle_from_uuid),
        frozenset(gui._container_handle_from_uuid),
        frozenset(gui._panel_handle_from_uuid),
        frozenset(server.scene._handle_from_node_name),
    )


def _fake_theory():
    return {
        "run_id": 0,
        "eps_bar": 12.5,
        "a": 0.9,
        "l_1": 3.0e4,
        "nu_s": 1e-9,
        "h_star_s": 1e-3,
        "h_s": 2e-4,
        "m_lo": 1e-3,
        "m_hi": 3.9,
        "c_bar": 2.0,
        "g_bar_seen": 55.4,
        "samples": 10000,
        "measured": {"max_error_after_T": 0.02, "max_xi_over_omega": 0.7, "max_dxi": 1338.0, "iet_min_s": 2e-4, "r": 0.85},
    }


_SIDE = object()  # the panel goes in a tab of a side panel


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda ctx, side, tmp: RunPanel(ctx), id="run"),
        pytest.param(lambda ctx, side, tmp: ControlsPanel(ctx), id="controls"),
        pytest.param(lambda ctx, side, tmp: ComparisonPanel(ctx), id="comparison"),
        pytest.param(lambda ctx, side, tmp: PresetsPanel(ctx, store=UserPresets(tmp), rrd_bytes=lambda: b""), id="presets"),
        pytest.param(lambda ctx, side, tmp: PlotsPanel(ctx, side, window_s=0.5, max_points=50), id="plots"),
        pytest.param(lambda ctx, side, tmp: MetricsPanel(ctx, side), id="metrics"),
        pytest.param(lambda ctx, side, tmp: TheoryPanel(ctx, side, _fake_theory), id="theory"),
        pytest.param(lambda ctx, side, tmp: ScenePanel(ctx), id="scene"),
    ],
)
def test_a_panel_is_built_updated_and_torn_down_on_its_own(make, server, session, ctx, tmp_path, wait_for):
    side = server.gui.add_panel()
    before = _gui_state(server)
    panel = make(ctx, side, tmp_path)
    snap = session.snapshot()
    panel.setup(server.gui, snap)
    assert _gui_state(server) != before  # it added something
    # A few periods, then every hook as the dashboard calls them.
    session.step(20)
    session.start()
    wait_for(lambda: session.snapshot().n_monitor == 20, what="20 periods")
    snap = session.snapshot()
    with ctx.lock, ctx.quiet():
        panel.sync(snap)
    panel.frame(snap)
    panel.update(snap)
    panel.teardown()
    assert _gui_state(server) == before  # every element it added is gone, and nothing else
    panel.teardown()  # twice is harmless


def test_each_panel_shows_what_it_stands_for_on_its_own(server, session, ctx, tmp_path, wait_for):
    side = server.gui.add_panel()
    session.step(20)
    session.start()
    wait_for(lambda: session.snapshot().n_monitor == 20, what="20 periods")
    snap = session.snapshot()
    run, metrics, theory, controls = (
        RunPanel(ctx),
        MetricsPanel(ctx, side),
        TheoryPanel(ctx, side, _fake_theory),
        ControlsPanel(ctx),
    )
    for p in (run, metrics, theory, controls):
        p.setup(server.gui, snap)
    theory.update(snap)  # publishes the figures: the status line and the note under h show them
    run.update(snap)
    metrics.update(snap)
    controls.update(snap)
    assert "run 0" in run.status_md.content and "theory: < a = 0.9 omega" in run.status_md.content
    assert "events" in metrics.md.content and "Remark rm2" in theory.md.content
    assert controls.h_star_md.visible and "h* = 1 ms" in controls.h_star_md.content
    theory.teardown()  # without the Theory tab the note goes
    controls.update(snap)
    assert not controls.h_star_md.visible and ctx.theory is None


def test_a_refusal_without_the_run_panel_still_says_why(server, session, ctx):
    controls = ControlsPanel(ctx)
    controls.setup(server.gui, session.snapshot())
    alpha = controls.controls["trigger.alpha"]
    alpha.number.value = 1.0  # refused by the schema (alpha < 1)
    controls.flush_edits()
    assert alpha.number.value == session.snapshot().configured.trigger.alpha != 1.0
    assert ctx.error_text == ""  # no error line on this page
    run = RunPanel(ctx)
    run.setup(server.gui, session.snapshot())
    alpha.number.value = 1.0
    controls.flush_edits()
    assert "trigger.alpha" in ctx.error_text
    run.teardown()
    assert ctx.error_md is None and ctx.error_text == ""


def test_the_controls_follow_the_fields_the_schema_lists(server, session, ctx, monkeypatch):
    real = controls_module.gui_fields

    def fields(folder):
        if folder == "Trigger":  # beta0 dropped, alpha before h
            return [field_meta(p) for p in ("trigger.mode", "trigger.alpha", "trigger.h")]
        if folder == "Disturbance":  # another per-joint field
            return real(folder) + [field_meta("limits.u_hi")]
        return real(folder)

    monkeypatch.setattr(controls_module, "gui_fields", fields)
    panel = ControlsPanel(ctx)
    panel.setup(server.gui, session.snapshot())
    keys = list(panel.controls)
    assert "trigger.beta0" not in keys
    assert keys.index("trigger.alpha") < keys.index("trigger.h")
    n = session.snapshot().configured.n
    assert [f"limits.u_hi[{i}]" for i in range(n)] == [k for k in keys if k.startswith("limits.u_hi")]
    u_hi = panel.controls["limits.u_hi[2]"]
    assert u_hi.slider.label == "u_hi_3 [N m]"
    u_hi.slider.value = 50.0  # a generated control patches its field like the others
    assert session.snapshot().configured.limits.u_hi[2] == 50.0


def test_every_listed_field_has_a_control(server, session, ctx):
    panel = ControlsPanel(ctx)
    panel.setup(server.gui, session.snapshot())
    n = session.snapshot().configured.n
    special = {"plant.payload_kg"}  # the checkbox
    expected = []
    for folder in controls_module.FOLDERS:
        for m in controls_module.gui_fields(folder):
            if m.path in special:
                continue
            expected += [f"{m.path}[{i}]" for i in range(n)] if m.per_joint else [m.path]
    assert sorted(panel.controls) == sorted(expected)


def test_the_dashboard_tears_down_to_an_empty_page(server, session, tmp_path):
    before = _gui_state(server)
    d = Dashboard(server, session, store=UserPresets(tmp_path), theory=_fake_theory)
    assert [p.name for p in d.panels] == [
        "status",
        "controls",
        "comparison",
        "presets",
        "plot",
        "metrics",
        "theory",
        "runs",
        "scene",
    ]
    d.teardown()
    assert _gui_state(server) == before


def test_the_scene_panel_rebuilds_for_another_robot(server, session, ctx, wait_for):
    from server.schema import load_preset

    scene = ScenePanel(ctx)
    scene.setup(server.gui, session.snapshot())
    first = scene.arm
    session.start()
    session.load(load_preset("fr3_paper_h1"))
    wait_for(lambda: session.snapshot().run_id == 1, what="the reset")
    scene.frame(session.snapshot())
    assert scene.arm is not first and scene.arm.fingerprint != first.fingerprint
    assert any(n.startswith("/bodies/fr3_link") for n in server.scene._handle_from_node_name)
    snap = session.snapshot()  # the loop runs on: one snapshot for both
    scene.update(snap)
    np.testing.assert_array_equal(scene.arm._last_q, snap.q)
    scene.teardown()
    assert scene.arm is None and not any(n.startswith("/petc") for n in server.scene._handle_from_node_name)


def test_a_special_widget_is_left_out_with_its_field(server, session, ctx, monkeypatch):
    real = controls_module.gui_fields
    monkeypatch.setattr(
        controls_module, "gui_fields", lambda folder: [m for m in real(folder) if m.path not in ("controller.K", "trigger.h")]
    )
    panel = ControlsPanel(ctx)
    panel.setup(server.gui, session.snapshot())
    assert panel.k_scale is None and panel.h_star_md is None and "controller.K[0]" not in panel.controls
    session.patch({"controller": {"K": [900.0] * 7, "rho": 20.0}})
    with ctx.lock, ctx.quiet():
        panel.sync(session.snapshot())
    ctx.theory = _fake_theory()
    panel.update(session.snapshot())
    assert panel.controls["controller.rho"].slider.value == 20.0


def test_the_comparison_panel_with_a_controller_shown_tears_down_to_nothing(server, session, ctx):
    before = _gui_state(server)
    session.patch({"baseline": {"kind": "chen2023"}})
    panel = ComparisonPanel(ctx)
    panel.setup(server.gui, session.snapshot())
    assert panel.folder.visible and len(panel.boxes) > 5
    session.patch({"baseline": {"kind": "wang2022"}})  # rebuilt for the other controller
    with ctx.lock, ctx.quiet():
        panel.sync(session.snapshot())
    assert panel.kind == "wang2022"
    panel.teardown()
    assert _gui_state(server) == before


def test_the_verdict_of_a_run_that_ends_before_T_says_so_without_a_first_time():
    """The Run panel's line and the label over the arm for a 2 s run of a case with T = 4 s: amber, the run ended
    before T, no "first at" (the finding is the run's end, not an event); another finding keeps its time."""
    from server.engine.health import Finding, Health
    from ui.panels.run import verdict_markdown
    from ui.panels.scene import scene_label

    short = Finding("before_T", "amber", 0, 2.0, "the run ended before T (at t = 2 s, T = 4 s): nothing after T was checked")
    md = verdict_markdown(Health("amber", (short,), t_s=2.0))
    assert "**amber**: the run ended before T (at t = 2 s, T = 4 s): nothing after T was checked" in md
    assert "first at" not in md and "healthy" not in md
    dq = Finding("dq", "amber", 12, 0.05, "12 velocity-limit violations [samples] before T = 4 s", "transient")
    md = verdict_markdown(Health("amber", (dq, short), t_s=2.0))
    assert "first at t = 0.05 s" in md and md.endswith(
        "also: the run ended before T (at t = 2 s, T = 4 s): nothing after T was checked"
    )

    class Snap:  # what the label reads of a snapshot
        events, n_samples = 0, 0

    label = scene_label(Snap(), Health("amber", (short,), t_s=2.0))  # type: ignore[arg-type]
    assert label.startswith("AMBER: the run ended before T · ")
