"""Finished runs: a run holds at its end (or loops), the last runs are kept, A/B against a pinned run."""

from __future__ import annotations

import io
import math

import pytest
from fastapi.testclient import TestClient

from server.engine.record import json_safe
from server.live.api import ApiConfig, create_app
from server.schema import load_preset

API = "http://127.0.0.1:8081"


def short(name: str = "iiwa14_hold", duration: float = 0.05, *extra: str):
    return load_preset(name, [f"simulation.duration={duration}", *extra])


def test_a_run_ends_and_holds_with_its_metrics_by_default(live_session, wait_for):
    s = live_session(short(), speed=math.inf, start=True)
    wait_for(lambda: s.snapshot().done and s.snapshot().paused, what="the run to end and hold")
    snap = s.snapshot()
    assert snap.run_id == 0 and not snap.loop_runs
    m = s.metrics()
    assert m["samples"] == snap.n_samples > 0 and m["events"] == snap.events > 0
    wait_for(lambda: s.snapshot().run_id == 0, timeout=0.3, what="no restart")  # still the same run
    assert s.snapshot().run_id == 0 and s.metrics()["samples"] == m["samples"]


def test_the_loop_toggle_starts_the_held_run_again_and_can_be_turned_off(live_session, wait_for):
    s = live_session(short(), speed=math.inf, start=True)
    wait_for(lambda: s.snapshot().done, what="the run to end")
    s.set_loop_runs(True)
    assert s.snapshot().loop_runs
    wait_for(lambda: s.snapshot().run_id >= 2, what="two restarts")
    s.set_loop_runs(False)
    wait_for(lambda: s.snapshot().done and s.snapshot().paused, what="the last run to hold")
    r = s.snapshot().run_id
    wait_for(lambda: s.snapshot().run_id == r, timeout=0.3)
    assert s.snapshot().run_id == r
    with pytest.raises(ValueError, match="true or false"):
        s.set_loop_runs("yes")  # type: ignore[arg-type]


def test_the_loop_toggle_turned_on_while_the_end_is_kept_starts_the_next_run(live_session, wait_for):
    """The race of a click at the end: the toggle goes on while the loop keeps the finished run (its metrics)."""
    s = live_session(short(), speed=math.inf)
    keep = s._archive.keep

    def archive_then_toggle(*args, **kw):
        keep(*args, **kw)
        if s.snapshot().run_id == 0:
            s.set_loop_runs(True)

    s._archive.keep = archive_then_toggle  # type: ignore[method-assign]
    s.start()
    wait_for(lambda: s.snapshot().run_id >= 2, what="the next runs to start (the end must not re-pause the loop)")
    assert s.snapshot().loop_runs


def test_the_loop_route_reads_and_sets_the_toggle(live_session, wait_for):
    s = live_session(short(), speed=math.inf)
    with TestClient(create_app(s, ApiConfig()), base_url=API) as client:
        assert client.get("/api/loop").json() == {"loop": False}
        r = client.post("/api/loop", json={"loop": True})
        assert r.status_code == 200 and r.json()["loop"] is True
        assert s.loop_runs and client.get("/api/loop").json() == {"loop": True}
        r = client.post("/api/loop", json={"loop": "yes"})
        assert r.status_code == 422
        assert any(p.startswith("loop = ") and "true, false" in p for p in r.json()["detail"]["problems"]), r.text
        assert s.loop_runs  # nothing changed


def test_petc_serve_holds_by_default_and_loops_with_the_flag():
    from server.cli import build_parser
    from ui.app import ServeConfig

    p = build_parser()
    assert p.parse_args(["serve"]).loop is False
    assert p.parse_args(["serve", "--loop"]).loop is True
    assert ServeConfig().loop_runs is False


# -- the run list ------------------------------------------------------------------------


def test_a_finished_run_enters_the_list_with_the_metrics_the_session_showed(live_session, wait_for):
    s = live_session(short(), speed=math.inf, start=True)
    wait_for(lambda: s.snapshot().done, what="the run to end")
    shown = s.metrics()
    wait_for(lambda: len(s.runs.list()) == 1, what="the run in the list")
    (run,) = s.runs.list()
    assert run.run_id == 0 and run.preset == "iiwa14_hold" and run.ended == "end"
    for k in ("transmission_pct", "events", "samples", "barrier_breaches", "rmse_q_deg", "violations"):
        assert json_safe(run.metrics[k]) == json_safe(shown[k]), k
    assert run.record is not None and run.record.n_samples == shown["samples"] == run.record.arrays["t"].size
    assert run.settings["text"] == "simulation.duration 6 -> 0.05" and run.settings["key"]["K_scale"] == 1.0
    assert run.settings["key"]["controller"] == "petc"


def test_a_reset_after_samples_keeps_the_run_and_its_changed_settings(live_session, wait_for):
    s = live_session(short(duration=5.0), speed=math.inf, paused=True, start=True)
    s.reset()  # no samples yet: nothing kept
    wait_for(lambda: s.snapshot().run_id == 1, what="the reset")
    assert s.runs.list() == []
    s.patch({"trigger": {"alpha": 0.05}, "controller": {"rho": 3.0}})
    s.step(20)
    wait_for(lambda: s.snapshot().n_monitor >= 20, what="20 periods")
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 2, what="the reset")
    wait_for(lambda: s.runs.list(), what="the replaced run kept")  # by the keeper's thread, just after
    (run,) = s.runs.list()
    assert run.run_id == 1 and run.ended == "reset" and run.metrics["monitoring_instants"] == 20
    changed = run.settings["changed"]
    assert changed["trigger.alpha"][1] == 0.05 and changed["controller.rho"][1] == 3.0
    assert changed["simulation.duration"][1] == 5.0
    assert run.settings["key"]["alpha"] == 0.05 and "trigger.alpha" in run.settings["text"]


def test_the_list_keeps_the_last_twenty_and_the_byte_budget(live_session, wait_for):
    from server.live.runs import RunHistory, RunSummary

    h = RunHistory(max_runs=20, max_record_bytes=10_000)
    rec = live_session(short(), paused=True).simulation.record
    from server.live.runs import trimmed_record

    for i in range(25):
        r = trimmed_record(rec)
        r.arrays = {"t": __import__("numpy").zeros(500)}  # 4 KB each
        h.add(RunSummary(i, "x", {}, "end", 0.0, 0.0, {}, r))
    ids = [r.run_id for r in h.list()]
    assert ids == list(range(5, 25))
    with_record = [r.run_id for r in h.list() if r.record is not None]
    assert with_record == [23, 24]  # the newest that fit in 10 KB
    with pytest.raises(KeyError, match="kept: 5, 6"):
        h.get(3)


@pytest.fixture
def api(live_session, wait_for):
    s = live_session(short(duration=0.2), speed=math.inf)
    with TestClient(create_app(s, ApiConfig()), base_url=API) as client:
        s.start()
        wait_for(lambda: s.snapshot().done and s.runs.list(), what="the first run kept")
        yield client, s


def test_runs_route_lists_and_downloads_a_kept_run(api):
    from server.engine.record import load_run

    client, s = api
    body = client.get("/api/runs").json()
    assert body["pinned"] is None and body["max_runs"] == 20
    (run,) = body["runs"]
    assert run["run_id"] == 0 and run["has_record"] and run["metrics"]["samples"] == 2000
    assert run["settings"]["key"]["alpha"] == s.snapshot().preset.trigger.alpha
    r = client.get("/api/runs/0/run.npz")
    assert r.status_code == 200 and 'filename="iiwa14_hold_run0.npz"' in r.headers["content-disposition"]
    rec = load_run(io.BytesIO(r.content))
    assert rec.arrays["t"].size == 2000 and rec.params["name"] == "iiwa14_hold"
    r = client.get("/api/runs/7/run.npz")
    assert r.status_code == 404 and r.json()["detail"]["message"] == "no kept run has run_id 7; kept: 0"


def test_compare_is_a_409_until_a_run_is_pinned_then_a_against_b(api, wait_for):
    client, s = api
    r = client.get("/api/compare")
    assert r.status_code == 409 and r.json()["detail"]["message"].startswith("no run is pinned as A")
    assert client.post("/api/runs/5/pin").status_code == 404
    r = client.post("/api/runs/0/pin")
    assert r.status_code == 200 and r.json()["pinned"] == 0
    assert client.get("/api/pin").json()["pinned"]["run_id"] == 0
    same = client.get("/api/compare").json()
    assert same["same_run"] and same["b"]["which"] == "last finished" and same["settings_diff"] == []
    alpha0 = s.snapshot().preset.trigger.alpha
    # B: alpha ten times larger, fewer events
    assert client.patch("/api/params", json={"trigger": {"alpha": 0.2}}).status_code == 200
    client.post("/api/reset")
    wait_for(lambda: len(s.runs.list()) == 2, what="B to end and be kept")
    t = client.get("/api/compare").json()
    assert t["a"]["run_id"] == 0 and t["b"]["run_id"] == 1 and not t["same_run"]
    assert t["settings_diff"] == [{"path": "trigger.alpha", "a": alpha0, "b": 0.2}]  # as petc compare lists them
    rows = {row["metric"]: row for row in t["rows"]}
    tx = rows["transmission_pct"]
    assert tx["b"] < tx["a"] and tx["diff"] == pytest.approx(tx["b"] - tx["a"]) and tx["rel_pct"] < 0
    assert rows["events"]["a"] == s.runs.get(0).metrics["events"]
    assert client.post("/api/pin", json={"run_id": 1}).json()["pinned"] == 1
    r = client.post("/api/pin", json={"run_id": "one"})
    assert r.status_code == 422 and any("run_id" in p for p in r.json()["detail"]["problems"])
    assert client.delete("/api/pin").json() == {"ok": True, "pinned": None}
    assert client.get("/api/compare").status_code == 409


def test_a_held_run_runs_on_after_a_reset_a_resume_says_it_is_finished_and_a_user_pause_stays(live_session, wait_for):
    s = live_session(short(), speed=math.inf, start=True)
    wait_for(lambda: s.snapshot().done and s.snapshot().paused, what="the run to hold")
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 1 and s.snapshot().done, what="the next run to run to its end")
    assert s.resume() is False  # play after the end: finished, no duplicate run
    wait_for(lambda: s.snapshot().run_id == 1, timeout=0.3)
    assert s.snapshot().run_id == 1 and s.snapshot().done and s.snapshot().paused
    wait_for(lambda: [r.run_id for r in s.runs.list()] == [0, 1], what="the two runs kept")
    s.pause()  # the user's pause
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 2, what="the reset")
    wait_for(lambda: s.snapshot().t == 0.0, timeout=0.3)
    assert s.snapshot().paused and s.snapshot().t == 0.0


def test_the_pinned_run_keeps_its_record_longest_and_stays_after_it_left_the_list():
    import numpy as np

    from server.engine.record import RunRecord
    from server.live.runs import RunHistory, RunSummary

    def run(i):
        return RunSummary(i, "x", {}, "end", 0.0, 0.0, {}, RunRecord(arrays={"t": np.zeros(500)}, params={}))

    h = RunHistory(max_runs=3, max_record_bytes=9_000)  # two 4 KB records fit
    h.add(run(0))
    h.pin(0)
    for i in range(1, 5):
        h.add(run(i))
    assert [r.run_id for r in h.list()] == [2, 3, 4]
    assert h.pinned.run_id == 0 and h.get(0).record is not None  # A left the list, its record stays
    assert [r.run_id for r in h.list() if r.record is not None] == [4]  # the newest, beside A


def test_the_ab_table_names_the_settings_in_force_at_each_runs_end_or_says_they_are_unknown():
    """A retuned live (alpha 0.1 -> 0.3 from row 5): A's alpha is 0.3; B's own record says 0.2. A record dropped: None."""
    import numpy as np

    from server.engine.record import RunRecord
    from server.live.runs import RunSummary
    from server.live.session.archive import RunArchive, settings_in_force

    def settings(alpha):
        return {"name": "x", "description": "d", "trigger": {"alpha": alpha, "h": 1e-3}, "controller": {"K": [1.0, 2.0]}}

    rec_a = RunRecord(arrays={"t": np.zeros(5)}, params=settings(0.1))
    rec_a.param_changes.append({"mon_index": 5, "params": settings(0.3)})
    rec_b = RunRecord(arrays={"t": np.zeros(5)}, params={**settings(0.2), "name": "y", "controller": {"K": [1.0, 3.0]}})
    assert settings_in_force(rec_a)["trigger"]["alpha"] == 0.3 and settings_in_force(None) is None
    arch = RunArchive()
    arch.runs.add(RunSummary(0, "x", {}, "end", 0.0, 0.0, {"rmse_q_deg": [0.5, 0.25]}, rec_a))
    arch.pin(0)
    t = arch.compare(lambda: ({"rmse_q_deg": [0.5, 0.5]}, "y", 1, "running", rec_b))
    assert t["settings_diff"] == [
        {"path": "controller.K", "a": [1.0, 2.0], "b": [1.0, 3.0]},
        {"path": "trigger.alpha", "a": 0.3, "b": 0.2},
    ]  # the name and the description are labels, not settings
    j2 = next(r for r in t["rows"] if r["metric"] == "rmse_q_deg_j2")
    assert (j2["a"], j2["b"], j2["rel_pct"]) == (0.25, 0.5, 100.0)
    assert arch.compare(lambda: ({}, "y", 1, "last finished", None))["settings_diff"] is None  # B's record dropped
