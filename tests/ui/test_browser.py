"""End to end in a real browser: `petc serve`'s parts, Debian's Chromium driven by Playwright.

Opens the dashboard, finds the 3D canvas, the plots and the sliders, moves
the alpha slider with the keyboard as a user would, and checks through the
REST API that alpha changed, in the settings and in force, and that events
keep counting; checks the link to the rerun viewer and its data source; saves a screenshot
(``out/e2e/dashboard.png``) for a person to look at.

Skipped when ``/usr/bin/chromium`` or playwright is missing, unless
``PETC_REQUIRE_BROWSER=1`` (CI sets it), which turns the skip into a failure.
"""

from __future__ import annotations

import re
import time
import urllib.request
from pathlib import Path

import httpx
import pytest

from server.schema import load_preset

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"


@pytest.fixture(scope="module")
def dashboard(serve_page):
    s = serve_page(load_preset("iiwa14_paper"), loop_runs=True)  # the tests expect the run to go on past its 10 s
    return s.page, s.urls, s.server, s.errors


def _api(urls):
    return httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)


def _slider(page, label: str):
    """The slider of the GUI row whose label reads ``label`` (units in brackets may follow)."""
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}(\s*\[.*\])?\s*$")).first
    lab.wait_for(timeout=30_000)
    row = lab.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    return row.locator("[role=slider]").first


def test_the_page_shows_the_arm_plots_and_controls(dashboard, wait_for):
    page, urls, server, errors = dashboard
    page.wait_for_selector("canvas", timeout=60_000)
    assert page.locator("canvas").count() >= 1
    wait_for(lambda: page.locator(".uplot").count() >= 3, 30.0, "three live plots", 0.05)
    for label in ("alpha", "beta0", "rho", "omega", "h"):
        assert _slider(page, label).count() == 1, label
    assert not errors, errors


def test_moving_the_alpha_slider_retunes_the_run_and_events_keep_counting(dashboard, wait_for, screenshot):
    page, urls, server, errors = dashboard
    api = _api(urls)
    alpha0 = api.get("/api/params").json()["trigger"]["alpha"]
    slider = _slider(page, "alpha")
    v0 = float(slider.get_attribute("aria-valuenow"))
    assert v0 == pytest.approx(alpha0, rel=1e-6)
    slider.focus()
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    time.sleep(0.3)
    v1 = float(slider.get_attribute("aria-valuenow"))
    assert v1 > v0
    alpha1 = wait_for(
        lambda: (a := api.get("/api/params").json()["trigger"]["alpha"]) == pytest.approx(v1, rel=1e-6) and a,
        timeout=30.0,
        what="alpha in the settings to reach the slider's value",
    )
    assert alpha1 > alpha0
    wait_for(lambda: api.get("/api/state").json()["in_force"]["trigger"]["alpha"] == alpha1, timeout=30.0, what="alpha in force")
    s1 = api.get("/api/state").json()
    time.sleep(1.5)
    s2 = api.get("/api/state").json()
    assert s2["run_id"] > s1["run_id"] or s2["events"] > s1["events"] > 0
    assert s2["t"] != s1["t"]
    # The other way: a PATCH moves the slider.
    assert api.patch("/api/params", json={"trigger": {"alpha": 0.011}}).status_code == 200
    wait_for(
        lambda: float(slider.get_attribute("aria-valuenow")) == pytest.approx(0.011),
        timeout=30.0,
        what="the slider to follow the PATCH",
    )
    time.sleep(1.0)  # a few plot refreshes after the change
    screenshot(page, SHOTS / "dashboard.png")
    assert (SHOTS / "dashboard.png").stat().st_size > 20_000
    assert not errors, errors


def test_the_rerun_link_opens_the_viewer(dashboard):
    page, urls, server, errors = dashboard
    link = page.locator(f"a[href='{urls['rerun_viewer']}']").first
    link.wait_for(timeout=30_000)
    with urllib.request.urlopen(urls["rerun_viewer"], timeout=10) as r:
        assert r.status == 200
        assert b"rerun" in r.read(65536).lower()
    # The viewer's data source named in its ?url= answers (rendering the wasm
    # viewer itself in software WebGL is too slow for CI).
    grpc = urls["rerun_grpc"].split("//", 1)[1].split("/", 1)[0]
    host, port = grpc.rsplit(":", 1)
    import socket

    with socket.create_connection((host, int(port)), timeout=5):
        pass
