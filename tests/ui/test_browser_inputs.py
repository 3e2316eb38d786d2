"""Typing into the dashboard's boxes in a real browser, as a user would (issue 11, smaller faults 1, 2 and 5).

Debian's Chromium driven by Playwright over ``petc serve``'s parts (the
fixture pattern of ``tests/ui/test_browser.py``, its own module fixture):

1. h = 0.00025 typed into the h slider's box is refused with the schema's
   words, naming the nearest valid values, and h stays 0.2 ms;
2. letters typed into an exact-entry box are refused with what is allowed,
   and the box shows the last valid value again;
5. "Save as" over an existing name says to tick "overwrite", and with it
   ticked the preset is replaced.

Saves ``out/e2e/inputs.png`` for a person to look at. Skipped when
``/usr/bin/chromium`` or playwright is missing, unless ``PETC_REQUIRE_BROWSER=1``.
"""

from __future__ import annotations

import re
from pathlib import Path

import httpx
import pytest

from server.schema import load_preset
from server.schema.store import UserPresets

from ._page import click as _click

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"


@pytest.fixture(scope="module")
def dashboard(serve_page):
    s = serve_page(load_preset("iiwa14_paper"), viewport=(1440, 1000))
    return s.page, s.urls, s.presets_dir, s.errors


def _api(urls):
    return httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)


def _labels(page, label: str):
    """The GUI labels reading ``label`` (units in brackets and a ⟲ may follow)."""
    return page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}(\s*\[.*\])?(\s*⟲)?\s*$"))


def _slider_box(page, label: str):
    """The number box beside the slider labelled ``label`` (the first GUI row of that label)."""
    lab = _labels(page, label).first
    lab.wait_for(timeout=60_000)
    row = lab.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    return row.locator("input:not([type=hidden])").first


def _input_of(page, label: str, nth: int = 0):
    """The input of the GUI row whose label reads ``label`` (the ``nth`` such row)."""
    lab = _labels(page, label).nth(nth)
    lab.wait_for(timeout=60_000)
    row = lab.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    return row.locator("input:not([type=hidden])").first


def _type(page, box, text: str) -> None:
    """Replace what the box holds with ``text``, as a user's paste would (one input event: on a loaded
    machine, key-by-key typing can be slower than the page's 0.8 s wait for the typing to stop)."""
    box.fill(text, timeout=60_000)


def _open_folder(page, title: str, nth: int = 0) -> None:
    _click(page.get_by_text(title, exact=True).nth(nth))


def test_an_h_off_the_grid_typed_in_the_slider_box_is_refused_with_the_nearest_values(dashboard, wait_for):
    page, urls, user, errors = dashboard
    api = _api(urls)
    box = _slider_box(page, "h")
    assert float(box.input_value()) == pytest.approx(0.0002)
    _type(page, box, "0.00025")
    assert box.input_value() == "0.00025"  # every decimal kept (it was cut to 0.0002)
    wait_for(lambda: page.get_by_text("nearest: 0.0002 or 0.0003 s").count() > 0, 30.0, "the refusal on the page", 0.05)
    assert page.get_by_text("trigger.h = 0.00025", exact=False).count() > 0
    assert api.get("/api/params").json()["trigger"]["h"] == 0.0002
    wait_for(lambda: box.input_value() == "0.0002", 10.0, "the box back to h = 0.0002", 0.05)
    assert not errors, errors


def test_letters_in_an_exact_box_keep_the_last_value_and_say_what_is_allowed(dashboard, wait_for):
    page, urls, user, errors = dashboard
    api = _api(urls)
    alpha0 = api.get("/api/params").json()["trigger"]["alpha"]
    _open_folder(page, "exact values", 1)  # the Trigger folder's (the Controller's is the first)
    box = _input_of(page, "alpha", 1)  # the slider's label is the first "alpha"
    box.wait_for(state="visible", timeout=10_000)
    _type(page, box, "abc")
    assert box.input_value() == "abc"  # shown as typed, not blanked ...
    wait_for(lambda: page.get_by_text("trigger.alpha = 'abc': is not a number").count() > 0, 30.0, "the refusal", 0.05)
    assert page.get_by_text(re.compile(r"allowed: \(0, 1\)")).count() > 0
    # ... then back to the last valid value, which still holds.
    wait_for(lambda: box.input_value() != "abc" and float(box.input_value()) == alpha0, 10.0, "the last valid value", 0.05)
    assert api.get("/api/params").json()["trigger"]["alpha"] == alpha0
    # A number typed next is taken.
    _type(page, box, "0.004")
    wait_for(lambda: api.get("/api/params").json()["trigger"]["alpha"] == 0.004, 30.0, "alpha = 0.004 in the settings", 0.05)
    assert not errors, errors


def test_save_as_an_existing_name_offers_overwrite(dashboard, wait_for, screenshot):
    page, urls, user, errors = dashboard
    api = _api(urls)
    name = _input_of(page, "save as")
    name.scroll_into_view_if_needed()
    name.fill("my_case")
    save = page.get_by_role("button", name="Save preset")
    _click(save)
    wait_for(lambda: (user / "my_case.yaml").is_file(), 20.0, "the first save")
    assert api.patch("/api/params", json={"trigger": {"alpha": 0.006}}).status_code == 200
    _click(save)
    wait_for(lambda: page.get_by_text("tick 'overwrite'", exact=False).count() > 0, 20.0, "the message naming overwrite", 0.05)
    assert page.get_by_text("pass overwrite=True", exact=False).count() == 0
    assert UserPresets(user).load("my_case").trigger.alpha != 0.006
    overwrite = _input_of(page, "overwrite")
    _click(overwrite)
    _click(save)
    wait_for(lambda: UserPresets(user).load("my_case").trigger.alpha == 0.006, 20.0, "the overwrite")
    screenshot(page, SHOTS / "inputs.png")
    assert not errors, errors


def test_the_boxes_show_six_significant_digits_uncut_at_1440_px(dashboard, wait_for):
    """A study's alpha = 0.27712345678901: both boxes read 0.277123, the text whole inside the box."""
    page, urls, _, errors = dashboard
    api = _api(urls)
    assert api.patch("/api/params", json={"trigger": {"alpha": 0.27712345678901}}).status_code == 200
    box = _slider_box(page, "alpha")
    wait_for(lambda: box.input_value() == "0.277123", 30.0, "the slider's box at six digits", 0.05)
    # The whole text fits: the box does not scroll (3 rem cut 0.277123 to 0.27712).
    fits = box.evaluate("el => el.scrollWidth <= el.clientWidth + 1")
    width = box.evaluate("el => el.getBoundingClientRect().width")
    assert fits, f"the box ({width} px) cuts its text"
    exact = _input_of(page, "alpha", 1)  # the exact-entry box, under "exact values"
    if not exact.is_visible():
        page.get_by_text("exact values", exact=True).nth(1).click()
    wait_for(lambda: exact.input_value() == "0.277123", 30.0, "the exact box at six digits", 0.05)
    assert api.get("/api/params").json()["trigger"]["alpha"] == 0.27712345678901  # shown short, kept exact
    assert not errors
