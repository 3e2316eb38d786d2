"""``petc serve --robot fr3 --fci 127.0.0.1 --no-realtime`` against the libfranka peer, in Chromium.

The dashboard runs in a process of its own, as a user starts it (in the
test's process, the Playwright driver held the interpreter lock the arm's
loop waits for), and drives the peer's FR3 (franka-sim) instead of MuJoCo:
the page says plainly that a real arm is connected, then moving; Start moves
the arm to the initial posture and runs the law; the run's record holds what
the arm measured; the same settings simulated on MuJoCo are the run's twin,
pinned as A; the page's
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
import shutil
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from server.engine.record import load_run
from server.engine.record_check import check_record

from ..ui._page import SLOW_MS, click
from ..ui.conftest import CHROMIUM, _screenshot, launch_chromium, new_page  # noqa: F401 (the page's fixtures)

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"
OVERRIDES = ["simulation.duration=30", "initial.offset=0.05"]  # the law runs 30 s: time to look, and Stop finds it moving
SMALL = (960, 640)


@pytest.fixture(scope="module")
def chromium(tmp_path_factory):
    """Headless Chromium as ``tests/ui``'s, at the lowest CPU priority, and kept there: on this 2-core machine its
    software rendering starved the peer (states seconds late) and the arm's loop; beside a real arm the browser is
    elsewhere. As root, Chromium raises its GPU process to nice -8 by itself, whatever it was started at: without
    CAP_SYS_NICE (``setpriv``, where there is one) it cannot."""
    wrapper = tmp_path_factory.mktemp("chromium") / "chromium"
    keep = "setpriv --bounding-set=-sys_nice --inh-caps=-sys_nice " if shutil.which("setpriv") else ""
    wrapper.write_text(f'#!/bin/sh\nexec {keep}nice -n 19 {CHROMIUM} "$@"\n')
    wrapper.chmod(0o755)
    yield from launch_chromium(str(wrapper))


class LoadStop(Exception):
    """The motion ended by the machine's load (:data:`LOAD_STOPS`), not by the dashboard: the test starts over once."""


@dataclass
class Served:
    """A ``petc serve --robot`` process, its page's address and a REST client."""

    proc: subprocess.Popen
    url: str
    api: httpx.Client
    log: Path

    def log_tail(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]

    def stop(self) -> None:
        """SIGTERM, as Docker or systemd stop it: the dashboard finishes any motion and lets go of the arm."""
        self.api.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


@pytest.fixture
def serve(peer, tmp_path):
    """``serve()`` starts ``petc serve --robot fr3 --fci <peer> --no-realtime`` in a process of its own, as a user does
    (the test's Playwright driver, in this process, then never holds the arm loop's interpreter lock), and waits until
    its API answers. Every one started is stopped after the test."""
    from ui.app import free_port_block

    served: list[Served] = []

    def start() -> Served:
        base = free_port_block(4)
        log = tmp_path / f"serve-{len(served)}.log"
        sets = [x for s in OVERRIDES for x in ("--set", s)]
        cmd = [
            sys.executable,
            "-m",
            "server.cli",
            "serve",
            "--robot",
            "fr3",
            "--fci",
            peer.host,
            "--no-realtime",
            "--no-rerun",
            "--port",
            str(base),
            "--api-port",
            str(base + 1),
            "--presets-dir",
            str(tmp_path / "user"),
            "--tune-dir",
            str(tmp_path / "tune"),
            *sets,
            "--watchdog-ms",
            "100",
            "--stall-ms",
            "3000",
        ]  # fmt: skip  (a loaded machine's slack: behaviour, not rate)
        with open(log, "wb") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        s = Served(proc, f"http://127.0.0.1:{base}/", httpx.Client(base_url=f"http://127.0.0.1:{base + 1}", timeout=10.0), log)
        served.append(s)
        deadline = time.monotonic() + 120
        while True:
            if proc.poll() is not None:
                pytest.fail(f"petc serve --robot exited ({proc.returncode}); its output:\n{s.log_tail()}")
            try:
                if s.api.get("/api/health").status_code == 200:
                    return s
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"petc serve --robot did not answer within 120 s; its output:\n{s.log_tail()}")
            time.sleep(0.25)

    yield start
    for s in served:
        s.stop()


def _banner(page, state: str):
    el = page.locator(f".petc-arm-banner[data-arm-state='{state}']")
    el.first.wait_for(timeout=SLOW_MS)
    return el.first


def _arm(api) -> dict:
    return api.get("/api/state").json()


LOAD_STOPS = ("communication_constraints_violation", "stall", "watchdog", "guard")
"""Stops a loaded machine causes (the peer or the dashboard starved of the CPU for tens of cycles; the law, its
commands lost for tens of cycles, leaving the guard box), not the dashboard."""


def _not_stopped_by_load(s: dict) -> dict:
    """``s`` (``GET /api/state``), or :class:`LoadStop` when the arm stopped for a reason the machine's load causes."""
    arm = s["arm"]
    if arm["state"] == "stopped" and any(arm["reason"].startswith(r) for r in LOAD_STOPS):
        raise LoadStop(f"the motion ended with {arm['reason']}")
    return s


def _until_moving(page, api, wait_for, start, *, new_run: bool) -> dict:
    """``start()``, then wait until the law drives the arm and the page's banner says so; returns ``GET /api/state``
    then. ``new_run``: ``start`` begins a new run (Reset)."""
    before = _arm(api)["run_id"]
    start()

    def seen() -> dict | None:
        s = _not_stopped_by_load(_arm(api))
        if new_run and s["run_id"] == before:
            return None
        assert s["arm"]["state"] != "stopped", s["arm"]  # any other stop is the dashboard's
        banner = page.locator(".petc-arm-banner").first
        moving = banner.get_attribute("data-arm-state") == "moving" and "A REAL ARM IS MOVING" in banner.inner_text()
        return s if s["arm"]["state"] == "moving" and s["t"] > 0.2 and moving else None

    return wait_for(seen, timeout=180.0, poll_s=0.25, what="the law driving the arm, said on the page")


def _record(api):
    return load_run(io.BytesIO(api.get("/api/run.npz").content))


@pytest.mark.skipif(
    os.environ.get("PETC_ROBOT_PAGE") != "1",
    reason="opt-in (PETC_ROBOT_PAGE=1): on a 2-core machine the page (Chromium's software WebGL) and the peer leave "
    "the dashboard's arm loop, which shares the interpreter lock with the page's threads, too little: 27-60 % command "
    "success and a communication_constraints_violation within seconds; passes on a quiet machine. "
    "tests/ui/test_arm_page.py runs the page over a stand-in arm",
)
def test_the_page_drives_the_arm_shows_its_twin_and_stops_it_from_the_page_and_the_api(serve, new_page, peer, wait_for):  # noqa: F811
    """The whole scenario; a motion the machine's load ends (:data:`LOAD_STOPS`) starts it over once, as a user would:
    the dashboard stopped, the robot's reflex cleared at the robot (the peer's error recovery), the dashboard served
    again."""
    for attempt in range(2):
        served = serve()
        try:
            _scenario(served, new_page, wait_for)
            return
        except LoadStop as e:
            if attempt:
                raise AssertionError(f"two motions in a row ended by the machine's load: {e}") from None
            warnings.warn(f"attempt 1: {e} (a loaded machine); starting over", stacklevel=1)
            served.stop()
            peer.idle()


def _scenario(served: Served, open_page, wait_for) -> None:
    api, errors = served.api, []
    # A smaller page while the arm moves: Chromium's software WebGL costs the CPU by the pixel (1440 px for the picture).
    page = open_page(served.url, viewport=SMALL, errors=errors)
    page.set_default_timeout(SLOW_MS)  # a loaded machine: evaluate and inner_text wait too
    # Connected, still: the banner says so, the large Stop is there, and nothing moved.
    banner = _banner(page, "connected")
    assert "A real arm is connected" in banner.inner_text() and "not moving" in banner.inner_text()
    page.get_by_role("button", name="STOP THE ARM").wait_for(timeout=SLOW_MS)
    s = _arm(api)
    assert s["arm"]["state"] == "connected" and s["arm"]["robot_mode"] == "Idle" and s["paused"]
    # Start: the approach, then the law; the banner turns to "moving".
    run_id = _until_moving(page, api, wait_for, lambda: click(page.get_by_role("button", name="Start")), new_run=False)["run_id"]
    assert _arm(api)["arm"]["robot_mode"] == "Move"
    _follows_with_its_twin(api, wait_for, run_id)
    if _not_stopped_by_load(_arm(api))["arm"]["state"] == "moving":  # the page while the arm moves (docs/img/robot.png)
        page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
        page.set_viewport_size({"width": 1440, "height": 900})
        _screenshot(page, DOCS_IMG / "robot.png")
        page.set_viewport_size({"width": SMALL[0], "height": SMALL[1]})
    if _not_stopped_by_load(_arm(api))["arm"]["state"] != "moving":  # the law's end: a new run
        run_id = _until_moving(page, api, wait_for, lambda: api.post("/api/reset"), new_run=True)["run_id"]
    # Stop from the page: the motion ends at the next cycle, the page says stopped and why, the run is kept.
    click(page.get_by_role("button", name="STOP THE ARM"))
    stopped = _banner(page, "stopped").inner_text()
    _not_stopped_by_load(_arm(api))
    assert "stopped" in stopped and "reason: stop button" in stopped and "Reset" in stopped
    s = _arm(api)
    assert s["arm"]["state"] == "stopped" and s["arm"]["reason"] == "stop button" and s["paused"] and not s["done"]
    assert s["arm"]["robot_mode"] == "Idle", s["arm"]  # the motion finished: no reflex
    kept = wait_for(lambda: {r["run_id"]: r for r in api.get("/api/runs").json()["runs"]}.get(run_id), timeout=30.0)
    assert kept["ended"] == "stopped: stop button" and kept["settings"]["label"].startswith("on the FR3 at 127.0.0.1")
    assert 0 < kept["sim_s"] < 30.0
    run = _record(api)
    report = check_record(run.arrays, run.params, run.param_changes)
    assert report.instants == run.arrays["mon_idx"].size > 10 and run.params["simulation"]["noise"]["q_std"] == 0
    sent, u = run.arrays["u_sent"], run.arrays["u"]
    assert sent.shape == u.shape and np.all(np.abs(sent) <= FR3_TAU_MAX + 1e-9)
    # A stopped run does not resume: Start says so; nothing moves.
    assert api.post("/api/resume").json().get("finished") is True
    time.sleep(0.5)
    s = _arm(api)
    assert s["arm"]["state"] == "stopped" and s["arm"]["robot_mode"] != "Move"
    # Reset: a new run, the approach first (from where the arm stopped), then the law; POST /api/stop ends it too.
    state = _until_moving(page, api, wait_for, lambda: api.post("/api/reset"), new_run=True)
    assert state["run_id"] >= run_id + 2 and state["arm"]["robot_mode"] == "Move"
    assert api.post("/api/stop").json() == {"ok": True, "was_moving": True}
    s = wait_for(lambda: (s := _arm(api))["arm"]["state"] == "stopped" and s, timeout=30.0, what="the stop")
    assert s["arm"]["reason"] == "stop (REST API)" and "stop (REST API)" in s["message"], s
    assert s["arm"]["robot_mode"] == "Idle", s["arm"]
    assert "reason: stop (REST API)" in _banner(page, "stopped").inner_text()
    # A real arm neither steps nor takes a kick.
    assert api.post("/api/step").status_code == 409 and api.post("/api/kick", json={}).status_code == 409
    assert not errors, errors


FR3_TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
"""[N m] The FR3's joint torque limits (its datasheet; ``server/robot/safety.py`` clips within them)."""


def _follows_with_its_twin(api, wait_for, run_id: int) -> None:
    """The law drives the arm: the running record holds what the arm measured, moving; A is the twin (kept, pinned,
    the A/B table against the arm). The scene drawing the measured q is ``tests/ui/test_arm_page.py``'s."""
    first = _record(api).arrays
    wait_for(lambda: _not_stopped_by_load(_arm(api))["t"] > first["t"][-1] + 0.3, timeout=60.0, what="the run to go on")
    later = _record(api).arrays
    n = first["q"].shape[0]
    assert later["q"].shape[0] > n and np.array_equal(later["q"][:n], first["q"])  # the same run, grown
    assert np.abs(later["q"][-1] - later["q"][0]).max() > 1e-6 and np.all(np.isfinite(later["q"]))
    pin = wait_for(lambda: api.get("/api/pin").json()["pinned"], timeout=90.0, what="the twin pinned as A")
    assert pin["run_id"] == run_id - 1
    runs = {r["run_id"]: r for r in api.get("/api/runs").json()["runs"]}
    assert runs[run_id - 1]["settings"]["label"].startswith(f"simulated twin of run {run_id}")
    assert runs[run_id - 1]["sim_s"] == pytest.approx(8.0)
    ab = api.get("/api/compare").json()
    assert ab["a"]["run_id"] == run_id - 1 and ab["b"]["run_id"] == run_id and ab["b"]["which"] == "running"
