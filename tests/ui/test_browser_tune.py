"""The Tune tab: tick the fields, start a study, watch its front drawn, load a point into the live arm with the
replaced run pinned as A (Debian's Chromium driven by Playwright); and the tab's refusals, without a browser.

The browser test is skipped when ``/usr/bin/chromium`` or playwright is missing,
unless ``PETC_REQUIRE_BROWSER=1``. The screenshot ``out/e2e/tune.png`` is for a
person to look at.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import httpx

from server.schema import load_preset

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"
_SLOW_MS = 120_000


def test_the_tune_tab_refuses_bad_choices_and_starts_nothing(live_session, tmp_path) -> None:
    import viser

    from server.studies.tune import TuneJob
    from ui.panels.base import PanelContext
    from ui.panels.tune import TunePanel

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        s = live_session(load_preset("fr3_paper_h1", ["simulation.duration=5"]), speed=math.inf)
        ctx = PanelContext(srv, s, log=logging.getLogger("tests.ui.tune"))
        side = srv.gui.add_panel()
        ctx.error_md = srv.gui.add_markdown("", visible=False)
        job = TuneJob(tmp_path / "tune", jobs=1, nice=0)
        panel = TunePanel(ctx, side, job)
        panel.setup(srv.gui, s.snapshot())
        panel.update(s.snapshot())
        assert panel.status_md.content == "_No study yet._" and panel.load_btn.disabled
        for box in panel.field_boxes.values():
            box.value = False
        assert not panel.start() and "no field is ticked" in ctx.error_text
        panel.field_boxes["trigger.alpha"].value = True
        panel.trials.value = 1
        assert not panel.start() and "trials = 1: allowed: a whole number in [2, 5000]" in ctx.error_text
        assert not job.running and not (tmp_path / "tune").exists()
        assert panel.load_selected() is None  # no point yet: said, nothing loaded
        panel.teardown()
        side.remove()
    finally:
        srv.stop()


def test_start_a_study_watch_the_front_and_load_a_point_as_b_against_a(serve_page, wait_for, tmp_path) -> None:
    from playwright.sync_api import expect

    # No loop: the run holds at its end, so the run the load replaces is the one read before it. The study's
    # trials run the configured preset for its duration: 5 s (past T = 4 s, after which the objectives are
    # measured; tests/studies and tests/live/test_api_tune use 5 s too) costs a quarter of the 20 s it was.
    # The live run ends before the study does, as the 20 s one did.
    served = serve_page(load_preset("fr3_paper_h1", ["simulation.duration=5"]), rerun=False, tune_dir=tmp_path / "tune")
    page = served.page
    api = httpx.Client(base_url=served.urls["api"].rsplit("/api", 1)[0], timeout=10.0)
    tab = page.get_by_role("tab", name="Tune")
    tab.wait_for(timeout=_SLOW_MS)
    tab.click(timeout=_SLOW_MS)
    page.get_by_text("Fields searched").click(timeout=_SLOW_MS)  # open the folder
    panel = served.server._ui.tune
    for label in ("beta0", "K (one scale of all joints)", "rho", "omega", "gamma1", "gamma2"):
        # viser's checkbox shows the server's value: a click changes it after the round trip, which Playwright's
        # uncheck() does not wait for (it reads the box at once and, on a loaded machine, finds it still ticked)
        box = page.get_by_label(label, exact=True)
        box.click(timeout=_SLOW_MS)
        expect(box).not_to_be_checked(timeout=_SLOW_MS)
    wait_for(lambda: sum(b.value for b in panel.field_boxes.values()) == 2, timeout=30.0, what="two fields ticked")
    trials = page.get_by_label("trials", exact=True)
    trials.fill("10")
    trials.press("Enter")
    wait_for(lambda: panel.trials.value == 10, timeout=30.0, what="the trials box read")
    page.get_by_role("button", name="Start study").click(timeout=_SLOW_MS)
    st = wait_for(lambda: (s := api.get("/api/tune").json())["state"] == "running" and s, timeout=60.0, what="the study started")
    assert st["fields"] == ["trigger.h", "trigger.alpha"] and st["total"] == 10  # in the schema's order
    st = wait_for(lambda: (s := api.get("/api/tune").json())["state"] == "done" and s, timeout=240.0, what="the study done")
    assert st["front"], st
    wait_for(lambda: "Done" in page.locator("body").inner_text(), timeout=60.0, what="Done on the page")
    assert panel.image.visible and panel.image.image.shape[2] == 3
    # the front's points, sorted along transmission, in the dropdown; choose the last (lowest RMSE) and load it
    wait_for(lambda: not panel.load_btn.disabled, timeout=30.0, what="the Load button enabled")
    options = list(panel.point.options)
    assert len(options) == len(st["front"]) and options[0].startswith(f"#{st['front'][0]['number']} ")
    wait_for(lambda: served.server.session.snapshot().n_samples > 0, what="the live run has samples")
    before = served.server.session.snapshot().run_id
    panel.point.value = options[-1]
    page.get_by_role("button", name="Load point (pins this run as A)").click(timeout=_SLOW_MS)
    chosen = st["front"][-1]
    wait_for(lambda: api.get("/api/pin").json()["pinned"], timeout=60.0, what="the replaced run pinned as A")
    assert api.get("/api/pin").json()["pinned"]["run_id"] == before
    params = api.get("/api/params").json()
    assert params["name"] == f"fr3_paper_h1_t{chosen['number']}"
    assert params["trigger"]["alpha"] == chosen["settings"]["trigger.alpha"]
    # the Runs tab shows A (the replaced run) against B (the loaded point)
    page.get_by_role("tab", name="Runs").click(timeout=_SLOW_MS)
    wait_for(lambda: f"A: run {before}" in page.locator("body").inner_text().replace("**", ""), timeout=60.0, what="A/B table")
    page.get_by_role("tab", name="Tune").click(timeout=_SLOW_MS)
    served.close_notifications()
    time.sleep(1.0)
    served.screenshot("tune")
    assert not served.errors, served.errors
