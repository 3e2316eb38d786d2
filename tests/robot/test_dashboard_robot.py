"""``petc serve --robot fr3 --fci 127.0.0.1 --no-realtime`` against the libfranka peer, in Chromium.

The dashboard drives the peer's FR3 (franka-sim) instead of MuJoCo: the page
says plainly that a real arm is connected, then moving; Start moves the arm to
the initial posture and runs the law; the 3D arm draws the measured q; the
same settings simulated on MuJoCo are the run's twin, pinned as A; the page's
Stop button and ``POST /api/stop`` end the motion (the peer leaves its Move
mode), the page says stopped with the reason, the run is kept and its record
passes ``check_record``. On this loaded 2-core machine the peer runs well
below 1 kHz: the tests check behaviour, not the rate, and give the watchdog
and the stall check a loaded machine's slack (the safety rules' own tests are
``tests/robot/test_safety.py``).
"""

from __future__ import annotations

import io
import os
import time
import warnings
from pathlib import Path

import httpx
import numpy as np
import pytest

from server.engine.record import load_run
from server.engine.record_check import check_record
from server.schema import load_preset

from ..ui._page import SLOW_MS, click
from ..ui.conftest import CHROMIUM, _screenshot, launch_chromium, new_page  # noqa: F401 (the page's fixtures)

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"
OVERRIDES = ["simulation.duration=30", "initial.offset=0.05"]  # the law runs 30 s: time to look, and Stop finds it moving
SMALL = (960, 640)


@pytest.fixture(scope="module")
def chromium(tmp_path_factory):
    """Headless Chromium as ``tests/ui``'s, at the lowest CPU priority: on this 2-core machine its software rendering
    starved the peer (states seconds late) and the arm's loop; beside a real arm the browser is elsewhere."""
    wrapper = tmp_path_factory.mktemp("chromium") / "chromium"
    wrapper.write_text(f'#!/bin/sh\nexec nice -n 19 {CHROMIUM} "$@"\n')
    wrapper.chmod(0o755)
    yield from launch_chromium(str(wrapper))


@pytest.fixture
def robot_dashboard(peer, new_page, tmp_path):  # noqa: F811 (the imported fixture)
    """``petc serve --robot fr3 --fci <peer> --no-realtime`` (in this process, as ``serve_page`` does) and its page."""
    from server.robot import SafetyConfig
    from ui.app import DashboardServer, ServeConfig, free_port_block

    base = free_port_block(4)
    cfg = ServeConfig(
        port=base,
        api_port=base + 1,
        rerun=False,
        presets_dir=tmp_path / "user",
        tune_dir=tmp_path / "tune",
        robot="fr3",
        fci=peer.host,
        realtime=False,
        safety=SafetyConfig(overrun_s=0.1, stall_s=3.0),  # a loaded machine's slack (behaviour, not rate)
    )
    server = DashboardServer(load_preset("fr3_paper_h1", OVERRIDES), cfg)
    urls = server.start()
    errors: list[str] = []
    try:
        # A smaller page while the arm moves: Chromium's software WebGL costs the CPU by the pixel (1440 px for the picture).
        page = new_page(urls["dashboard"], viewport=SMALL, errors=errors)
        page.set_default_timeout(SLOW_MS)  # a loaded machine: evaluate and inner_text wait too
        api = httpx.Client(base_url=urls["api"].rsplit("/api", 1)[0], timeout=10.0)
        yield page, server, api, errors
    finally:
        server.stop()


def _banner(page, state: str):
    el = page.locator(f".petc-arm-banner[data-arm-state='{state}']")
    el.first.wait_for(timeout=SLOW_MS)
    return el.first


def _arm(api) -> dict:
    return api.get("/api/state").json()


LOAD_STOPS = ("communication_constraints_violation", "stall", "watchdog", "guard")
"""Stops a loaded machine causes (the peer or this process starved of the CPU for tens of cycles; the law, its commands
lost for tens of cycles, leaving the guard box), not the dashboard."""


def _until_moving(page, api, plant, wait_for, start, *, new_run: bool) -> dict:
    """``start()``, then wait until the law drives the arm and the page's banner says so; a stop the machine's load
    caused (:data:`LOAD_STOPS`) is cleared as the user would (the peer's error recovery, then Reset) and the run started
    again, once. ``new_run``: ``start`` begins a new run (Reset). Returns ``GET /api/state`` with the law running."""
    for attempt in range(2):
        before = _arm(api)["run_id"]
        start()
        fresh = new_run or attempt > 0

        def seen() -> dict | None:
            s = _arm(api)
            if fresh and s["run_id"] == before:
                return None
            if s["arm"]["state"] == "stopped":
                return s
            banner = page.locator(".petc-arm-banner").first
            moving = banner.get_attribute("data-arm-state") == "moving" and "A REAL ARM IS MOVING" in banner.inner_text()
            return s if s["arm"]["state"] == "moving" and s["t"] > 0.2 and moving else None

        s = wait_for(seen, timeout=180.0, poll_s=0.25, what="the law driving the arm, said on the page")
        if s["arm"]["state"] == "moving":
            return s
        assert s["arm"]["reason"] in LOAD_STOPS, s["arm"]  # any other stop is the dashboard's
        warnings.warn(f"attempt {attempt + 1}: the motion ended with {s['arm']['reason']} (a loaded machine)", stacklevel=2)
        _recover(plant)
        start = lambda: api.post("/api/reset")  # noqa: E731 (the user's Reset)
    pytest.fail("two motions in a row ended by the machine's load")


def _recover(plant) -> None:
    """Clear the peer's reflex (the test's business, as ``Peer.idle``: the dashboard never recovers by itself)."""
    import pylibfranka as pf

    if plant._robot.read_once().robot_mode == pf.RobotMode.Reflex:
        plant._robot.automatic_error_recovery()


def _robot_mode(plant):
    """The peer's robot mode now (read between motions: the plant's own connection, idle)."""
    return plant._robot.read_once().robot_mode


@pytest.mark.skipif(
    os.environ.get("PETC_ROBOT_PAGE") != "1",
    reason="opt-in (PETC_ROBOT_PAGE=1): on a 2-core machine Chromium's software WebGL starves the arm's 1 kHz loop and "
    "the peer ends the motion (passes alone on a quiet machine; failed in CI); tests/ui/test_arm_page.py runs the page "
    "over a stand-in arm",
)
def test_the_page_drives_the_arm_shows_its_twin_and_stops_it_from_the_page_and_the_api(robot_dashboard, wait_for):
    import pylibfranka as pf

    page, server, api, errors = robot_dashboard
    plant = server._plant
    # Connected, still: the banner says so, the large Stop is there, and nothing moved.
    banner = _banner(page, "connected")
    assert "A real arm is connected" in banner.inner_text() and "not moving" in banner.inner_text()
    page.get_by_role("button", name="STOP THE ARM").wait_for(timeout=SLOW_MS)
    assert _arm(api)["arm"]["state"] == "connected" and _robot_mode(plant) != pf.RobotMode.Move
    # Start: the approach, then the law; the banner turns to "moving".
    start = lambda: click(page.get_by_role("button", name="Start"))  # noqa: E731
    for attempt in range(2):
        run_id = _until_moving(page, api, plant, wait_for, start, new_run=attempt > 0)["run_id"]
        try:
            _follows_with_its_twin(server, api, wait_for, run_id)
            break
        except AssertionError:
            s = _arm(api)["arm"]
            if attempt or s["state"] != "stopped" or s["reason"] not in LOAD_STOPS:
                raise
            warnings.warn(f"the motion ended with {s['reason']} while the page was read (a loaded machine)", stacklevel=2)
            _recover(plant)
            start = lambda: api.post("/api/reset")  # noqa: E731
    if _arm(api)["arm"]["state"] == "moving":  # the picture of the page while the arm moves (docs/img/robot.png)
        page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
        page.set_viewport_size({"width": 1440, "height": 900})
        _screenshot(page, DOCS_IMG / "robot.png")
        page.set_viewport_size({"width": SMALL[0], "height": SMALL[1]})
    if _arm(api)["arm"]["state"] != "moving":  # the law's end, or a stop the load caused (full-resolution drawing)
        _recover(plant)
        run_id = _until_moving(page, api, plant, wait_for, lambda: api.post("/api/reset"), new_run=True)["run_id"]
    # Stop from the page: the motion ends at the next cycle, the page says stopped and why, the run is kept.
    click(page.get_by_role("button", name="STOP THE ARM"))
    stopped = _banner(page, "stopped").inner_text()
    assert "stopped" in stopped and "reason: stop button" in stopped and "Reset" in stopped
    s = _arm(api)
    assert s["arm"]["state"] == "stopped" and s["arm"]["reason"] == "stop button" and s["paused"] and not s["done"]
    assert _robot_mode(plant) != pf.RobotMode.Move
    kept = wait_for(lambda: {r["run_id"]: r for r in api.get("/api/runs").json()["runs"]}.get(run_id), timeout=30.0)
    assert kept["ended"] == "stopped: stop button" and kept["settings"]["label"].startswith("on the FR3 at 127.0.0.1")
    assert 0 < kept["sim_s"] < 30.0
    run = load_run(io.BytesIO(api.get("/api/run.npz").content))
    report = check_record(run.arrays, run.params, run.param_changes)
    assert report.instants == run.arrays["mon_idx"].size > 10 and run.params["simulation"]["noise"]["q_std"] == 0
    sent = run.arrays["u_sent"]
    assert sent.shape == run.arrays["u"].shape and np.all(np.abs(sent) <= np.asarray(plant.torque_hi) + 1e-9)
    # A stopped run does not resume: Start says so; nothing moves.
    assert api.post("/api/resume").json().get("finished") is True
    time.sleep(0.5)
    assert _arm(api)["arm"]["state"] == "stopped" and _robot_mode(plant) != pf.RobotMode.Move
    # Reset: a new run, the approach first (from where the arm stopped), then the law; POST /api/stop ends it too.
    state = _until_moving(page, api, plant, wait_for, lambda: api.post("/api/reset"), new_run=True)
    assert state["run_id"] >= run_id + 2
    assert plant._state.robot_mode == pf.RobotMode.Move
    assert api.post("/api/stop").json() == {"ok": True, "was_moving": True}
    s = wait_for(lambda: (s := _arm(api))["arm"]["state"] == "stopped" and s, timeout=30.0, what="the stop")
    assert s["arm"]["reason"] == "stop (REST API)" and "stop (REST API)" in s["message"]
    assert _robot_mode(plant) != pf.RobotMode.Move
    assert "reason: stop (REST API)" in _banner(page, "stopped").inner_text()
    # A real arm neither steps nor takes a kick.
    assert api.post("/api/step").status_code == 409 and api.post("/api/kick", json={}).status_code == 409
    assert not errors, errors


def _follows_with_its_twin(server, api, wait_for, run_id: int) -> None:
    """The law drives the arm: the 3D arm draws the measured q, and A is the twin (its ghost, the A/B table)."""
    import pylibfranka as pf

    plant, session = server._plant, server.session
    assert plant._state.robot_mode == pf.RobotMode.Move
    # The 3D arm draws the measured q: it changes as the peer's state does, and each posture drawn is one the arm measured.
    scene = server._ui.panels.scene.arm
    drawn = []
    for _ in range(2):
        wait_for(
            lambda: scene._last_q is not None and (not drawn or not np.allclose(scene._last_q, drawn[-1])),
            timeout=30.0,
            what="the scene's arm to move",
        )
        drawn.append(scene._last_q.copy())
        time.sleep(0.3)
    rec = session.simulation.record
    measured = rec.arrays["q"][: rec.n_samples]
    for q in drawn:
        assert np.min(np.abs(measured - q).max(axis=1)) < 1e-9, "the scene drew a posture the arm did not measure"
    assert np.abs(drawn[1] - drawn[0]).max() > 1e-6
    # A is the twin: the same settings on MuJoCo, kept, pinned; its ghost drawn, the A/B table against the arm.
    pin = wait_for(lambda: api.get("/api/pin").json()["pinned"], timeout=90.0, what="the twin pinned as A")
    assert pin["run_id"] == run_id - 1
    runs = {r["run_id"]: r for r in api.get("/api/runs").json()["runs"]}
    assert runs[run_id - 1]["settings"]["label"].startswith(f"simulated twin of run {run_id}")
    assert runs[run_id - 1]["sim_s"] == pytest.approx(8.0)
    ab = api.get("/api/compare").json()
    assert ab["a"]["run_id"] == run_id - 1 and ab["b"]["run_id"] == run_id and ab["b"]["which"] == "running"
    wait_for(lambda: scene._last_qa is not None, timeout=30.0, what="A's ghost")
