"""The Plots tab in a real browser: the charts survive tab switches, the joint selector drives the joint charts.

Reads each chart's uPlot instance through viser's test hook
(``window.__viserTestpoints.uplots``): its x scale (the window it draws) and
its data (what the server sent last). After every switch Metrics -> Plots and
Plots -> Metrics (five each way) every chart must draw a finite window W wide
that holds the latest data and the session's current sim time, as the server
chose it (``ui._plots.x_window``). Saves ``out/e2e/plots.png``.

Skipped without Chromium or playwright unless ``PETC_REQUIRE_BROWSER=1``.
"""

from __future__ import annotations

import time

import httpx
import pytest

from server.schema import load_preset
from ui._plots import X_STEP_FRACTION

from .test_browser import SHOTS

WINDOW_S = 5.0  # the dashboard's default plot window

_CHARTS_JS = """() => Object.values((window.__viserTestpoints || {}).uplots || {}).map(({chart}) => {
    const x = chart.data[0];
    return {title: (chart.root.querySelector('.u-title') || {}).textContent || '',
            min: chart.scales.x.min, max: chart.scales.x.max, width: chart.width,
            first: x[0], last: x[x.length - 1], n: x.length,
            y: Array.from(chart.data[1].slice(-3)),
            yticks: chart.axes.length > 1 ? (chart.axes[1]._values || []) : []};
})"""


@pytest.fixture(scope="module")
def plots_page(serve_page):
    # A run long enough to outlast the test: a run that ends holds, and its charts stop.
    s = serve_page(load_preset("fr3_paper_h1", ["simulation.duration=300"]))  # longer than the test, on a loaded machine too
    with s.api() as api:  # one connection for the many reads of the sim time
        yield s.page, api, s.errors


def _charts(page) -> list[dict]:
    return page.evaluate(_CHARTS_JS)


def _sim_t(api: httpx.Client) -> float:
    return float(api.get("/api/state").json()["t"])


def _drawing_the_current_window(page, api: httpx.Client) -> tuple[list[dict] | None, str]:
    """Every chart visible, its x window finite and W wide, holding its latest data and the sim time now.

    Returns the charts when they do, else None and why not.
    """
    charts = _charts(page)
    if len(charts) < 5:
        return None, f"{len(charts)} charts"
    t_now = _sim_t(api)  # read after the charts: no sample they hold is later (the sim time only grows here)
    for c in charts:
        lo, hi = c["min"], c["max"]
        if lo is None or hi is None or not (hi - lo == pytest.approx(WINDOW_S, abs=1e-6)):
            return None, f"{c['title']}: x window {lo} .. {hi}"
        if c["width"] <= 0:
            return None, f"{c['title']}: width {c['width']}"
        if c["n"] < 3 or not (lo - 1e-6 <= c["last"] <= hi + 1e-6):
            return None, f"{c['title']}: latest sample at {c['last']} outside {lo} .. {hi}"
        # The latest data is recent: the server sent the window of the current sim time.
        if not (t_now - 2.0 <= c["last"] + 1e-6 and c["last"] <= t_now + 1e-6):
            return None, f"{c['title']}: latest sample at {c['last']}, sim time {t_now}"
        if not (hi - c["last"] <= X_STEP_FRACTION * WINDOW_S + 2.0):
            return None, f"{c['title']}: window ends at {hi}, latest sample at {c['last']}"
    return charts, ""


def _wait_drawn(page, api: httpx.Client, what: str, timeout: float = 60.0, *, newer_than: list | None = None) -> list[dict]:
    """Poll until the charts draw the current window, and return them; fail after ``timeout`` [s].

    Given ``newer_than`` (the charts' latest samples before), wait until they draw newer data too; if they
    never do, the last charts drawn in the current window are returned (the caller's assert says so).
    """
    end = time.monotonic() + timeout
    why, drawn = "", None
    while time.monotonic() < end:
        charts, why = _drawing_the_current_window(page, api)
        if charts is not None:
            if newer_than is None or [c["last"] for c in charts] != newer_than:
                return charts
            drawn = charts
        time.sleep(0.1)
    if drawn is not None:
        return drawn
    pytest.fail(f"{what}: the charts do not draw the current window ({why})")


def test_plots_draw_the_current_window_after_every_tab_switch(plots_page):
    page, api, errors = plots_page
    page.wait_for_function("() => Object.keys((window.__viserTestpoints || {}).uplots || {}).length >= 5", timeout=90_000)
    _wait_drawn(page, api, "at load")
    metrics, plots = page.get_by_role("tab", name="Metrics"), page.get_by_role("tab", name="Plots")
    for k in range(5):
        metrics.click(timeout=120_000, no_wait_after=True, force=True)
        page.get_by_text("Transmission", exact=False).first.wait_for(timeout=120_000)
        time.sleep(1.0)  # updates arrive while the charts are hidden
        plots.click(timeout=120_000, no_wait_after=True, force=True)
        before = [c["last"] for c in _wait_drawn(page, api, f"Metrics -> Plots, switch {k + 1}")]
        # and they go on updating: newer data in the current window (waited for, instead of a fixed second)
        charts = _wait_drawn(page, api, f"Metrics -> Plots, switch {k + 1}, later", newer_than=before)
        assert [c["last"] for c in charts] != before, "the charts stopped updating"
    for k in range(5):  # and the other way: Plots -> Metrics -> Plots, the charts hidden for longer
        metrics.click(timeout=120_000, no_wait_after=True, force=True)
        time.sleep(2.5)
        plots.click(timeout=120_000, no_wait_after=True, force=True)
        _wait_drawn(page, api, f"Plots -> Metrics -> Plots, switch {k + 1}")
    for c in _charts(page):  # ticks: no label printed twice
        assert len(set(c["yticks"])) == len(c["yticks"]), (c["title"], c["yticks"])
    assert not errors, errors


def test_the_joint_selector_changes_the_joint_charts(plots_page, screenshot):
    page, api, errors = plots_page
    page.wait_for_function("() => Object.keys((window.__viserTestpoints || {}).uplots || {}).length >= 5", timeout=90_000)
    _wait_drawn(page, api, "before choosing a joint")

    def joint_titles() -> list[str]:
        return [c["title"] for c in _charts(page) if "joint J" in c["title"]]

    assert any("J1" in t for t in joint_titles()), joint_titles()
    dd = page.locator("label").filter(has_text="joint").first
    row = dd.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
    row.locator("input").first.click(timeout=120_000, no_wait_after=True, force=True)
    page.get_by_role("option", name="J4").click(timeout=120_000, no_wait_after=True, force=True)
    end = time.monotonic() + 60.0
    while time.monotonic() < end and not all("J4" in t for t in joint_titles()):
        time.sleep(0.25)
    titles = joint_titles()
    assert len(titles) == 2 and all("J4" in t for t in titles), titles
    _wait_drawn(page, api, "after choosing J4")
    page.evaluate("""() => { const c = Object.values(window.__viserTestpoints.uplots).map(v => v.chart)
        .find(c => (c.root.querySelector('.u-title') || {}).textContent.includes('joint J4'));
        c && c.root.scrollIntoView({block: 'center'}); }""")  # the chart may be rebuilt meanwhile: no locator
    time.sleep(1.0)
    screenshot(page, SHOTS / "plots.png")
    assert not errors, errors
