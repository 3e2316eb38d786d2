"""The Concepts tab in a real browser: the trigger's two sides it shows match the REST API; the tab's title.

Pauses the run (so the numbers hold still), opens the Concepts tab, reads
the live table (``||u_c - u||``, ``alpha ||u|| + beta(t)``, ``||xi||``, the
instant) and compares it with ``GET /api/state`` (``xi_norm``, the settings
in force) and with the record of ``GET /api/run.npz`` at its last monitoring
instant (the trigger test recomputed with ``controller.trigger``). Checks
the browser tab's title, and saves ``out/e2e/concepts.png``.

Skipped without Chromium or playwright, unless ``PETC_REQUIRE_BROWSER=1``.
"""

from __future__ import annotations

import io
import re
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from controller.trigger import beta
from server.schema import load_preset
from ui.dashboard import PAGE_TITLE

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"
_NUMBER = r"([-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?)"


def _api(urls):
    return httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)


@pytest.fixture(scope="module")
def concepts_page(serve_page):
    s = serve_page(load_preset("iiwa14_paper"), viewport=(1440, 1000))
    return s.page, s.urls, s.server, s.errors


def _cell(page, row_label: str) -> str:
    """The value cell of the Concepts table's row whose first cell reads ``row_label``."""
    row = page.locator("tr").filter(has=page.locator("td", has_text=re.compile(rf"^\s*{re.escape(row_label)}\s*$"))).first
    row.wait_for(timeout=20_000)
    return row.locator("td").nth(1).inner_text()


def _value(text: str) -> float:
    m = re.search(_NUMBER, text)
    assert m, text
    return float(m.group(1))


def test_the_page_title_is_the_dashboards(concepts_page, wait_for):
    page, urls, server, errors = concepts_page
    page.wait_for_selector("canvas", timeout=60_000)
    wait_for(lambda: page.title() == PAGE_TITLE, 30.0, f"the tab title {PAGE_TITLE!r}", 0.1)
    assert PAGE_TITLE == "PETC dashboard"


def test_the_concepts_tab_shows_the_trigger_test_the_api_has(concepts_page, wait_for, screenshot):
    page, urls, server, errors = concepts_page
    api = _api(urls)
    wait_for(lambda: api.get("/api/state").json()["t"] > 0.5, 60.0, "half a second of sim time", 0.05)
    assert api.post("/api/pause").status_code == 200
    wait_for(lambda: api.get("/api/state").json()["paused"], 10.0, "the pause")
    time.sleep(0.5)  # the segment in flight ends
    state = api.get("/api/state").json()
    assert api.get("/api/state").json()["t"] == state["t"]  # paused: it holds still

    page.get_by_role("tab", name="Concepts").click(timeout=90_000)  # a loaded machine renders WebGL in software: slow
    # The table refreshes every 0.25 s: wait until it shows the paused instant.
    rec = np.load(io.BytesIO(api.get("/api/run.npz").content))
    mon_idx, t = rec["mon_idx"], rec["t"]
    j = len(mon_idx) - 1
    k = int(mon_idx[j])
    t_l = float(t[k])
    wait_for(
        lambda: abs(_value(_cell(page, "monitoring instant t")) - t_l) <= 1e-5 * max(1.0, t_l),
        20.0,
        "the Concepts table at the paused instant",
        0.1,
    )
    shown = {
        "gap": _value(_cell(page, "left: ‖u_c − u‖")),
        "threshold": _value(_cell(page, "right: α ‖u‖ + β(t)")),
        "xi": _value(_cell(page, "‖ξ‖")),
        "beta": _value(_cell(page, "β(t) = β₀ (T − t)⁺")),
        "event": _cell(page, "event at this instant"),
    }
    # The same instant from the API: the settings in force, ||xi|| of the state, the trigger test on the record.
    tr, ctl = state["in_force"]["trigger"], state["in_force"]["controller"]
    u_c = rec["u_c"][j]
    u = rec["u"][k - 1] if k > 0 else np.zeros_like(u_c)
    gap = float(np.linalg.norm(u_c - u))
    b = float(beta(t_l, tr["beta0"], ctl["T"]))
    threshold = tr["alpha"] * float(np.linalg.norm(u)) + b
    assert t_l <= state["t"]
    assert shown["gap"] == pytest.approx(gap, rel=1e-5)
    assert shown["threshold"] == pytest.approx(threshold, rel=1e-5)
    assert shown["beta"] == pytest.approx(b, rel=1e-5, abs=1e-12)
    assert shown["xi"] == pytest.approx(state["xi_norm"], rel=1e-5)
    assert shown["xi"] == pytest.approx(float(np.linalg.norm(rec["xi"][j])), rel=1e-5)
    assert shown["event"].startswith("yes") == bool(rec["event"][j])
    assert f"{ctl['omega']:g}" in _cell(page, "ω (barrier radius)")
    # The law and the legend are on the tab too, and the two charts.
    assert page.get_by_text("The trigger rule").count() >= 1 and page.get_by_text("The scene").count() >= 1
    assert page.locator(".uplot").filter(has_text="Time-base generator").count() == 1
    assert page.locator(".uplot").filter(has_text="beta(t)").count() >= 1
    # Headless Chromium's "Software WebGL rendering detected" notification would cover the scene.
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
    time.sleep(1.0)  # its exit transition
    screenshot(page, SHOTS / "concepts.png", full_page=True)
    assert (SHOTS / "concepts.png").stat().st_size > 20_000
    api.post("/api/resume")
    assert not errors, errors


def test_the_theory_tab_names_each_bound(concepts_page, wait_for, screenshot):
    page, urls, server, errors = concepts_page
    page.get_by_role("tab", name="Theory").click(timeout=90_000)
    wait_for(lambda: page.get_by_text("prescribed error bound").count() >= 1, 30.0, "the Theory table", 0.1)
    for name in ("largest admissible h", "minimum inter-event time", "bound on ‖ξ‖"):
        assert page.get_by_text(name).count() >= 1, name
    assert page.get_by_text("thm:petc_stab").count() >= 1  # the paper's label beside the name
    assert page.get_by_text(re.compile("sufficient.*very conservative")).count() >= 1
    screenshot(page, SHOTS / "theory_names.png")
    assert not errors, errors
