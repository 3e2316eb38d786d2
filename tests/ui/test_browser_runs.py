"""Finished runs on the page: a run ends and stays in the Runs tab with its metrics; pin it as A, change alpha,
reset, and read the A/B table with both runs' transmission (Debian's Chromium driven by Playwright).

The first test builds the Runs panel on a bare viser server (no browser). The
browser tests are skipped when ``/usr/bin/chromium`` or playwright is missing,
unless ``PETC_REQUIRE_BROWSER=1``. The screenshot ``out/e2e/ab.png`` is for a
person to look at.
"""

from __future__ import annotations

import logging
import math
import re
import time
from pathlib import Path

import httpx
import pytest

from server.schema import load_preset

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"


def test_the_runs_panel_lists_pins_downloads_and_compares_without_a_browser(live_session, wait_for):
    import viser

    from ui.panels.base import PanelContext
    from ui.panels.runs import LATEST, RunsPanel

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        s = live_session(load_preset("iiwa14_hold", ["simulation.duration=0.1"]), speed=math.inf)
        ctx = PanelContext(srv, s, log=logging.getLogger("tests.ui.runs"))
        sent: list[tuple[str, bytes]] = []
        ctx.send = lambda name, data, client: sent.append((name, data))  # type: ignore[method-assign]
        side = srv.gui.add_panel()
        panel = RunsPanel(ctx, side)
        panel.setup(srv.gui, s.snapshot())
        panel.update(s.snapshot())
        assert "No finished run yet" in panel.list_md.content and panel.pin_selected() is None
        s.start()
        wait_for(lambda: s.runs.list(), what="the run kept")
        panel.update(s.snapshot())
        assert "| 0 | iiwa14_hold |" in panel.list_md.content
        assert panel.select.options == (LATEST, "run 0") and not panel.compare_md.visible
        assert panel.pin_selected() == 0 and panel.compare_md.visible and not panel.unpin_btn.disabled
        assert "**0 (A)**" in panel.list_md.content and "B is A itself" in panel.compare_md.content
        assert panel.download_selected() == "iiwa14_hold_run0.npz" and sent[0][1][:2] == b"PK"
        panel.unpin()
        assert not panel.compare_md.visible and panel.unpin_btn.disabled
        panel.teardown()
        side.remove()
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def dashboard(serve_page):
    s = serve_page(load_preset("iiwa14_hold", ["simulation.duration=1"]), rerun=False, speed=math.inf)
    return s.page, s.urls, s.server, s.errors


def _api(urls):
    return httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)


_SLOW_MS = 120_000  # a shared, loaded machine renders the page in software: generous timeouts


def _runs_tab(page):
    tab = page.get_by_role("tab", name="Runs")
    tab.wait_for(timeout=_SLOW_MS)
    if tab.get_attribute("aria-selected") != "true":
        tab.click(timeout=_SLOW_MS)


def _pct(v: float) -> str:
    """A transmission as the table prints it (4 significant digits)."""
    return f"{v:.4g}"


def test_a_run_ends_and_stays_in_the_run_list_with_its_metrics(dashboard, wait_for):
    page, urls, server, errors = dashboard
    api = _api(urls)
    wait_for(lambda: api.get("/api/runs").json()["runs"], timeout=120.0, what="the 1 s run to end and be kept")
    state = api.get("/api/state").json()
    assert state["done"] and state["paused"] and state["run_id"] == 0  # it holds
    (run,) = api.get("/api/runs").json()["runs"]
    assert run["metrics"]["samples"] == state["metrics"]["samples"] > 0
    _runs_tab(page)
    tx = run["metrics"]["transmission_pct"]
    row = page.locator("tr").filter(has_text=re.compile(r"iiwa14_hold.*simulation\.duration"))
    row.first.wait_for(timeout=_SLOW_MS)
    assert f"{tx:.3g}"[:3] in row.first.inner_text()
    time.sleep(1.0)
    assert api.get("/api/state").json()["run_id"] == 0, "the run holds: no restart"
    assert not errors, errors


def test_pin_a_change_alpha_reset_and_read_the_ab_table(dashboard, wait_for, screenshot):
    page, urls, server, errors = dashboard
    api = _api(urls)
    _runs_tab(page)
    page.get_by_role("button", name="Pin as A").click(timeout=_SLOW_MS)
    wait_for(lambda: api.get("/api/pin").json()["pinned"], timeout=120.0, what="run 0 pinned as A")
    assert api.get("/api/pin").json()["pinned"]["run_id"] == 0
    alpha = api.get("/api/params").json()["trigger"]["alpha"]
    assert api.patch("/api/params", json={"trigger": {"alpha": alpha * 10}}).status_code == 200
    assert api.post("/api/reset").status_code == 200
    wait_for(lambda: len(api.get("/api/runs").json()["runs"]) == 2, timeout=120.0, what="B to end and be kept")
    table = api.get("/api/compare").json()
    assert table["a"]["run_id"] == 0 and table["b"]["run_id"] == 1
    tx = next(r for r in table["rows"] if r["metric"] == "transmission_pct")
    assert tx["b"] < tx["a"], "ten times alpha transmits less (eq:petc_mechanism)"
    row = page.locator("tr").filter(has_text="transmission [%]").first
    wait_for(lambda: _pct(tx["b"]) in row.inner_text(), timeout=120.0, what="B's transmission in the page's table")
    text = row.inner_text()
    assert _pct(tx["a"]) in text and _pct(tx["b"]) in text
    assert "B: run 1" in page.locator("body").inner_text()
    # The scene: A's ghost, posed at A's posture at B's sim time (B ended: A's at the same instant).
    arm = server._ui.panels.scene.arm
    wait_for(lambda: arm._last_qa is not None, timeout=30.0, what="A's ghost drawn")
    assert all(b.handle.visible for b in arm._pin_batches)
    _close_notifications(page)
    # The plots: A's traces beside B's, in the charts' legends as the browser shows them.
    page.get_by_role("tab", name="Plots").click(timeout=_SLOW_MS)
    legend = page.locator(".u-legend").filter(has_text="A ||e|| [deg]").first
    legend.wait_for(timeout=_SLOW_MS)
    page.locator(".u-legend").filter(has_text="A ||u|| [N m]").first.wait_for(timeout=_SLOW_MS)
    time.sleep(0.5)
    screenshot(page, SHOTS / "ab_plots.png")
    # Unpinned: A's traces and ghost go.
    assert api.delete("/api/pin").status_code == 200
    wait_for(
        lambda: page.locator(".u-legend").filter(has_text="A ||e|| [deg]").count() == 0, timeout=60.0, what="A's traces gone"
    )
    wait_for(lambda: arm._last_qa is None, timeout=30.0, what="A's ghost hidden")
    # A ghost apart from the arm: B starts 0.5 rad off instead of 0.1; paused mid-run, A's ghost is A's own
    # posture at B's sim time, and the table compares A with B so far.
    assert api.post("/api/runs/1/pin").status_code == 200
    assert api.patch("/api/params", json={"initial": {"offset": 0.5}}).status_code == 200
    assert api.put("/api/speed", json={"speed": 0.25}).status_code == 200
    assert api.post("/api/reset").status_code == 200
    wait_for(lambda: (st := api.get("/api/state").json())["run_id"] == 2 and st["t"] >= 0.3, timeout=120.0, what="B at t = 0.3 s")
    assert api.post("/api/pause").status_code == 200
    snap = server.session.snapshot()
    rec_a = server.session.pinned_record()
    t_b = snap.record.arrays["t"][snap.n_samples - 1]
    i = int((rec_a.arrays["t"][: rec_a.n_samples] <= t_b + 1e-12).sum()) - 1
    wait_for(
        lambda: arm._last_qa is not None and (arm._last_qa == rec_a.arrays["q"][i]).all(),
        timeout=30.0,
        what="A's ghost at B's time",
    )
    assert abs(arm._last_qa - snap.q).max() > 0.2, "A's ghost stands apart from B's arm"
    _runs_tab(page)
    wait_for(
        lambda: "B: run 2" in page.locator("body").inner_text() and "running" in page.locator("body").inner_text(),
        timeout=60.0,
        what="the table against the running B",
    )
    _close_notifications(page)
    time.sleep(1.0)  # the notifications' exit transition
    screenshot(page, SHOTS / "ab.png")
    assert (SHOTS / "ab.png").stat().st_size > 20_000
    assert not errors, errors


def _close_notifications(page) -> None:
    """Close the page's notifications (headless Chromium's "Software WebGL rendering detected" covers the scene)."""
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
