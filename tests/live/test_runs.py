"""Finished runs: a run holds at its end (or loops), the last runs are kept, A/B against a pinned run."""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient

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
