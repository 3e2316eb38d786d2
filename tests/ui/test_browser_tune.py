"""The Tune tab: tick the fields and set their ranges, an error cap, start a study, read its front point by point
(plotly: hovering shows the gains), load the point offered first into the live arm with the replaced run pinned
as A and see it ringed, read the trial table and the importances (Debian's Chromium driven by Playwright); and
the tab's refusals, without a browser.

The browser test is skipped when ``/usr/bin/chromium`` or playwright is missing,
unless ``PETC_REQUIRE_BROWSER=1``. The screenshot ``out/e2e/tune.png`` is for a
person to look at.
"""

from __future__ import annotations

import logging
import math
import re
import time
from pathlib import Path

import httpx

from server.schema import load_preset

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"
_SLOW_MS = 120_000


def _input_of(page, label: str):
    """The input of the GUI row whose label reads ``label`` (viser's text boxes carry no label of their own)."""
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}\s*$")).first
    lab.wait_for(timeout=_SLOW_MS)
    return lab.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]").locator("input:not([type=hidden])").first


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
        panel.trials.value = 10
        panel.range_boxes["trigger.alpha"].value = "0.01"
        assert not panel.start() and "trigger.alpha range = '0.01': allowed: two numbers 'lo, hi'" in ctx.error_text
        panel.range_boxes["trigger.alpha"].value = "0.01, 2"
        assert not panel.start() and "trigger.alpha: [0.01, 2] is outside the allowed range (0, 1)" in ctx.error_text
        panel.range_boxes["trigger.alpha"].value = "0.01, 0.5"
        panel.max_rmse.value = "lots"
        assert not panel.start() and "max_rmse 'lots': allowed: a number of degrees in (0, 180]" in ctx.error_text
        panel.max_rmse.value = "10x"
        panel.duration.value = 3.0
        assert not panel.start() and "duration = 3 s ends before T = 4 s" in ctx.error_text
        panel.duration.value = 5.0
        panel.noise_dq.value = 2.0
        assert not panel.start() and "noise simulation.noise.dq_std = 2.0: allowed: [0, 1] rad/s" in ctx.error_text
        assert not job.running and not (tmp_path / "tune").exists()
        assert panel.load_selected() is None  # no point yet: said, nothing loaded
        # another preset (dt 0.1 ms, other K, 6 s) moves the ranges and the run length the user left as they were
        assert panel.range_boxes["trigger.h"].value == "0.001, 1" and panel.duration.value == 5.0
        panel.range_boxes["trigger.alpha"].value = "0.02, 0.5"  # the user's own: kept
        s.load(load_preset("iiwa14_paper", ["simulation.duration=6"]))
        panel.update(s.snapshot())
        assert panel.range_boxes["trigger.h"].value == "0.0001, 1" and panel.duration.value == 6.0
        assert panel.range_boxes["controller.K"].value == "0.00125, 12.5"  # up to the schema's 1e5 over max K = 8000
        assert panel.range_boxes["trigger.alpha"].value == "0.02, 0.5"
        panel.teardown()
        side.remove()
    finally:
        srv.stop()


def test_start_a_study_watch_the_front_and_load_a_point_as_b_against_a(serve_page, wait_for, tmp_path) -> None:
    from playwright.sync_api import expect

    from ui.panels.tune import BROKEN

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
    for label, text in (("alpha range", "0.005, 0.9"), ("h range", "0.001, 0.02"), ("trials", "10"), ("max RMSE [deg]", "0.2")):
        box = _input_of(page, label)
        box.fill(text, timeout=_SLOW_MS)
        box.press("Enter")
    wait_for(lambda: panel.trials.value == 10 and panel.max_rmse.value == "0.2", timeout=30.0, what="the boxes read")
    wait_for(lambda: panel.range_boxes["trigger.h"].value == "0.001, 0.02", timeout=30.0, what="the h range read")
    page.get_by_role("button", name="Start study").click(timeout=_SLOW_MS)
    st = wait_for(lambda: (s := api.get("/api/tune").json())["state"] == "running" and s, timeout=60.0, what="the study started")
    assert st["fields"] == ["trigger.h", "trigger.alpha"] and st["total"] == 10  # in the schema's order
    h = next(d for d in st["space"] if d["path"] == "trigger.h")
    assert (h["lo"], h["hi"]) == (1, 20)  # the range typed, in whole multiples of dt = 1 ms
    st = wait_for(lambda: (s := api.get("/api/tune").json())["state"] == "done" and s, timeout=240.0, what="the study done")
    assert st["front"] and st["max_rmse"] == 0.2, st
    trials = api.get("/api/tune/trials").json()
    assert all(t["rmse"] <= 0.2 for t in trials if t["feasible"])
    body = page.locator("body")
    wait_for(lambda: "Done" in body.inner_text(), timeout=60.0, what="Done on the page")
    # beside the front: the cap, and the paper's point measured with noise against this noiseless study
    wait_for(lambda: "Error cap: max RMSE 0.2 deg" in body.inner_text(), timeout=30.0, what="the cap beside the front")
    assert "this study runs without noise" in body.inner_text()
    # the front as a plotly figure: hovering a point of the front shows its trial, objectives with units and gains
    plot = page.locator(".js-plotly-plot")
    plot.wait_for(timeout=_SLOW_MS)
    front_trace = plot.locator(".scatterlayer .trace").nth(2)  # infeasible, dominated, then the front
    front_trace.locator("path.point").first.hover(force=True, timeout=_SLOW_MS)
    hover = plot.locator(".hoverlayer .hovertext")
    hover.first.wait_for(timeout=30_000)
    text = hover.first.text_content() or ""
    assert f"#{st['front'][0]['number']}" in text and "%" in text and "deg" in text, text
    assert "alpha " in text and " ms (" in text, text
    # the front's points in the list, with units; the one offered first: the lowest transmission at or below the
    # starting point's RMSE
    wait_for(lambda: not panel.load_btn.disabled, timeout=30.0, what="the Load button enabled")
    options = list(panel.point.options)
    assert len(options) == len(st["front"]) and options[0].startswith(f"#{st['front'][0]['number']} ")
    assert all(" % · rmse " in o and o.endswith(" deg") for o in options)
    below = [p for p in st["front"] if p["rmse"] <= st["start"]["rmse"]]
    chosen = min(below, key=lambda p: p["transmission"])
    assert st["selected"] == chosen["number"] and panel.point.value.startswith(f"#{chosen['number']} ")
    wait_for(lambda: served.server.session.snapshot().n_samples > 0, what="the live run has samples")
    before = served.server.session.snapshot().run_id
    page.get_by_role("button", name="Load point (pins this run as A)").click(timeout=_SLOW_MS)
    wait_for(lambda: api.get("/api/pin").json()["pinned"], timeout=60.0, what="the replaced run pinned as A")
    assert api.get("/api/pin").json()["pinned"]["run_id"] == before
    params = api.get("/api/params").json()
    assert params["name"] == f"fr3_paper_h1_t{chosen['number']}"
    assert params["trigger"]["alpha"] == chosen["settings"]["trigger.alpha"]
    # the loaded point is ringed on the front
    wait_for(lambda: f"loaded: #{chosen['number']}" in (plot.text_content() or ""), timeout=60.0, what="the loaded point marked")
    # the trial table and the importances
    page.get_by_text("Trials", exact=True).click(timeout=_SLOW_MS)
    page.get_by_text("Parameter importances", exact=True).click(timeout=_SLOW_MS)
    table = page.locator("table").filter(has_text="verdict")
    table.wait_for(timeout=_SLOW_MS)
    cells = [r.locator("td").all_inner_texts() for r in table.locator("tbody tr").all()]
    assert len(cells) == len(trials) == 10
    front_ids = {p["number"] for p in st["front"]}
    for c in cells:  # each trial's verdict as the study has it: on the front, feasible, or over what it broke
        t = next(t for t in trials if f"#{t['number']}" == c[0])
        broken = "breaks " + ", ".join(BROKEN[v] for v in t["violated"])
        want = "front" if t["number"] in front_ids else "feasible" if t["feasible"] else broken
        assert c[3] == want and c[1] == f"{t['transmission']:.4g}", (c, t)
    assert [c[0] for c in cells][: len(front_ids)] == [f"#{p['number']}" for p in st["front"]]  # the front first
    if st["importances"]:
        assert "reaching the front" in body.inner_text()
    else:
        assert "after four feasible trials" in body.inner_text()
    # the Runs tab shows A (the replaced run) against B (the loaded point)
    page.get_by_role("tab", name="Runs").click(timeout=_SLOW_MS)
    wait_for(lambda: f"A: run {before}" in page.locator("body").inner_text().replace("**", ""), timeout=60.0, what="A/B table")
    page.get_by_role("tab", name="Tune").click(timeout=_SLOW_MS)
    plot.scroll_into_view_if_needed(timeout=_SLOW_MS)  # the picture: the front, the list and the note beside it
    served.close_notifications()
    time.sleep(1.0)
    served.screenshot("tune")
    assert not served.errors, served.errors
