"""The smaller faults of the controls and presets panels (issue 11), each at its cause.

Like ``tests/ui/test_ui.py``: a real ``viser.ViserServer`` on a free port and a
``Dashboard`` over a real :class:`server.live.session.LiveSession` whose loop
is left stopped, GUI values set from the test (their callbacks run
synchronously).
"""

from __future__ import annotations

import pytest
import viser

from server.schema.store import UserPresets
from ui._controls import field_meta, parse_number, show_number
from ui.dashboard import Dashboard


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.fixture
def session(live_session):
    return live_session("iiwa14_paper")


@pytest.fixture
def dash(server, session, tmp_path):
    d = Dashboard(server, session, rerun_url="http://127.0.0.1:9/", api_url="http://127.0.0.1:9", store=UserPresets(tmp_path))
    yield d
    d.stop()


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
