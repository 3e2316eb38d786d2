"""``petc serve --classroom`` with two real pages (two browser profiles) and the instructor's view, in Chromium.

A slider change in one page leaves the other's settings and run untouched; a
reload of the second page returns to its own session (same code, sim time
not reset, running again); an instructor broadcast reaches both; a locked
field cannot be changed from a student's page nor through the student's REST
token. The second student pauses, closes the browser and returns with the
ticket: the run is still paused. The instructor follows the first student's
session on the instructor's own page (its arm and numbers), then ends all:
both students' pages say so and show the join panel again.
Screenshots: ``out/e2e/classroom.png`` (a student's page),
``out/e2e/instructor.png`` (the table, following a session) and ``out/e2e/classroom_ended.png``.
"""

from __future__ import annotations

import math
import re
import threading
import time

import httpx
import pytest

from server.schema import load_preset
from ui.app import DashboardServer, ServeConfig, free_port_block

from .test_browser import SHOTS

_SLOW_MS = 120_000


@pytest.fixture(scope="module")
def classroom(new_page, tmp_path_factory):
    base = free_port_block(4)
    cfg = ServeConfig(
        port=base,
        api_port=base + 1,
        presets_dir=tmp_path_factory.mktemp("user"),
        classroom=True,
        max_sessions=5,
        speed=1.0,
        rerun=False,
    )
    server = DashboardServer(load_preset("fr3_paper_h1", ["simulation.duration=300"]), cfg)
    urls = server.start()
    try:
        yield server, urls, new_page  # each page in a browser context of its own: its own localStorage, another student
    finally:
        server.stop()


def _start(page):
    page.get_by_role("button", name="Start my session").click(timeout=_SLOW_MS)
    header = page.get_by_text(re.compile(r"Session [A-Z0-9]{6}")).first
    header.wait_for(timeout=_SLOW_MS)
    return re.search(r"Session ([A-Z0-9]{6})", header.inner_text(timeout=_SLOW_MS)).group(1)


def _slider(page, label: str):
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}(\s*\[.*\])?(\s*⟲)?\s*$")).first
    lab.wait_for(timeout=_SLOW_MS)
    return lab.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]").locator("[role=slider]").first


def _scene_text(page, name: str) -> str | None:
    """The text of the scene's label ``name`` in ``page`` (viser's scene tree), or None without that node."""
    return page.evaluate(
        """(name) => { const t = window.__viserSceneTree; const n = t && t.getState()[name];
            return n ? String(n.message.props.text) : null; }""",
        name,
    )


def _close_notifications(page) -> None:
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")


def test_two_students_a_reload_a_broadcast_a_lock_a_pause_kept_a_follow_and_end_all(classroom, wait_for, screenshot):
    from playwright.sync_api import expect  # (the module is collected without playwright; the fixture skips)

    server, urls, open_page = classroom
    c = server.classroom
    api = httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)
    teacher = {"Authorization": f"Bearer {c.instructor_token}"}
    p1, p2 = open_page(urls["dashboard"]), open_page(urls["dashboard"])
    code1, code2 = _start(p1), _start(p2)
    assert code1 != code2 and {s.code for s in c.seats()} == {code1, code2}
    s1, s2 = c.seat(code1).session, c.seat(code2).session
    wait_for(lambda: s2.snapshot().t > 0.5, timeout=60.0, what="the second student's run going")
    alpha2 = s2.snapshot().configured.trigger.alpha
    # A slider change in page 1: session 1 only.
    slider = _slider(p1, "alpha")
    slider.focus()
    slider.press("ArrowRight", timeout=_SLOW_MS)
    wait_for(lambda: s1.snapshot().configured.trigger.alpha != alpha2, timeout=60.0, what="alpha changed in session 1")
    assert s2.snapshot().configured.trigger.alpha == alpha2 and s2.snapshot().run_id == 0
    # A reload of page 2: back to session 2, its run not reset.
    t_before = s2.snapshot().t
    p2.reload()
    header = p2.get_by_text(re.compile(r"Session [A-Z0-9]{6}")).first
    header.wait_for(timeout=_SLOW_MS)
    assert f"Session {code2}" in header.inner_text(timeout=_SLOW_MS)
    assert s2.snapshot().run_id == 0 and s2.snapshot().t >= t_before
    assert len(c.seats()) == 2
    wait_for(lambda: not s2.snapshot().paused, timeout=30.0, what="the reloaded run going again (paused by the leaving only)")
    # The instructor broadcasts one setting: both sessions take it.
    r = api.post("/api/sessions/broadcast", json={"params": {"trigger": {"beta0": 0.03}}}, headers=teacher)
    assert r.status_code == 200, r.text
    assert s1.snapshot().configured.trigger.beta0 == s2.snapshot().configured.trigger.beta0 == 0.03
    # A lock: the student's page shows alpha disabled, and the student's token is refused.
    assert api.put("/api/sessions/locks", json={"paths": ["trigger.alpha"]}, headers=teacher).status_code == 200
    wait_for(lambda: _slider(p1, "alpha").get_attribute("data-disabled") == "true", timeout=60.0, what="alpha disabled")
    before = s1.snapshot().configured.trigger.alpha
    _slider(p1, "alpha").press("ArrowRight", timeout=_SLOW_MS)
    time.sleep(1.0)
    assert s1.snapshot().configured.trigger.alpha == before
    seat1 = c.seat(code1)
    r = api.patch(
        f"/api/sessions/{code1}/params", json={"trigger": {"alpha": 0.02}}, headers={"Authorization": f"Bearer {seat1.token}"}
    )
    assert r.status_code == 403 and "locked by the instructor" in r.json()["detail"]["message"]
    _close_notifications(p1)
    time.sleep(1.0)
    screenshot(p1, SHOTS / "classroom.png")
    # The second student pauses, closes the browser, and returns with the ticket: still paused.
    p2.get_by_role("button", name="Pause").click(timeout=_SLOW_MS)
    expect(p2.get_by_role("button", name="Resume")).to_be_visible(timeout=_SLOW_MS)
    assert s2.snapshot().paused
    ticket2, seat2 = c.seat(code2).ticket, c.seat(code2)
    p2.context.close()
    wait_for(lambda: seat2.clients == 0, timeout=60.0, what="the second browser gone")
    t_paused = s2.snapshot().t
    p2 = open_page(f"{urls['dashboard']}?session={ticket2}")
    p2.get_by_text(f"Session {code2}").first.wait_for(timeout=_SLOW_MS)
    expect(p2.get_by_role("button", name="Resume")).to_be_visible(timeout=_SLOW_MS)
    assert seat2.clients == 1 and s2.snapshot().paused and s2.snapshot().t == t_paused
    # The instructor's page: the table of both sessions.
    pi = open_page(urls["instructor"])
    row = pi.locator("tr").filter(has_text=code1).first
    try:
        row.wait_for(timeout=_SLOW_MS)
    except Exception:
        screenshot(pi, SHOTS / "instructor_failed.png")
        raise
    assert pi.locator("tr").filter(has_text=code2).count() == 1
    assert "trigger.beta0 = 0.03" in row.inner_text()  # the last change: the broadcast
    # Follow the first session: its arm and numbers on the instructor's own page.
    follow = pi.locator("label").filter(has_text=re.compile(r"^follow$")).first
    follow.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]").locator("input").first.click(
        timeout=_SLOW_MS, force=True
    )
    pi.get_by_role("option", name=code1).click(timeout=_SLOW_MS, force=True)
    pi.get_by_text(f"Following {code1}").first.wait_for(timeout=_SLOW_MS)
    wait_for(lambda: (_scene_text(pi, "/petc/events") or "").count("events") == 1, timeout=60.0, what="the followed arm's label")

    def events_drawn() -> int:
        return int(re.search(r"events ([\d,]+)", _scene_text(pi, "/petc/events")).group(1).replace(",", ""))

    assert 0 < events_drawn() <= s1.snapshot().events  # seat 1's run, drawn as it goes
    s1.pause()  # (the test's runs are 300 s: on a loaded machine the run may have ended already)
    wait_for(lambda: events_drawn() == s1.snapshot().events, timeout=30.0, what="the followed run's last events drawn")
    expect(pi.get_by_role("tab", name="Plots")).to_have_count(1)  # its charts, beside the table
    # ... drawn by the pages' shared refresh thread: no dashboard's thread, no instructor's thread
    assert not [t.name for t in threading.enumerate() if t.name in ("petc-dashboard", "petc-instructor")]
    _close_notifications(pi)
    time.sleep(1.5)
    screenshot(pi, SHOTS / "instructor.png")
    # End all: both students' pages say the instructor ended their session, and show the join panel again.
    pi.get_by_role("button", name="End all sessions").click(timeout=_SLOW_MS)
    for page, code in ((p1, code1), (p2, code2)):
        page.get_by_text(re.compile(rf"Session {code} has ended: the instructor ended it")).first.wait_for(timeout=_SLOW_MS)
        expect(page.get_by_role("button", name="Start my session")).to_be_visible(timeout=_SLOW_MS)
        expect(page.get_by_role("button", name="Pause")).to_have_count(0)
        expect(page.get_by_role("button", name="Resume")).to_have_count(0)
    assert c.seats() == []
    wait_for(lambda: _scene_text(pi, "/petc/events") is None, timeout=30.0, what="the instructor's page letting go of it")
    expect(pi.get_by_text(f"Following {code1}")).to_have_count(0)
    _close_notifications(p1)
    time.sleep(1.0)
    screenshot(p1, SHOTS / "classroom_ended.png")
    assert math.isfinite(s1.snapshot().t)
