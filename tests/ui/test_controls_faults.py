"""The smaller faults of the controls and presets panels (issue 11), each at its cause.

Like ``tests/ui/test_ui.py``: a real ``viser.ViserServer`` on a free port and a
``Dashboard`` over a real :class:`server.live.session.LiveSession` whose loop
is left stopped, GUI values set from the test (their callbacks run
synchronously).
"""

from __future__ import annotations

import time

import pytest

from server.schema import load_preset, preset_from_yaml
from server.schema.store import UserPresets
from ui._controls import display_number, field_meta, parse_number, show_number, shown_decimals, slider_span
from ui.panels.presets import IMPORTED_PREFIX, changed_fields, new_tab_link


def _wait(pred, timeout: float = 10.0) -> None:
    t_end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError("timed out")
        time.sleep(0.01)


@pytest.fixture
def session(live_session):
    return live_session("iiwa14_paper")


# --------------------------------------------------------------------------
# 1. h = 0.00025: the refusal names the nearest valid values, on the page


def test_an_h_off_the_grid_is_refused_with_the_nearest_valid_values(dash, session):
    before = session.snapshot().configured
    h = dash.controls["trigger.h"]
    h.number.text.value = "0.00025"  # as a browser sends it, every decimal kept
    dash.flush_edits()
    assert session.snapshot().configured == before
    # The same words as the REST answer (the schema's check, server/schema/checks.py).
    assert "trigger.h = 0.00025" in dash.error_text
    assert "nearest: 0.0002 or 0.0003 s" in dash.error_text
    assert h.number.value == before.trigger.h and h.slider.value == before.trigger.h
    assert h.number.typed == "0.0002"


def test_the_slider_box_keeps_every_typed_decimal(dash, session):
    """The slider's own box cut 0.00025 to its 4 decimals (no change, no message): it keeps them now."""
    h = dash.controls["trigger.h"]
    assert h.slider.precision >= 5
    h.slider.value = 0.00025  # what the slider's box sends now
    assert dash.error_text == ""  # off the slider's grid: typed, so it waits for the typing to stop
    dash.flush_edits()
    assert "nearest: 0.0002 or 0.0003 s" in dash.error_text
    assert h.slider.value == session.snapshot().configured.trigger.h == 0.0002


# --------------------------------------------------------------------------
# 2. letters in a number box: the last valid value stays, the message says what is allowed


@pytest.mark.parametrize("typed", ["abc", "", "0.1x", "nan", "inf"])
def test_letters_in_a_number_box_keep_the_last_value_and_say_what_is_allowed(dash, session, typed):
    before = session.snapshot().configured
    alpha = dash.controls["trigger.alpha"]
    alpha.number.text.value = "0.5"
    alpha.number.text.value = typed  # the last keystrokes: not a number
    dash.flush_edits()
    assert session.snapshot().configured == before
    allowed = field_meta("trigger.alpha").allowed
    assert "trigger.alpha" in dash.error_text and f"allowed: {allowed}" in dash.error_text
    assert ("is empty" if typed == "" else "is not a number") in dash.error_text
    assert alpha.number.typed == show_number(before.trigger.alpha)  # the box shows the last valid value again
    assert alpha.number.value == before.trigger.alpha
    # A number typed next is taken.
    alpha.number.text.value = "2.5e-3"
    dash.flush_edits()
    assert session.snapshot().configured.trigger.alpha == 0.0025 and dash.error_text == ""


def test_a_per_joint_box_names_its_joint(dash):
    dash.controls["controller.K[2]"].number.text.value = "lots"
    dash.flush_edits()
    assert "controller.K[2] = 'lots': is not a number" in dash.error_text


def test_parse_number_reads_what_people_type():
    meta = field_meta("trigger.alpha")
    assert parse_number(" 0.00025 ", meta) == 0.00025
    assert parse_number("2,5e-3", meta) == 0.0025
    with pytest.raises(ValueError, match=r"trigger.alpha = 'x': is not a number; allowed: "):
        parse_number("x", meta)
    assert show_number(50000.0) == "50000" and show_number(0.00025) == "0.00025"
    assert float(show_number(0.1 + 0.2)) == 0.1 + 0.2


# --------------------------------------------------------------------------
# 3. an export of tuned settings is named as derived from the loaded preset


class SendSpy:
    """Records the files the page sends to the browser."""

    def __init__(self, dash) -> None:
        self.files: list[tuple[str, bytes]] = []
        dash.panels.presets.ctx.send = lambda filename, data, client: self.files.append((filename, data))


def test_an_export_of_tuned_settings_says_it_is_derived(dash, session):
    sent = SendSpy(dash)
    text = dash.export_preset()  # untuned: the preset itself
    assert sent.files[-1][0] == "iiwa14_paper.yaml"
    assert preset_from_yaml(text) == session.snapshot().configured
    session.patch({"trigger": {"alpha": 0.01}, "controller": {"rho": 20.0}})
    text = dash.export_preset()
    exported = preset_from_yaml(text)
    assert sent.files[-1][0] == "iiwa14_paper-tuned.yaml"
    assert exported.name == "iiwa14_paper-tuned"
    assert "derived from iiwa14_paper" in exported.description
    assert "controller.rho" in exported.description and "trigger.alpha" in exported.description
    assert exported.trigger.alpha == 0.01 and exported.controller.rho == 20.0
    # Back to the preset's values: the preset's own name again.
    session.patch(
        {
            "trigger": {"alpha": load_preset("iiwa14_paper").trigger.alpha},
            "controller": {"rho": load_preset("iiwa14_paper").controller.rho},
        }
    )
    dash.export_preset()
    assert sent.files[-1][0] == "iiwa14_paper.yaml"


def test_changed_fields_lists_dotted_paths():
    a = load_preset("iiwa14_paper")
    b = a.model_copy(update={"trigger": a.trigger.model_copy(update={"h": 0.0003})})
    assert changed_fields(a, b) == ["trigger.h"]
    assert changed_fields(a, a) == []


# --------------------------------------------------------------------------
# 4. an import shows the imported preset's name in the list


def test_an_import_selects_the_imported_preset_in_the_list(dash, session):
    dd = dash.panels.presets.dropdown
    text = load_preset("fr3_paper_h2").to_yaml().replace("name: fr3_paper_h2", "name: my_lab_case")
    assert dash.import_preset("lab.yaml", text.encode())
    assert session.snapshot().configured.name == "my_lab_case"
    assert dd.value == f"{IMPORTED_PREFIX}my_lab_case" and dd.value in dd.options
    dash.update_once(force=True)
    assert dd.value == f"{IMPORTED_PREFIX}my_lab_case"
    # It can be loaded again from the list (held in memory), like any other.
    assert dash.load_preset("iiwa14_hold")
    assert dd.value == "iiwa14_hold"
    assert dash.load_preset(f"{IMPORTED_PREFIX}my_lab_case")
    assert session.snapshot().configured.name == "my_lab_case"


# --------------------------------------------------------------------------
# 5. "Save as" over an existing name: an overwrite checkbox, and a message that says to use it


def test_save_as_an_existing_name_says_to_tick_overwrite(dash, session, tmp_path):
    presets = dash.panels.presets
    assert dash.save_preset("my_case")
    session.patch({"trigger": {"alpha": 0.01}})
    assert not dash.save_preset("my_case")
    assert "tick 'overwrite'" in dash.error_text and "pass overwrite=True" not in dash.error_text
    assert UserPresets(tmp_path).load("my_case").trigger.alpha != 0.01
    presets.overwrite.value = True
    assert dash.save_preset("my_case")
    assert UserPresets(tmp_path).load("my_case").trigger.alpha == 0.01
    assert dash.error_text == ""
    assert presets.overwrite.value is False  # one overwrite per tick


# --------------------------------------------------------------------------
# 6. downloads named after the preset and the run


def test_downloads_are_named_after_the_preset_and_the_run(dash, session):
    presets = dash.panels.presets
    run = session.snapshot().run_id
    assert presets.run_filename("npz") == f"iiwa14_paper-run{run}.npz"
    session.start()
    session.patch({"trigger": {"alpha": 0.01}})
    session.reset()
    _wait(lambda: session.snapshot().run_id > run and session.snapshot().preset.trigger.alpha == 0.01)
    snap = session.snapshot()
    assert presets.run_filename("rrd") == f"iiwa14_paper-tuned-run{snap.run_id}.rrd"


# --------------------------------------------------------------------------
# 9. the links open in a new tab


def test_the_links_open_in_a_new_tab():
    html = new_tab_link("Open the rerun viewer", "http://127.0.0.1:9/?url=a&b")
    assert 'target="_blank"' in html and 'rel="noopener noreferrer"' in html
    assert 'href="http://127.0.0.1:9/?url=a&amp;b"' in html


# --------------------------------------------------------------------------
# 7. the plant damping has a control (schema metadata: gui="Plant", reset-only)


def test_the_plant_damping_has_per_joint_controls_and_a_model_own_checkbox(dash, session):
    from server.engine.robots import robot_facts

    conf = session.snapshot().configured
    assert conf.plant.damping is None  # the paper's preset keeps the model's own
    own = robot_facts(conf.plant.model).damping
    meta = field_meta("plant.damping")
    assert meta.gui == "Plant" and not meta.live
    box = dash.panels.controls.null_boxes["plant.damping"]
    assert box.value is True and "⟲" in box.label
    ctrls = [dash.controls[f"plant.damping[{i}]"] for i in range(conf.n)]
    assert [c.slider.value for c in ctrls] == list(own)  # null shows the model's own values
    assert "⟲" in ctrls[0].slider.label and "N m s/rad" in ctrls[0].slider.label
    # A slider moved: the model's own values with that joint changed, applied on reset.
    ctrls[3].slider.value = 2.0
    expected = list(own)
    expected[3] = 2.0
    snap = session.snapshot()
    assert snap.configured.plant.damping == tuple(expected)
    assert "plant.damping" in snap.pending_reset
    dash.update_once(force=True)
    assert box.value is False
    # Ticked again: null, the model's own.
    box.value = True
    assert session.snapshot().configured.plant.damping is None
    dash.update_once(force=True)
    assert ctrls[3].slider.value == own[3]
    # A typed value out of range is refused with the schema's range.
    ctrls[0].number.text.value = "5000"
    dash.flush_edits()
    assert "plant.damping" in dash.error_text and "allowed" in dash.error_text


# --------------------------------------------------------------------------
# 8. the h* note says what h* is, as information


def test_the_h_star_note_explains_h_star_and_is_not_a_warning():
    from ui.panels.controls import h_star_info

    above = h_star_info(1e-6, 2e-4)
    assert "⚠" not in above and "ℹ" in above
    assert "h = 0.2 ms > h* = 0.001 ms" in above
    assert "sufficient bound" in above and "very conservative" in above
    below = h_star_info(1e-3, 2e-4)
    assert "h = 0.2 ms < h* = 1 ms" in below and "sufficient bound" in below
    assert "gives none" in h_star_info(None, 2e-4)
    assert "color: red" not in above


# --------------------------------------------------------------------------
# 10 (part): the paper's gains are disabled while a comparison controller is configured


def test_the_papers_gains_are_disabled_for_a_comparison_controller(dash, session):
    from ui.panels.controls import CONTROLLERS

    controls = dash.panels.controls
    rho = dash.controls["controller.rho"]
    assert not rho.slider.disabled and not controls.k_scale.disabled
    controls.controller_dd.value = next(label for label, k in CONTROLLERS.items() if k == "wang2022")
    dash.update_once(force=True)
    assert rho.slider.disabled and rho.number.text.disabled and controls.k_scale.disabled
    assert dash.controls["controller.K[0]"].slider.disabled
    assert "comparison controller" in rho.slider.hint
    assert not dash.controls["trigger.alpha"].slider.disabled
    session.patch({"baseline": None})
    dash.update_once(force=True)
    assert not rho.slider.disabled and not controls.k_scale.disabled


# --------------------------------------------------------------------------
# 6. A comparison controller: one readable pending line, and its own settings


def _choose(dash, kind):
    from ui.panels.controls import CONTROLLERS

    dash.panels.controls.controller_dd.value = next(label for label, k in CONTROLLERS.items() if k == kind)
    dash.update_once(force=True)


def test_a_comparison_controller_is_one_pending_item_not_its_internal_keys(dash, session):
    from server.schema import COMPARISONS

    _choose(dash, "wang2022")
    snap = session.snapshot()
    assert len([p for p in snap.pending_reset if p.startswith("baseline")]) > 10  # what the session lists
    md = dash.panels.run.pending_md
    assert md.visible and "baseline" not in md.content
    assert f"the controller: **{COMPARISONS['wang2022'].LABEL}**" in md.content and "Reset" in md.content
    session.patch({"simulation": {"duration": 3.0}})  # another reset-only change keeps its own item
    dash.update_once(force=True)
    assert "`simulation.duration`" in md.content and md.content.count("the controller") == 1


def test_the_comparison_controllers_own_constants_get_boxes_that_apply_and_refuse(dash, session):
    panel = dash.panels.comparison
    assert not panel.folder.visible and panel.boxes == {}  # the paper's law: nothing to show
    _choose(dash, "wang2022")
    conf = session.snapshot().configured
    assert panel.folder.visible and panel.kind == "wang2022"
    assert {"baseline.c1", "baseline.c2", "baseline.alpha", "baseline.eps1"} <= set(panel.boxes)
    c1 = panel.boxes["baseline.c1"]
    assert c1.value == show_number(conf.baseline.c1) and c1.label == "c1 [1/s]" and "step-1 gain" in c1.hint
    c1.value, panel.boxes["baseline.c2"].value = "3.5", "7"
    assert panel.apply()
    b = session.snapshot().configured.baseline
    assert (b.kind, b.c1, b.c2) == ("wang2022", 3.5, 7.0)
    # A value the controller refuses: the field is named, nothing changes, the box keeps what was typed.
    c1.value = "-2"
    assert not panel.apply()
    assert "baseline.c1" in dash.error_text and session.snapshot().configured.baseline.c1 == 3.5
    assert c1.value == "-2"
    c1.value = "abc"
    assert not panel.apply() and "baseline.c1" in dash.error_text and "not a number" in dash.error_text
    # A change over REST shows in the box.
    session.patch({"baseline": {"c1": 4.0}})
    dash.update_once(force=True)
    assert c1.value == "4"
    # Another comparison controller: its own constants; the paper's law: the folder goes.
    _choose(dash, "chen2023")
    assert panel.kind == "chen2023" and "baseline.rho0" in panel.boxes and "baseline.eps1" not in panel.boxes
    _choose(dash, None)
    assert not panel.folder.visible and panel.boxes == {}


def test_the_loop_checkbox_sets_the_sessions_toggle_and_follows_rest(dash, session):
    cb = dash.panels.run.loop_cb
    assert cb.value is False and session.snapshot().loop_runs is False
    cb.value = True
    assert session.snapshot().loop_runs is True
    session.set_loop_runs(False)  # over REST (POST /api/loop)
    dash.update_once(force=True)
    assert cb.value is False


def test_fields_an_instructor_locked_are_disabled_and_say_so(dash, session):
    session.set_locks(["trigger.alpha", "controller"])
    dash.update_once(force=True)
    alpha, beta0, rho = dash.controls["trigger.alpha"], dash.controls["trigger.beta0"], dash.controls["controller.rho"]
    assert alpha.slider.disabled and alpha.number.text.disabled and "🔒 locked by the instructor" in alpha.slider.hint
    assert rho.slider.disabled and dash.controls["controller.K[3]"].slider.disabled and dash.panels.controls.k_scale.disabled
    assert not beta0.slider.disabled and "locked" not in beta0.slider.hint
    session.set_locks([])
    dash.update_once(force=True)
    assert not alpha.slider.disabled and not rho.slider.disabled and "locked" not in alpha.slider.hint


# --------------------------------------------------------------------------
# The controls at 1440 px (issue 21): six significant digits; a load gives every slider its display span again


def test_number_boxes_show_six_significant_digits_and_keep_the_exact_value(dash, session):
    exact = 0.27712345678901  # what a study point sets
    K = list(session.snapshot().configured.controller.K)
    K[0] = 12345.678901
    session.patch({"trigger": {"alpha": exact}, "controller": {"K": K}})
    dash.update_once()
    alpha, k1 = dash.controls["trigger.alpha"], dash.controls["controller.K[0]"]
    assert alpha.number.typed == "0.277123" and k1.number.typed == "12345.7"
    assert alpha.slider.precision == 6 and k1.slider.precision == 1  # the slider's own box: six digits too
    assert alpha.number.value == exact  # left as shown, the box holds the exact value
    spy_before = session.snapshot().version
    dash.flush_edits()
    assert session.snapshot().version == spy_before  # nothing re-sent, no rounding
    h = dash.controls["trigger.h"]
    assert h.number.typed == show_number(session.snapshot().configured.trigger.h) == "0.0002"
    assert h.slider.precision >= 4  # never fewer decimals than the slider's step (dt = 0.1 ms)
    alpha.number.text.value = "0.277123"  # the shown text typed again: the value behind it, unchanged
    dash.flush_edits()
    assert session.snapshot().configured.trigger.alpha == exact
    alpha.number.text.value = "0.2771"  # another number: that one
    dash.flush_edits()
    assert session.snapshot().configured.trigger.alpha == 0.2771 and alpha.number.typed == "0.2771"


def test_display_number_and_shown_decimals():
    assert display_number(0.00025) == "0.00025" and display_number(50000.0) == "50000" and display_number(4.5) == "4.5"
    assert display_number(1 / 3) == "0.333333" and display_number(1234567.0) == "1.23457e+06"
    assert shown_decimals(0.277123456, 5e-4) == 6 and shown_decimals(340.123, 1.0) == 3 and shown_decimals(0.0, 1e-3) == 3
    assert shown_decimals(1e-12, 1e-3) == 10  # at most the boxes' ten decimals


def test_a_preset_load_puts_every_slider_back_on_the_schemas_display_span(dash, session):
    alpha, rho = dash.controls["trigger.alpha"], dash.controls["controller.rho"]
    start = {k: c.span for k, c in dash.controls.items() if hasattr(c, "span")}
    for ctrl, typed in ((alpha, "0.9"), (rho, "400")):  # typed far out: the spans widen
        ctrl.number.text.value = typed
    dash.flush_edits()
    assert alpha.span != start["trigger.alpha"] and rho.span != start["controller.rho"]
    rho.number.text.value = str(session.snapshot().preset.controller.rho)  # typed back: same value, wide span kept
    dash.flush_edits()
    assert rho.span != start["controller.rho"]
    session.load(load_preset("iiwa14_paper"))
    dash.update_once()
    for key, ctrl in dash.controls.items():
        if hasattr(ctrl, "span"):
            assert ctrl.span == ctrl.display_span() == start[key], key
    # Another preset: each slider on the display span of its own value there.
    session.load(load_preset("iiwa14_hold", ["trigger.alpha=0.3"]))
    dash.update_once()
    assert alpha.span == slider_span(field_meta("trigger.alpha").range, 0.3)
    assert all(c.span == c.display_span() for c in dash.controls.values() if hasattr(c, "span"))
