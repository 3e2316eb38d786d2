"""The viser dashboard (ui/): controls from the schema, GUI <-> session sync, refusals, presets, plots, scene.

Every test builds a real ``viser.ViserServer`` on a free loopback port and a
``Dashboard`` over a real :class:`server.live.session.LiveSession` (cheap for
``iiwa14_hold``); most leave the session's loop stopped, so its state only
changes through what the test does. GUI values are set from the test, which
runs the widgets' ``on_update`` callbacks synchronously (as viser does for
values set from code; a browser's edits run them in viser's thread pool).
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import pytest
import viser

import ui.panels.controls
import ui.panels.scene
from controller.params import TRIGGER_MODES, LawParams, TriggerParams, field_range
from controller.trigger import beta
from server.engine.simulation import Simulation
from server.live.session import LiveSession
from server.schema import MODEL_DOF, load_preset, preset_from_yaml
from server.schema.store import UserPresets
from ui._controls import field_meta, slider_span
from ui._plots import LivePlots
from ui._scene import TRAIL_CHUNK, margin_colors, model_fingerprint
from ui.dashboard import Dashboard


@pytest.fixture
def session(live_session):
    return live_session("iiwa14_hold")


class PatchSpy:
    """Wraps ``session.patch`` and records the bodies the dashboard sends."""

    def __init__(self, session: LiveSession) -> None:
        self.original = session.patch
        self.bodies: list[dict] = []
        session.patch = self  # type: ignore[method-assign]

    def __call__(self, body):
        self.bodies.append(body)
        return self.original(body)


def _wait(pred, timeout: float = 10.0) -> None:
    t_end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError("timed out")
        time.sleep(0.01)


# --------------------------------------------------------------------------
# Controls generated from the schema


def test_controls_carry_the_schema_ranges_units_and_hints(dash, session):
    conf = session.snapshot().configured
    alpha = dash.controls["trigger.alpha"]
    rng = field_range(TriggerParams, "alpha")
    assert (alpha.number.min, alpha.number.max) == (rng.lo, rng.hi)
    # The slider spans part of the range, inside it (both bounds are open).
    assert rng.lo < alpha.slider.min <= conf.trigger.alpha <= alpha.slider.max < rng.hi
    assert rng.describe() in alpha.slider.hint

    K = field_range(LawParams, "K")
    for i in range(conf.n):
        c = dash.controls[f"controller.K[{i}]"]
        assert (c.number.min, c.number.max) == (K.lo, K.hi)
        assert f"[{K.unit}]" in c.slider.label and f"K_{i + 1}" in c.slider.label
        assert K.lo < c.slider.min <= conf.controller.K[i] <= c.slider.max <= K.hi

    rho = dash.controls["controller.rho"]
    assert rho.slider.label == "rho [N m]"
    assert field_range(LawParams, "rho").doc[1:] in rho.slider.hint  # the schema's description, capitalised

    # Reset-only fields are marked, live ones are not.
    T = dash.controls["controller.T"]
    assert "⟲" in T.slider.label and "Reset" in T.slider.hint
    assert "⟲" not in alpha.slider.label and "next monitoring instant" in alpha.slider.hint
    assert "⟲" in dash.controls["simulation.noise.dq_std"].slider.label

    assert dash.controls["trigger.mode"].dropdown.options == TRIGGER_MODES
    assert set(dash.controls["plant.model"].dropdown.options) == set(MODEL_DOF)


def test_h_slider_steps_in_whole_multiples_of_dt(dash, session):
    conf = session.snapshot().configured
    h = dash.controls["trigger.h"]
    assert h.slider.step == conf.simulation.dt
    k = np.array([h.slider.min, h.slider.max]) / conf.simulation.dt
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    # Another grid (the FR3 runs at dt = 1 ms): the step follows the configured dt.
    session.load(load_preset("fr3_paper_h1"))
    dash.update_once()
    assert h.slider.step == 0.001
    assert h.slider.min == 0.001


def test_slider_span_rule():
    assert slider_span(field_meta("trigger.alpha").range, 0.0029) == (5e-5, 0.05, 5e-5)
    assert slider_span(field_meta("controller.K").range, 1600.0) == (20.0, 20000.0, 20.0)
    assert slider_span(field_meta("disturbance.d").range, 0.1) == (-20.0, 20.0, 0.02)
    lo, hi, st = slider_span(field_meta("controller.gamma2").range, 0.4)
    assert hi == field_meta("controller.gamma2").range.hi and lo == st  # closed upper bound reached, open lower kept out


# --------------------------------------------------------------------------
# GUI -> session


def test_moving_a_slider_patches_that_one_field(dash, session):
    spy = PatchSpy(session)
    alpha = dash.controls["trigger.alpha"]
    alpha.slider.value = 0.01
    assert spy.bodies == [{"trigger": {"alpha": 0.01}}]
    assert session.snapshot().configured.trigger.alpha == 0.01
    assert alpha.number.value == 0.01

    K0 = list(session.snapshot().configured.controller.K)
    dash.controls["controller.K[2]"].slider.value = 3000.0
    expected = K0.copy()
    expected[2] = 3000.0
    assert spy.bodies[-1] == {"controller": {"K": expected}}
    assert len(spy.bodies) == 2


def test_typed_numbers_wait_for_the_typing_to_stop(dash, session):
    spy = PatchSpy(session)
    alpha = dash.controls["trigger.alpha"]
    # A browser sends every keystroke: "0" (refused), then "0.5".
    alpha.number.value = 0.0
    alpha.number.value = 0.5
    dash.update_once()  # too early: nothing is sent
    assert spy.bodies == []
    dash.flush_edits()
    assert spy.bodies == [{"trigger": {"alpha": 0.5}}]
    assert dash.error_text == ""
    # The slider was re-spanned to show a value beyond its old span.
    assert alpha.slider.min <= 0.5 <= alpha.slider.max == pytest.approx(alpha.slider.max)
    assert alpha.slider.value == 0.5


def test_a_typed_value_already_set_over_rest_still_reaches_the_slider(dash, session):
    alpha = dash.controls["trigger.alpha"]
    alpha.number.value = 0.5  # typing ...
    session.patch({"trigger": {"alpha": 0.5}})  # ... while the REST API sets the same value
    dash.update_once()  # the sync skips the control being typed in
    dash.flush_edits()  # nothing to patch: the value is configured already
    assert alpha.slider.min <= alpha.slider.value == 0.5 <= alpha.slider.max
    assert alpha.number.value == 0.5


def test_a_commit_during_the_refresh_is_not_reverted(dash, session):
    """A browser's drag committed while the refresh frame reads the session keeps its value."""
    alpha = dash.controls["trigger.alpha"]
    session.patch({"controller": {"rho": 20.0}})  # a version change: the next frame syncs
    real_snapshot = session.snapshot
    # The drag as viser runs it: the value set, then on_update, in a pool thread.
    drag = threading.Thread(target=setattr, args=(alpha.slider, "value", 0.01))

    def snapshot_then_drag():
        snap = real_snapshot()
        if not drag.is_alive() and drag.ident is None:  # the frame's own call, not the drag's
            drag.start()
            drag.join(0.2)  # commits now unless the frame holds the commit lock
        return snap

    session.snapshot = snapshot_then_drag  # type: ignore[method-assign]
    try:
        dash.update_once()
        drag.join(5.0)
    finally:
        session.snapshot = real_snapshot  # type: ignore[method-assign]
    assert session.snapshot().configured.trigger.alpha == 0.01
    assert alpha.slider.value == 0.01 and alpha.number.value == 0.01
    dash.update_once()
    assert alpha.slider.value == 0.01


def test_k_scale_multiplies_every_gain(dash, session):
    K0 = np.array(session.snapshot().configured.controller.K)
    dash.panels.controls.k_scale.value = 2.0
    np.testing.assert_allclose(session.snapshot().configured.controller.K, 2.0 * K0)
    dash.update_once()
    assert dash.controls["controller.K[1]"].slider.value == pytest.approx(2.0 * K0[1])


def test_a_refused_value_reverts_the_control_and_says_why(dash, session):
    before = session.snapshot().configured
    alpha = dash.controls["trigger.alpha"]
    alpha.number.value = 1.0  # the box allows [0, 1]; the schema refuses 1 (alpha < 1)
    dash.flush_edits()
    assert session.snapshot().configured == before
    assert "trigger.alpha" in dash.error_text and "must be < 1" in dash.error_text
    assert alpha.number.value == before.trigger.alpha
    assert alpha.slider.value == before.trigger.alpha
    # The next accepted change clears the error.
    alpha.slider.value = 0.004
    assert dash.error_text == ""


def test_omega_below_the_current_xi_is_refused_while_the_loop_runs_on(dash, session):
    session.start()
    _wait(lambda: session.snapshot().n_monitor > 50)
    omega = dash.controls["controller.omega"]
    xi = session.snapshot().xi_norm
    assert omega.slider.min < xi  # the slider can reach below ||xi||
    omega.slider.value = omega.slider.min
    assert "||xi||" in dash.error_text
    assert omega.slider.value == 25.0
    assert session.snapshot().configured.controller.omega == 25.0
    t = session.snapshot().t
    _wait(lambda: session.snapshot().t > t + 0.05)  # the loop runs on


def test_reset_only_changes_show_a_pending_note(dash, session):
    dash.controls["controller.T"].slider.value = 5.0
    dash.update_once()
    assert session.snapshot().pending_reset == ("controller.T",)
    assert dash.panels.run.pending_md.visible
    assert "controller.T" in dash.panels.run.pending_md.content and "Reset" in dash.panels.run.pending_md.content
    assert "⟲" in dash.controls["plant.model"].dropdown.label


def test_payload_checkbox_toggles_the_papers_payload(server, tmp_path):
    s = LiveSession(load_preset("fr3_paper_h1"))
    d = Dashboard(server, s, store=UserPresets(tmp_path))
    spy = PatchSpy(s)
    assert not d.panels.controls.payload.disabled and not d.panels.controls.payload.value
    d.panels.controls.payload.value = True
    paper_kg = load_preset("fr3_paper_h1_payload").plant.payload_kg
    assert spy.bodies == [{"plant": {"payload_kg": paper_kg}}]
    assert s.snapshot().pending_reset == ("plant.payload_kg",)


# --------------------------------------------------------------------------
# session (REST) -> GUI


def test_a_rest_patch_updates_the_gui_without_patching_back(dash, session):
    rest_patch = session.patch
    spy = PatchSpy(session)
    rest_patch({"trigger": {"alpha": 0.02, "mode": "cetc"}, "controller": {"rho": 20.0}})
    dash.update_once()
    assert dash.controls["trigger.alpha"].slider.value == 0.02
    assert dash.controls["trigger.alpha"].number.value == 0.02
    assert dash.controls["trigger.mode"].dropdown.value == "cetc"
    assert dash.controls["controller.rho"].slider.value == 20.0
    # A REST value beyond the slider's span re-spans it.
    rest_patch({"controller": {"K": [50000.0] + [100.0] * 6}})
    dash.update_once()
    k0 = dash.controls["controller.K[0]"]
    assert k0.slider.min <= 50000.0 <= k0.slider.max and k0.number.value == 50000.0
    dash.update_once()
    assert spy.bodies == []  # no feedback loop


def test_speed_and_pause_follow_the_session(dash, session):
    session.set_speed(math.inf)
    session.pause()
    dash.update_once()
    assert dash.panels.run.speed.value == "max"
    assert dash.panels.run.pause_btn.label == "Resume"
    dash.panels.run.speed.value = "0.5x"
    assert session.snapshot().speed == 0.5


# --------------------------------------------------------------------------
# Presets


def test_a_bad_yaml_import_changes_nothing_and_says_why(dash, session):
    before = session.snapshot().configured
    assert not dash.import_preset("broken.yaml", b"controller: [1, 2\n")
    assert "broken.yaml" in dash.error_text and "malformed YAML" in dash.error_text
    assert not dash.import_preset(
        "bad.yaml", load_preset("iiwa14_hold").to_yaml().replace("alpha: 0.0029", "alpha: 2.0").encode()
    )
    assert "trigger.alpha" in dash.error_text
    assert not dash.import_preset("latin1.yaml", "name: caf\xe9\n".encode("latin-1"))
    assert session.snapshot().configured == before
    # A good file loads (and resets to it).
    good = load_preset("fr3_paper_h2").to_yaml().encode()
    assert dash.import_preset("fr3.yaml", good)
    assert session.snapshot().configured.name == "fr3_paper_h2"
    assert dash.error_text == ""


def test_load_preset_takes_only_the_listed_presets(dash, session, tmp_path):
    """viser does not check a client's dropdown value against the options: no path may load a file."""
    before = session.snapshot().configured
    outside = tmp_path / "elsewhere" / "fr3.yaml"
    outside.parent.mkdir()
    outside.write_text(load_preset("fr3_paper_h1").to_yaml())
    for option in (str(outside), "presets/fr3_paper_h1.yaml", "no_such_preset"):
        assert not dash.load_preset(option)
        assert "not in the list" in dash.error_text
        assert option not in dash.error_text  # not echoed to every browser
    assert not dash.load_preset("user: ../elsewhere/fr3")  # the store checks user names
    assert session.snapshot().configured == before
    assert dash.load_preset("fr3_paper_h1")
    assert session.snapshot().configured.name == "fr3_paper_h1"


def test_the_preset_dropdown_keeps_the_users_choice_until_a_load(dash, session):
    dd = dash.panels.presets.dropdown
    assert dd.value == "iiwa14_hold"
    dd.value = "fr3_paper_h1"  # chosen, not loaded yet
    session.pause()
    session.patch({"trigger": {"alpha": 0.01}})
    dash.update_once()
    assert dd.value == "fr3_paper_h1"
    assert dash.save_preset("my_case")
    session.patch({"trigger": {"alpha": 0.02}})
    dash.update_once(force=True)
    assert dd.value == "user: my_case"
    session.load(load_preset("fr3_paper_h2"))  # a load (here over REST) selects what was loaded
    dash.update_once()
    assert dd.value == "fr3_paper_h2"


def test_export_and_save_as(dash, session, tmp_path):
    text = dash.export_preset()
    assert preset_from_yaml(text) == session.snapshot().configured
    assert not dash.save_preset("../escape")
    assert "name" in dash.error_text
    assert dash.save_preset("my_case")
    assert (tmp_path / "my_case.yaml").is_file()
    assert "user: my_case" in dash.panels.presets.dropdown.options
    assert dash.load_preset("user: my_case")
    assert session.snapshot().configured.name == "my_case"


# --------------------------------------------------------------------------
# Plots and scene


def test_plotted_trigger_test_matches_the_recorded_events():
    sim = Simulation(load_preset("iiwa14_hold", ["simulation.duration=1.0"]))
    sim.advance(sim.n_samples)
    snap = _Snap(sim)
    gui_server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        plots = LivePlots(gui_server.gui, window_s=0.5, max_points=100)
        plots.update(snap)
        c = plots._cache
        ev = sim.record.arrays["event"][: snap.n_monitor]
        # eq:petc_mechanism: an event iff ||u_c - u|| >= alpha ||u|| + beta(t) (t_0 = 0 is always one).
        np.testing.assert_array_equal(ev[1:], c.lhs[1 : snap.n_monitor] >= c.rhs[1 : snap.n_monitor])
        x, e, de = plots.errors.data
        a = sim.record.arrays
        t_last = a["t"][snap.n_samples - 1]
        assert len(x) <= 100 and t_last - 0.5 - 1e-9 <= x[0] < t_last - 0.49
        i0 = int(np.searchsorted(a["t"], x[0]))
        full = np.linalg.norm(a["q"][i0 : snap.n_samples] - a["q_ref"][i0 : snap.n_samples], axis=1)
        assert e.max() == pytest.approx(np.degrees(full.max()))  # the bins keep the peak (drawn in degrees)
    finally:
        gui_server.stop()


def test_plotted_threshold_follows_retunes_of_alpha_and_beta0(server):
    preset = load_preset("iiwa14_hold")
    sim = Simulation(preset, duration=0.2)
    plots = LivePlots(server.gui, window_s=0.5, max_points=100)
    sim.advance(600)
    plots.update(_Snap(sim))  # the rows before the retune, then the others (incremental)
    j = sim.retune(load_preset("iiwa14_hold", ["trigger.alpha=0.3", "trigger.beta0=0.5"]))
    sim.advance(600)
    snap = _Snap(sim)
    plots.update(snap)
    c, a, nm = plots._cache, sim.record.view(), snap.n_monitor
    ev = a["event"]
    assert 0 < ev[j:].sum() < nm - j and 0 < ev[1:j].sum() < j - 1  # both parts have both decisions
    np.testing.assert_array_equal(ev[1:], c.lhs[1:nm] >= c.rhs[1:nm])
    k = a["mon_idx"][j:]
    expected = 0.3 * np.linalg.norm(a["u"][k - 1], axis=1) + beta(a["t"][k], 0.5, preset.controller.T)
    np.testing.assert_allclose(c.rhs[j:nm], expected, rtol=1e-12)


def test_the_log_scale_is_applied_by_the_refresh_thread(dash):
    dash.panels.plots.log_cb.value = True  # a browser's click: on_update runs in viser's pool
    assert not dash.panels.plots.live.log_scale  # LivePlots is the refresh thread's only
    dash.update_once(force=True)
    assert dash.panels.plots.live.log_scale


class _Snap:
    """The parts of a Snapshot that LivePlots reads, from an offline Simulation."""

    def __init__(self, sim: Simulation) -> None:
        self.record = sim.record
        self.n_samples = sim.record.n_samples
        self.n_monitor = sim.record.n_monitor


def test_margin_colours():
    lo, hi = -np.ones(3), np.ones(3)
    rgb = margin_colors(np.array([0.0, 0.75, 0.99]), lo, hi)
    assert rgb[0, 1] > rgb[0, 0]  # centre: green
    assert rgb[1, 0] > 200 and 100 < rgb[1, 1] < 180  # 12.5 % of the range left: orange
    assert tuple(rgb[2]) == (230, 40, 40)  # 0.5 %: red


def test_rings_recolour_after_a_limits_retune_while_paused(dash, session):
    scene, snap = dash.panels.scene.arm, session.snapshot()
    q, q_ref = snap.q, snap.q_ref
    lo, hi = np.asarray(snap.preset.limits.q_lo), np.asarray(snap.preset.limits.q_hi)
    scene.update(q, q_ref, lo, hi)
    assert not scene.update(q, q_ref, lo, hi)  # nothing changed: nothing sent
    near = q - 1e-3, q + 1.0  # the arm now at its lower limits
    assert scene.update(q, q_ref, *near)
    np.testing.assert_array_equal(scene._rings.batched_colors, margin_colors(q, *near))
    assert not np.array_equal(margin_colors(q, *near), margin_colors(q, lo, hi))


def test_trails_send_only_their_newest_chunk_and_join_up(dash, session):
    arm, snap = dash.panels.scene.arm, session.snapshot()
    lo, hi = np.asarray(snap.preset.limits.q_lo), np.asarray(snap.preset.limits.q_hi)
    handles = arm._trail_h["trail_actual"]
    arm.clear_trails()
    path = []
    for i in range(2 * TRAIL_CHUNK + 5):
        before = [h.points.copy() for h in handles]
        arm.update(snap.q + 0.002 * i, snap.q_ref, lo, hi)
        path.append(arm._ee_pos(arm._data).astype(np.float32).copy())
        changed = [k for k, h in enumerate(handles) if not np.array_equal(h.points, before[k])]
        assert len(changed) <= 1 and all(h.points.shape == (TRAIL_CHUNK, 2, 3) for h in handles)  # one chunk a frame
    # The chunks, oldest first, hold the path: each starts where the one before ends.
    drawn = np.concatenate([handles[k].points for k in range(3)])
    drawn = drawn[np.any(drawn[:, 0] != drawn[:, 1], axis=1)]  # without the padding (zero-length segments)
    np.testing.assert_array_equal(drawn[:, 0], np.array(path[:-1]))
    np.testing.assert_array_equal(drawn[:, 1], np.array(path[1:]))
    arm.clear_trails()  # a new run: every chunk emptied with the next frame
    arm.update(snap.q, snap.q_ref, lo, hi)
    assert all(not np.any(h.points[:, 0] != h.points[:, 1]) for h in handles)


def test_metrics_note_what_they_were_evaluated_with(dash, session, monkeypatch):
    session.start()
    _wait(lambda: session.snapshot().n_samples > 10)
    session.pause()
    real = session.metrics
    said: dict = {}
    monkeypatch.setattr(session, "metrics", lambda: {**{k: v for k, v in real().items() if k != "evaluated_with"}, **said})
    dash.panels.metrics.update(session.snapshot())
    assert "evaluated with" not in dash.panels.metrics.md.content  # the session need not say
    assert "barrier breaches" in dash.panels.metrics.md.content
    said["evaluated_with"] = "the parameters in force now (set 2 of 2)"
    dash.panels.metrics.update(session.snapshot())
    assert dash.panels.metrics.md.content.endswith(
        "*Violations and barrier breaches evaluated with: the parameters in force now (set 2 of 2)*"
    )
    said["evaluated_with"] = {"trigger.alpha": 0.01, "limits": "in force now"}
    dash.panels.metrics.update(session.snapshot())
    assert "evaluated with: trigger.alpha = 0.01, limits = in force now*" in dash.panels.metrics.md.content


def test_a_failing_scene_rebuild_does_not_stop_the_controls(dash, session, monkeypatch, caplog):
    def broken(*args, **kwargs):
        raise RuntimeError("cannot draw this model")

    monkeypatch.setattr(ui.panels.scene, "ArmScene", broken)
    monkeypatch.setattr(ui.panels.controls, "NUMBER_DEBOUNCE_S", 0.0)  # typed numbers due at once
    run0 = session.snapshot().run_id
    session.start()
    session.load(load_preset("fr3_paper_h1"))  # another robot: a new scene
    _wait(lambda: session.snapshot().run_id != run0)
    session.pause()
    with caplog.at_level(logging.ERROR, logger="ui.dashboard"):
        dash.update_once(force=True)
    assert "scene rebuild failed" in caplog.text and "cannot draw this model" in caplog.text
    # Controls still follow REST, and typed numbers are still committed.
    session.patch({"trigger": {"alpha": 0.02}})
    dash.update_once(force=True)
    assert dash.controls["trigger.alpha"].slider.value == 0.02
    dash.controls["controller.rho"].number.value = 20.0
    dash.update_once(force=True)
    assert session.snapshot().configured.controller.rho == 20.0
    # The next run draws the scene again.
    monkeypatch.undo()
    run1 = session.snapshot().run_id
    session.reset()
    _wait(lambda: session.snapshot().run_id != run1)
    dash.update_once(force=True)
    assert dash.panels.scene.arm is not None and dash.panels.scene.arm.fingerprint == model_fingerprint(session.plant_model)


def test_live_run_end_to_end_and_another_robot(server, tmp_path):
    """The real LiveSession, running, with the refresh thread; a robot change rebuilds the scene."""
    s = LiveSession(load_preset("iiwa14_hold"))
    d = Dashboard(server, s, store=UserPresets(tmp_path), idle_without_clients=False)
    s.start()
    d.start()
    try:
        _wait(lambda: s.snapshot().t > 0.3 and d.frame_stats()["frames"] > 5)
        assert d.panels.plots.live.errors.data[0].size > 2
        _wait(lambda: "events" in d.panels.metrics.md.content)  # metrics refresh at 2 Hz
        s.load(load_preset("fr3_paper_h1"))
        _wait(
            lambda: (
                d.panels.scene.arm.fingerprint == model_fingerprint(s.plant_model)
                and s.snapshot().configured.plant.model == "fr3"
            )
        )
        _wait(lambda: any(n.startswith("/bodies/fr3_link") for n in server.scene._handle_from_node_name))
        assert not any(n.startswith("/bodies/link") for n in server.scene._handle_from_node_name)
        stats = d.frame_stats()
        assert stats["cpu_mean_ms"] < 30.0
    finally:
        d.stop()
        s.stop()


def _fake_theory(h_star, a=0.9):
    def theory():
        return {
            "run_id": 0,
            "eps_bar": 12.5,
            "a": a,
            "l_1": 3.0e4,
            "nu_s": 1e-9,
            "h_star_s": h_star,
            "h_s": 2e-4,
            "m_lo": 1e-3,
            "m_hi": 3.9,
            "c_bar": 2.0,
            "g_bar_seen": 55.4,
            "samples": 10000,
            "measured": {"max_error_after_T": 0.02, "max_xi_over_omega": 0.7, "max_dxi": 1338.0, "iet_min_s": 2e-4, "r": 0.85},
        }

    return theory


@pytest.mark.parametrize(
    "h_star, fragment", [(1e-6, "h = 0.2 ms > h* = 0.001 ms"), (1e-3, "h = 0.2 ms < h* = 1 ms"), (None, "gives none")]
)
def test_theory_tab_h_star_note_and_the_bound_a_in_the_status(server, session, tmp_path, h_star, fragment):
    session.step(5)
    session.start()
    wait_for_instants = time.monotonic() + 10
    while session.snapshot().n_monitor < 5 and time.monotonic() < wait_for_instants:
        time.sleep(0.01)
    d = Dashboard(server, session, store=UserPresets(tmp_path), theory=_fake_theory(h_star))
    try:
        d.update_once(force=True)
        assert fragment in d.panels.controls.h_star_md.content and d.panels.controls.h_star_md.visible
        tab = d.panels.theory.md.content
        assert "Remark rm2" in tab and "0.9" in tab and "1338" in tab and "not a guaranteed bound" in tab
        assert "theory: < a = 0.9 omega" in d.panels.run.status_md.content
    finally:
        d.stop()


def test_no_theory_tab_without_a_theory_source(dash):
    assert dash.panels.theory is None and not dash.panels.controls.h_star_md.visible


def test_the_controller_choice_applies_on_reset_and_follows_rest(dash, session):
    from ui.dashboard import CONTROLLERS

    labels = list(CONTROLLERS)
    assert dash.panels.controls.controller_dd.value == labels[0] and CONTROLLERS[labels[0]] is None
    wang = next(l for l, k in CONTROLLERS.items() if k == "wang2022")
    assert "re-implemented, structure reconstructed" in wang
    dash.panels.controls.controller_dd.value = wang
    snap = session.snapshot()
    assert snap.configured.baseline.kind == "wang2022" and snap.preset.baseline is None  # pending
    assert any(p.startswith("baseline") for p in snap.pending_reset)
    session.patch({"baseline": {"kind": "chen2023"}})  # REST, another kind: a new section
    dash.update_once(force=True)
    assert CONTROLLERS[dash.panels.controls.controller_dd.value] == "chen2023"
    session.patch({"baseline": None})
    dash.update_once(force=True)
    assert dash.panels.controls.controller_dd.value == labels[0]


def test_the_trigger_plot_is_not_drawn_for_a_comparison_controller(server, tmp_path):
    s = LiveSession(load_preset("iiwa14_wang2022"), paused=True)
    with s:
        d = Dashboard(server, s, store=UserPresets(tmp_path))
        try:
            s.step(200)
            t0 = time.monotonic()
            while s.snapshot().n_samples < 200 and time.monotonic() - t0 < 20:
                time.sleep(0.01)
            d.update_once(force=True)
            assert "wang2022" in d.panels.plots.live.trigger.title
            _, *drawn = d.panels.plots.live.trigger.data
            assert all(np.all(np.isnan(y)) for y in drawn)
            assert np.any(np.isfinite(d.panels.plots.live.errors.data[1]))  # the other plots are drawn
        finally:
            d.stop()


def test_a_pinned_run_is_drawn_as_a_second_ghost_at_the_same_sim_time(server, live_session, tmp_path):
    from ui.panels.scene import pinned_posture

    s = live_session(load_preset("iiwa14_hold", ["simulation.duration=0.2"]), speed=math.inf, start=True)
    _wait(lambda: s.snapshot().done and s.snapshot().paused)
    run_a = s.snapshot().run_id
    s.patch({"trigger": {"alpha": 0.05}})
    s.reset()  # the finished run is kept; B starts
    _wait(lambda: s.snapshot().run_id != run_a)
    s.pin(run_a)
    rec_a = s.pinned_record()
    assert rec_a is not None and s.pinned().run_id == run_a
    d = Dashboard(server, s, rerun_url="http://127.0.0.1:9/", api_url="http://127.0.0.1:9", store=UserPresets(tmp_path))
    try:
        _wait(lambda: s.snapshot().n_samples > 50)
        s.pause()
        snap = s.snapshot()
        d.update_once(force=True)
        arm = d.panels.scene.arm
        t_drawn = snap.record.arrays["t"][snap.n_samples - 1]
        q_a = pinned_posture(rec_a, t_drawn)
        i = int(np.searchsorted(rec_a.arrays["t"][: rec_a.n_samples], t_drawn + 1e-12)) - 1
        np.testing.assert_array_equal(q_a, rec_a.arrays["q"][i])
        assert rec_a.arrays["t"][i] == pytest.approx(t_drawn)  # the same sim time, A's own posture
        np.testing.assert_array_equal(arm._last_qa, q_a)
        assert all(b.handle.visible for b in arm._pin_batches)
        # A's ghost is posed from A's posture (forward kinematics), not from B's or the reference's.
        dp = arm._pin
        np.testing.assert_array_equal(dp.qpos, q_a)
        b0 = arm._pin_batches[0]
        np.testing.assert_allclose(
            b0.handle.batched_positions[0],
            dp.geom_xpos[b0.geoms[0]] + dp.geom_xmat[b0.geoms[0]].reshape(3, 3)[:, 2] * b0.z_offset[0],
            atol=1e-6,
        )
        # Past A's end, A holds its last posture; unpinned, A's ghost is hidden.
        np.testing.assert_array_equal(pinned_posture(rec_a, 99.0), rec_a.arrays["q"][rec_a.n_samples - 1])
        s.unpin()
        d.update_once(force=True)
        assert arm._last_qa is None and not any(b.handle.visible for b in arm._pin_batches)
    finally:
        d.stop()
