"""The REST API against a real, short live simulation (FastAPI's TestClient)."""

from __future__ import annotations

import io
import math
import threading
import time

import pytest
from fastapi.testclient import TestClient

from server.api import MAX_BODY_BYTES, ApiConfig, create_app
from server.live import LiveSession
from server.preset_store import UserPresets
from server.presets import load_preset, preset_from_yaml
from server.record import load_run
from server.verify import check_record

from helpers import wait_for


@pytest.fixture
def live(tmp_path):
    session = LiveSession(load_preset("iiwa14_paper"), speed=5.0, loop_runs=False)
    store = UserPresets(tmp_path / "user")
    app = create_app(session, ApiConfig(urls={"dashboard": "http://127.0.0.1:8080/"}, store=store, rrd=lambda: b"RRF2 fake"))
    session.start()
    with TestClient(app) as client:
        wait_for(lambda: session.snapshot().t > 0.05)
        yield client, session, store
    session.stop()


def advancing(session, dt=0.02):
    t0 = session.snapshot().t
    wait_for(lambda: session.snapshot().t > t0 + dt, what="the loop to advance")


def test_health_lists_the_urls(live):
    client, _, _ = live
    r = client.get("/api/health")
    assert r.status_code == 200
    assert r.json()["urls"]["dashboard"] == "http://127.0.0.1:8080/"


def test_state_has_time_params_metrics_and_real_time_factor(live):
    client, session, _ = live
    time.sleep(0.6)
    s = client.get("/api/state").json()
    assert s["t"] > 0 and s["params"]["name"] == "iiwa14_paper"
    assert s["metrics"]["events"] > 0 and 0 < s["metrics"]["transmission_pct"] <= 100
    assert s["real_time_factor"] == pytest.approx(5.0, rel=0.5)
    assert s["pending_reset"] == []


def test_patch_changes_the_run_and_shows_in_get_params(live):
    client, session, _ = live
    r = client.patch("/api/params", json={"trigger": {"alpha": 0.05}})
    assert r.status_code == 200, r.text
    assert client.get("/api/params").json()["trigger"]["alpha"] == 0.05
    wait_for(lambda: session.snapshot().preset.trigger.alpha == 0.05, what="alpha in force")
    e0 = session.snapshot().events
    advancing(session)
    assert session.snapshot().events > e0


@pytest.mark.parametrize(
    "body, fragment",
    [
        ({"trigger": {"alpha": 1.5}}, "trigger.alpha = 1.5: must be < 1; allowed: (0, 1)"),
        ({"trigger": {"h": -1}}, "trigger.h"),
        ({"controller": {"K": "big"}}, "controller.K"),
        ({"plant": {"model": "ur5"}}, "plant.model"),
        ({"nonsense": 1}, "nonsense"),
    ],
)
def test_a_bad_patch_is_422_naming_the_field_and_the_run_goes_on(live, body, fragment):
    client, session, _ = live
    before = client.get("/api/params").json()
    r = client.patch("/api/params", json=body)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert any(fragment in p for p in detail["problems"]), detail
    assert client.get("/api/params").json() == before
    advancing(session)


@pytest.mark.parametrize(
    "raw, status, fragment",
    [
        (b"{not json", 422, "not valid JSON"),
        (b"", 422, "empty body"),
        (b"[" * 150_000 + b"]" * 150_000, 413, "exceeds"),
        (b"[" * 50_000 + b"]" * 50_000, 422, "nested"),
        (b'"a string"', 422, "mapping"),
    ],
)
def test_hostile_patch_bodies_are_refused(live, raw, status, fragment):
    client, session, _ = live
    r = client.patch("/api/params", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text[:300]
    assert fragment in r.json()["detail"]["message"]
    advancing(session)


def test_reset_only_field_is_pending_until_reset(live):
    client, session, _ = live
    client.patch("/api/params", json={"controller": {"T": 2.0}})
    assert client.get("/api/state").json()["pending_reset"] == ["controller.T"]
    assert client.post("/api/reset").status_code == 200
    wait_for(lambda: session.snapshot().run_id == 1, what="reset")
    s = client.get("/api/state").json()
    assert s["pending_reset"] == [] and s["in_force"]["controller"]["T"] == 2.0


def test_pause_step_resume(live):
    client, session, _ = live
    client.post("/api/pause")
    wait_for(lambda: session.snapshot().paused)
    time.sleep(0.05)
    n = session.snapshot().n_monitor
    assert client.post("/api/step?periods=5").status_code == 200
    wait_for(lambda: session.snapshot().n_monitor == n + 5, what="five periods")
    assert client.post("/api/step?periods=0").status_code == 422
    client.post("/api/resume")
    advancing(session)


def test_speed_and_kick(live):
    client, session, _ = live
    assert client.put("/api/speed", json={"speed": 0.5}).status_code == 200
    assert session.snapshot().speed == 0.5
    r = client.put("/api/speed", json={"speed": 1000})
    assert r.status_code == 422 and "100" in r.json()["detail"]["message"]
    assert client.put("/api/speed", json={"speed": None}).status_code == 200
    assert math.isinf(session.snapshot().speed)
    assert client.post("/api/kick", json={}).status_code == 200
    assert client.post("/api/kick", json={"duration_s": 3}).status_code == 422


def test_run_npz_after_retunes_satisfies_the_law_with_the_parameters_in_force(live):
    client, session, _ = live
    for body in ({"trigger": {"alpha": 0.08}}, {"trigger": {"h": 0.0004}}, {"controller": {"rho": 2.0, "K": [900.0] * 7}}):
        assert client.patch("/api/params", json=body).status_code == 200
        advancing(session, 0.03)
    client.post("/api/pause")
    wait_for(lambda: session.snapshot().paused)
    r = client.get("/api/run.npz")
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    run = load_run(io.BytesIO(r.content))
    assert len(run.param_changes) == 3
    assert run.param_changes[2]["params"]["controller"]["K"] == [900.0] * 7
    report = check_record(run.arrays, run.params, run.param_changes)
    assert report.segments == 4 and report.events > 0


def test_run_rrd_is_served_from_the_configured_source(live):
    client, _, _ = live
    r = client.get("/api/run.rrd")
    assert r.status_code == 200 and r.content == b"RRF2 fake"


def test_presets_list_get_save_and_load(live):
    client, session, store = live
    names = [p["name"] for p in client.get("/api/presets").json()["shipped"]]
    assert "iiwa14_paper" in names and "fr3_paper_h1" in names
    r = client.get("/api/presets/fr3_paper_h1")
    assert r.status_code == 200 and preset_from_yaml(r.text).name == "fr3_paper_h1"
    assert client.get("/api/presets/nope").status_code == 404
    client.patch("/api/params", json={"trigger": {"alpha": 0.07}})
    r = client.post("/api/presets", json={"name": "my_tuning"})
    assert r.status_code == 201, r.text
    assert store.load("my_tuning").trigger.alpha == 0.07
    assert [p["name"] for p in client.get("/api/presets").json()["user"]] == ["my_tuning"]
    assert client.post("/api/presets", json={"name": "my_tuning"}).status_code == 409
    assert client.post("/api/load", json={"name": "fr3_paper_h2"}).status_code == 200
    wait_for(lambda: session.snapshot().preset.name == "fr3_paper_h2", what="load")


@pytest.mark.parametrize("name", ["../evil", "..", "a/b", "/etc/passwd", "iiwa14_paper", ".hidden", "x" * 80])
def test_save_refuses_path_tricks_and_shipped_names(live, name):
    client, _, store = live
    r = client.post("/api/presets", json={"name": name})
    assert r.status_code in (404, 422), r.text
    assert "name" in r.json()["detail"]["message"]
    assert store.names() == []


def test_load_yaml_bad_file_keeps_the_run(live):
    client, session, _ = live
    client.patch("/api/params", json={"trigger": {"alpha": 0.02}})
    before = session.snapshot()
    for text in ("!!python/object/apply:os.system ['echo hi']", "controller: [1, 2", "name: x\n", "a: " + "[" * 5000):
        r = client.post("/api/load", json={"yaml": text})
        assert r.status_code == 422, text
    after = session.snapshot()
    assert after.run_id == before.run_id and after.configured == before.configured
    advancing(session)


def test_concurrent_patches_from_two_clients(live):
    client, session, _ = live
    codes = []

    def hammer(field, values):
        for v in values:
            codes.append(client.patch("/api/params", json={"trigger": {field: v}}).status_code)

    a = threading.Thread(target=hammer, args=("alpha", [0.01 * i for i in range(1, 21)]))
    b = threading.Thread(target=hammer, args=("beta0", [0.03 * i for i in range(1, 21)]))
    a.start(), b.start()
    a.join(), b.join()
    assert set(codes) == {200}
    p = client.get("/api/params").json()["trigger"]
    assert p["alpha"] == pytest.approx(0.20) and p["beta0"] == pytest.approx(0.60)


def test_openapi_docs_are_served(live):
    client, _, _ = live
    spec = client.get("/openapi.json").json()
    assert "/api/params" in spec["paths"] and "patch" in spec["paths"]["/api/params"]
    assert client.get("/docs").status_code == 200
    assert "properties" in client.get("/api/schema").json()
    assert MAX_BODY_BYTES >= 64 * 1024


def test_theory_is_served_beside_the_runs_figures(tmp_path):
    from server.bounds import LiveTheory

    session = LiveSession(load_preset("iiwa14_paper"), paused=True)
    theory = LiveTheory(session, samples=1000)
    with TestClient(create_app(session, ApiConfig(theory=theory))) as client:
        session.start()
        r = client.get("/api/theory")
        assert r.status_code == 409 and "monitoring instants" in r.json()["detail"]["message"]
        session.step(200)
        wait_for(lambda: session.snapshot().n_monitor == 200)
        b = client.get("/api/theory").json()
        for k in ("eps_bar", "a", "l_1", "nu_s", "h_star_s", "measured", "samples", "model_path"):
            assert k in b, k
        assert b["samples"] == 1000 and b["measured"]["max_xi_over_omega"] < b["a"]
        assert theory() is theory()  # cached while the run stands still
        assert b["h_star_s"] == pytest.approx((1 - b["a"]) * 25.0 / b["l_1"])
    session.stop()
    with TestClient(create_app(session, ApiConfig())) as client:
        assert client.get("/api/theory").status_code == 503
