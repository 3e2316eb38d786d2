"""The health verdict in a real browser: the Run panel and the label over the arm (Debian's Chromium, Playwright).

The paper's iiwa case is green before T and amber after it, its one thin
margin named: the trigger at its floor (events one period h = 2 dt apart,
``trigger.h``); at h = 1 ms (5x the paper's 0.2 ms) the verdict turns red within 2 s of
simulated time and names h as the likely cause. The label over the arm
gives the Metrics tab's transmission (events over base samples) and keeps
it while paused. Screenshot: ``out/e2e/verdict.png``.

Skipped when ``/usr/bin/chromium`` or playwright is missing, unless
``PETC_REQUIRE_BROWSER=1``, which turns the skip into a failure.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest

from server.schema import load_preset
from ui.app import DashboardServer
from ui.panels._format import fmt
from ui.panels.run import verdict_dot

SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"


@pytest.fixture(scope="module")
def dashboard(serve_page):
    s = serve_page(load_preset("iiwa14_paper"))
    return s.page, s.urls, s.server, s.errors


def _api(urls) -> httpx.Client:
    return httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)


_VERDICT = re.compile(r"^● (healthy|amber|red):.*(\n(also|likely cause):.*)*", re.M)
# The dot's colour (ui.panels.run.verdict_dot).
_COLOURS = {"healthy": "rgb(47, 158, 68)", "amber": "rgb(240, 140, 0)", "red": "rgb(224, 49, 49)"}


def _dot_colour(page) -> str:
    """The computed colour of the verdict's dot in the page."""
    return page.evaluate(
        "() => { const s = [...document.querySelectorAll('span')].find(e => e.textContent === '●');"
        " return s ? getComputedStyle(s).color : ''; }"
    )


def _verdict(page) -> str:
    """The Run panel's verdict, as the page shows it ("" before it shows); read at once, no waiting on an element."""
    m = _VERDICT.search(page.evaluate("() => document.body.innerText"))
    return m.group(0) if m else ""


def _label(server: DashboardServer) -> str:
    """The label over the arm, as sent to the browser (viser draws it in the 3D canvas, not as page text)."""
    arm = server._ui.panels.scene.arm if server._ui is not None else None
    return arm._label.text if arm is not None else ""


def _close_notifications(page) -> None:
    """Close the page's notifications (headless Chromium's "Software WebGL rendering detected" covers the label)."""
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")


def test_the_papers_default_is_green_before_T_and_amber_at_its_floor_after(dashboard, wait_for):
    page, urls, server, errors = dashboard
    api = _api(urls)
    page.wait_for_selector("canvas", timeout=60_000)
    try:
        page.locator(".mantine-Notification-closeButton").first.wait_for(timeout=10_000)
    except Exception:  # no notification (a browser with a GPU)
        pass
    _close_notifications(page)
    # Held before T (a loaded machine may load the page after T of the first run at 1x): a new run, paused,
    # stepped 1 s.
    assert api.post("/api/pause").status_code == 200
    assert api.post("/api/reset").status_code == 200
    wait_for(lambda: (st := api.get("/api/state").json())["run_id"] == 1 and st["t"] == 0.0, 60.0, "the new run, held")
    assert api.post("/api/step", params={"periods": 5000}).status_code == 200
    wait_for(lambda: api.get("/api/state").json()["t"] >= 0.99, 60.0, "t = 1 s")
    wait_for(lambda: _verdict(page).startswith("● healthy"), 60.0, "a green verdict", 0.1)
    assert _dot_colour(page) == _COLOURS["healthy"]
    assert api.put("/api/speed", json={"speed": None}).status_code == 200  # as fast as possible, to t = 6 s
    assert api.post("/api/resume").status_code == 200
    # Past T = 4 s and one chattering window after it: amber, its one thin margin the trigger at its floor
    # (no chattering, no breach), on the page and for the session.
    wait_for(lambda: api.get("/api/state").json()["t"] >= 6.0, 60.0, "t >= 6 s")
    assert api.post("/api/pause").status_code == 200
    v = server.session.health()
    assert v.level == "amber" and [f.kind for f in v.findings if f.level != "info"] == ["floor"], v.headline()
    wait_for(lambda: _verdict(page).startswith("● amber: trigger at its floor"), 10.0, "the verdict after the pause", 0.1)
    line = _verdict(page)
    assert "min inter-event time after T = h = 0.2 ms" in line and "trigger.h sets the floor" in line, line
    assert _dot_colour(page) == _COLOURS["amber"]
    wait_for(lambda: _label(server).startswith("AMBER: trigger at its floor · "), 10.0, "the verdict over the arm", 0.1)
    # The label's transmission is the Metrics tab's (events over base samples), and it holds while paused.
    # The metrics are cached for a quarter of a second: read them once they are the paused run's.
    st = wait_for(
        lambda: (st := api.get("/api/state").json())["metrics"]["sim_s"] == st["t"] and st, 10.0, "the paused run's metrics"
    )
    m = st["metrics"]
    want = f"{fmt(m['transmission_pct'], '%', 4)} of samples"
    wait_for(lambda: _label(server).endswith(want), 10.0, f"the label to read {want}", 0.1)
    time.sleep(1.0)
    assert _label(server).endswith(want), (_label(server), want)
    assert not errors, errors


@pytest.mark.alone  # a page the other worker's load delays by tens of seconds reads a later verdict (seen in CI)
def test_h_1ms_turns_the_verdict_red_within_2_s_of_sim_time(dashboard, wait_for, screenshot):
    page, urls, server, errors = dashboard
    api = _api(urls)
    run0 = server.session.snapshot().run_id
    assert api.patch("/api/params", json={"trigger": {"h": 0.001}}).status_code == 200
    # At 0.25x: 2 s of simulated time are 8 s of wall time, so a page refresh that a loaded machine (a
    # full suite, CI) delays by a second or two is not counted as the verdict's lateness.
    assert api.put("/api/speed", json={"speed": 0.25}).status_code == 200
    assert api.post("/api/reset").status_code == 200
    assert api.post("/api/resume").status_code == 200
    wait_for(lambda: api.get("/api/state").json()["in_force"]["trigger"]["h"] == 0.001, 30.0, "h = 1 ms in force")
    # The Run panel's line as the server sends it, against the simulated time (the page may show it a
    # little later on a loaded machine), then as the browser shows it.
    run_md = server._ui.panels.run.verdict_md
    t = wait_for(
        lambda: (
            (snap := server.session.snapshot()).run_id > run0
            and run_md.content.startswith(verdict_dot("red") + " **red**")
            and snap.t
        ),
        30.0,
        "a red verdict sent",
        0.01,
    )
    assert t <= 2.0, f"red only at t = {t:.2f} s"
    print(f"red sent at t = {t:.2f} s of simulated time")
    line = wait_for(lambda: (v := _verdict(page)).startswith("● red") and v, 30.0, "a red verdict on the page", 0.05)
    assert _dot_colour(page) == _COLOURS["red"]
    assert "barrier breaches" in line and "first at t = 0.021 s" in line, line
    assert "likely cause" in line and "h = 1 ms is 5x the paper's 0.2 ms" in line and "try h <= 0.5 ms" in line, line
    wait_for(
        lambda: _label(server).startswith("RED: ") and "barrier breaches ·" in _label(server),
        10.0,
        "the red verdict over the arm",
        0.1,
    )
    v = server.session.health()
    assert v.level == "red" and v.worst is not None and v.worst.kind == "breach"
    _close_notifications(page)
    time.sleep(1.0)  # the notification's exit transition
    screenshot(page, SHOTS / "verdict.png")
    assert (SHOTS / "verdict.png").stat().st_size > 20_000
    assert not errors, errors
