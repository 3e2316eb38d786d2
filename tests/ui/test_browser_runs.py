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


def test_the_ab_table_lists_the_differing_settings_and_each_joints_rmse_as_tables_that_do_not_wrap_numbers():
    from server.studies.compare import compare_metrics
    from ui.panels.runs import compare_markdown, setting_text

    rows = compare_metrics(
        {"transmission_pct": 4.0, "rmse_q_deg": [0.1, 0.3]}, {"transmission_pct": 3.0, "rmse_q_deg": [0.2, 0.25]}
    )
    diff = [{"path": "trigger.alpha", "a": 0.0029, "b": 0.0290001}, {"path": "controller.K", "a": [1.0] * 7, "b": [2.0] * 7}]
    table = {
        "a": {"run_id": 1, "preset": "p", "settings": {}},
        "b": {"run_id": 2, "preset": "p", "which": "running"},
        "same_run": False,
        "settings_diff": diff,
        "rows": rows,
    }
    md = compare_markdown(table)
    assert md.startswith("**A**: run 1 (p)  \n**B**: run 2 (p, running)") and "**2 settings differ**" in md
    assert '<td style="padding: 2px 3px 2px 7px">trigger.alpha</td>' in md and ">0.0290001</td>" in md  # 6 digits
    assert ">a&lt;b</td>" in compare_markdown({**table, "settings_diff": [{"path": "a<b", "a": 1, "b": 2}]})  # escaped
    assert ">[2, 2, 2, 2, 2, 2, 2]</td>" in md
    # Each joint's RMSE, the numbers right-aligned in cells that never wrap.
    nowrap = '<td style="padding: 2px 3px 2px 7px; text-align: right; white-space: nowrap">'
    assert "RMSE of q, J2 [deg]</td>" + nowrap + "0.3</td>" + nowrap + "0.25</td>" in md
    assert "\n\n" not in md.split("<table", 1)[1].split("</table>")[0]  # one HTML block (a blank line would end it)
    assert setting_text(list(range(20))).endswith("… (20 values)]") and setting_text(None) == "–"
    # Many differences: the first twelve, and how many more; a dropped record: unknown; the same settings: said.
    many = compare_markdown({**table, "settings_diff": [{"path": f"x.p{i}", "a": 1, "b": 2} for i in range(15)]})
    assert "**15 settings differ**" in many and "(+3 more in GET /api/compare)" in many and "x.p12" not in many
    assert "not known" in compare_markdown({**table, "settings_diff": None})
    assert "**Same settings**" in compare_markdown({**table, "settings_diff": []})
    assert "differ" not in compare_markdown({**table, "same_run": True, "settings_diff": []})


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


_LAYOUT_JS = """() => {
  const lineH = 18;  // px: a line of the tables' 12 px text
  const heads = t => [...t.querySelectorAll('th')].map(h => h.textContent);
  return [...document.querySelectorAll('table')]
    .filter(t => t.offsetParent !== null && (heads(t).includes('B − A') || heads(t)[0] === 'setting'))
    .map(t => {
      const cells = [...t.querySelectorAll('td, th')];
      return {
        head: heads(t),
        right: t.getBoundingClientRect().right,
        parentRight: t.parentElement.getBoundingClientRect().right,
        overflowing: cells.filter(c => c.scrollWidth > c.clientWidth + 1).map(c => c.textContent),
        tall: cells.filter(c => c.getBoundingClientRect().height > 3 * lineH + 6).map(c => c.textContent),
        rows: [...t.querySelectorAll('tbody tr')].map(r => [...r.children].map(c => c.textContent)),
      };
    });
}"""


def test_the_ab_table_shows_the_differing_settings_and_each_joints_rmse_at_1440_px(dashboard, wait_for, screenshot):
    """A past T (each joint's RMSE), B with alpha and rho changed: the page lists the two settings with A's and
    B's values, and every joint's RMSE, in tables that fit the side panel (no cell overflows its box, none taller
    than three lines). Screenshots: ``out/e2e/ab_table.png`` and ``/tmp/ab_after.png``."""
    page, urls, server, errors = dashboard
    api = _api(urls)
    assert api.delete("/api/pin").status_code == 200
    assert api.put("/api/speed", json={"speed": None}).status_code == 200
    p = api.get("/api/params").json()
    alpha, rho = p["trigger"]["alpha"], p["controller"]["rho"]
    T = p["controller"]["T"]
    body = {"simulation": {"duration": T + 0.5}, "initial": {"offset": 0.1}}
    assert api.patch("/api/params", json=body).status_code == 200

    def run_to_its_end() -> int:
        """Reset, run the new run to its end and wait until it is kept; returns its id."""
        run_id = api.get("/api/state").json()["run_id"] + 1
        assert api.post("/api/reset").status_code == 200
        assert api.post("/api/resume").status_code == 200
        wait_for(
            lambda: any(r["run_id"] == run_id and r["ended"] == "end" for r in api.get("/api/runs").json()["runs"]),
            timeout=300.0,
            what=f"run {run_id} past T, kept",
        )
        return run_id

    a_id = run_to_its_end()
    assert api.post(f"/api/runs/{a_id}/pin").status_code == 200
    body = {"trigger": {"alpha": 3 * alpha}, "controller": {"rho": 2 * rho}}
    assert api.patch("/api/params", json=body).status_code == 200
    run_to_its_end()
    table = api.get("/api/compare").json()
    assert table["settings_diff"] == [
        {"path": "controller.rho", "a": rho, "b": 2 * rho},
        {"path": "trigger.alpha", "a": alpha, "b": 3 * alpha},
    ]
    n_joints = len(api.get("/api/runs").json()["runs"][-1]["metrics"]["rmse_q_deg"])
    _runs_tab(page)
    _close_notifications(page)
    wait_for(lambda: "2 settings differ" in page.locator("body").inner_text(), timeout=60.0, what="the settings in the page")
    time.sleep(1.0)  # the notifications' exit transition, the last refresh
    tables = wait_for(lambda: len(t := page.evaluate(_LAYOUT_JS)) == 2 and t, timeout=30.0, what="the two A/B tables")
    settings, metrics = tables
    assert settings["head"] == ["setting", "A", "B"]
    assert [r[0] for r in settings["rows"]] == ["controller.rho", "trigger.alpha"]
    assert settings["rows"][1][1:] == [f"{alpha:.6g}", f"{3 * alpha:.6g}"]
    joints = {r[0]: r for r in metrics["rows"] if r[0].startswith("RMSE of q, J")}
    assert list(joints) == [f"RMSE of q, J{i + 1} [deg]" for i in range(n_joints)]
    want = next(r for r in table["rows"] if r["metric"] == "rmse_q_deg_j1")
    assert joints["RMSE of q, J1 [deg]"][1] == f"{want['a']:.4g}" and want["a"] > 0
    for t in tables:
        assert not t["overflowing"], t["overflowing"]  # no number runs into the next
        assert not t["tall"], t["tall"]  # no cell over three lines
        assert t["right"] <= t["parentRight"] + 1, (t["right"], t["parentRight"])  # inside the side panel
    screenshot(page, SHOTS / "ab_table.png")
    screenshot(page, Path("/tmp/ab_after.png"))
    assert not errors, errors
