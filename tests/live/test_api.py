"""The REST API against a real, short live simulation (FastAPI's TestClient)."""

from __future__ import annotations

import io
import json
import math
import threading
import time

import pytest
from fastapi.testclient import TestClient

from server.engine.record import load_run
from server.engine.record_check import check_record
from server.live.api import MAX_BODY_BYTES, ApiConfig, create_app
from server.live.session import LiveSession
from server.schema import load_preset, preset_from_yaml
from server.schema.store import UserPresets

API = "http://127.0.0.1:8081"  # a Host the API answers (TestClient's default, testserver, is refused)


@pytest.fixture
def live(tmp_path, wait_for, live_session, iiwa_preset):
    session = live_session(iiwa_preset, speed=5.0, loop_runs=False)
    store = UserPresets(tmp_path / "user")
    app = create_app(session, ApiConfig(urls={"dashboard": "http://127.0.0.1:8080/"}, store=store, rrd=lambda s: b"RRF2 fake"))
    session.start()
    with TestClient(app, base_url=API) as client:
        wait_for(lambda: session.snapshot().t > 0.05)
        yield client, session, store
    session.stop()


@pytest.fixture
def advancing(wait_for):
    """``advancing(session, dt)`` waits until the session's sim time has moved on by ``dt``."""

    def advance(session, dt=0.02):
        t0 = session.snapshot().t
        wait_for(lambda: session.snapshot().t > t0 + dt, what="the loop to advance")

    return advance


def test_health_lists_the_urls(live):
    client, _, _ = live
    r = client.get("/api/health")
    assert r.status_code == 200
    assert r.json()["urls"]["dashboard"] == "http://127.0.0.1:8080/"
    body = r.json()
    assert {"status", "run_id", "t", "urls"} <= set(body)  # the fields a probe already reads
    assert (body["mode"], body["seats_in_use"], body["max_sessions"]) == ("single", 1, 1)


def test_state_has_the_health_verdict_and_the_loop_setting(live, wait_for):
    client, session, _ = live
    session.pause()
    wait_for(lambda: session.snapshot().paused)
    time.sleep(0.2)  # the loop's last segment published
    s = client.get("/api/state").json()
    assert s["health"] == json.loads(json.dumps(session.health().as_dict(), ensure_ascii=False))
    assert s["health"]["level"] in ("green", "amber", "red") and s["loop"] is False
    assert client.post("/api/loop", json={"loop": True}).status_code == 200
    assert client.get("/api/state").json()["loop"] is True


def test_state_has_time_params_metrics_and_real_time_factor(live):
    client, session, _ = live
    time.sleep(0.6)
    s = client.get("/api/state").json()
    assert s["t"] > 0 and s["params"]["name"] == "iiwa14_paper"
    assert s["metrics"]["events"] > 0 and 0 < s["metrics"]["transmission_pct"] <= 100
    assert s["real_time_factor"] == pytest.approx(5.0, rel=0.5)
    assert s["pending_reset"] == []


def test_patch_changes_the_run_and_shows_in_get_params(live, wait_for, advancing):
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
def test_a_bad_patch_is_422_naming_the_field_and_the_run_goes_on(live, body, fragment, advancing):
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
def test_hostile_patch_bodies_are_refused(live, raw, status, fragment, advancing):
    client, session, _ = live
    r = client.patch("/api/params", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text[:300]
    assert fragment in r.json()["detail"]["message"]
    advancing(session)


def test_reset_only_field_is_pending_until_reset(live, wait_for):
    client, session, _ = live
    client.patch("/api/params", json={"controller": {"T": 2.0}})
    assert client.get("/api/state").json()["pending_reset"] == ["controller.T"]
    assert client.post("/api/reset").status_code == 200
    wait_for(lambda: session.snapshot().run_id == 1, what="reset")
    s = client.get("/api/state").json()
    assert s["pending_reset"] == [] and s["in_force"]["controller"]["T"] == 2.0


def test_pause_step_resume(live, wait_for, advancing):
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


def test_run_npz_after_retunes_satisfies_the_law_with_the_parameters_in_force(live, wait_for, advancing):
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


def test_presets_list_get_save_and_load(live, wait_for):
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


def test_load_yaml_bad_file_keeps_the_run(live, advancing):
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


def test_theory_is_served_beside_the_runs_figures(tmp_path, wait_for):
    from server.studies.bounds import LiveTheory

    session = LiveSession(load_preset("iiwa14_paper"), paused=True)
    theory = LiveTheory(session, samples=1000)
    with TestClient(create_app(session, ApiConfig(theory=theory)), base_url=API) as client:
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
    with TestClient(create_app(session, ApiConfig()), base_url=API) as client:
        assert client.get("/api/theory").status_code == 503


# -- issue 9: hostile input ------------------------------------------------------------------


def _raw(client, method, path, raw: bytes, **headers):
    return client.request(method, path, content=raw, headers={"content-type": "application/json", **headers})


def test_lone_surrogates_are_refused_naming_the_field_and_nothing_breaks(live, tmp_path, advancing):
    """Finding 2: a lone surrogate was accepted, then every GET of the state answered 500, and a save persisted it."""
    client, session, store = live
    before = client.get("/api/params").json()
    for raw, field in (
        (b'{"description": "\\ud800"}', "description"),
        (b'{"paper": {"source": "x\\udfff"}}', "paper.source"),
        (b'{"\\ud800": 1}', "key"),
    ):
        r = _raw(client, "PATCH", "/api/params", raw)
        assert r.status_code == 422, r.text
        assert field in r.json()["detail"]["message"] and "surrogate" in r.json()["detail"]["message"]
    assert client.get("/api/params").json() == before
    assert client.get("/api/state").status_code == 200
    r = _raw(client, "POST", "/api/load", b'{"yaml": "name: \\ud800\\n"}')
    assert r.status_code == 422 and "yaml" in r.json()["detail"]["message"], r.text
    r = _raw(client, "POST", "/api/presets", b'{"name": "a\\ud800"}')
    assert r.status_code == 422 and "name" in r.json()["detail"]["message"], r.text
    # A file such a save wrote before this fix: skipped (and logged), never a 500 for everyone.
    assert client.post("/api/presets", json={"name": "good"}).status_code == 201
    store.root.joinpath("bad.yaml").write_text(
        store.root.joinpath("good.yaml").read_text().replace("description:", 'description: "\\uD800"\nx_description:', 1)
    )
    r = client.get("/api/presets")
    assert r.status_code == 200 and [p["name"] for p in r.json()["user"]] == ["good"]
    assert client.get("/api/presets/bad").status_code == 422
    advancing(session)


@pytest.mark.parametrize(
    "method, path, raw, fragment",
    [
        ("PATCH", "/api/params", b'{"trigger": {"alpha": "0.05"}}', "trigger.alpha = '0.05': must be a number, not a string"),
        ("PATCH", "/api/params", b'{"trigger": {"alpha": NaN}}', "trigger.alpha = nan: must be finite"),
        ("PUT", "/api/speed", b'{"speed": true}', "speed = true: must be a number, not true/false"),
        ("PUT", "/api/speed", b'{"speed": "1"}', "speed = '1': must be a number, not a string"),
        ("PUT", "/api/speed", b'{"speed": Infinity}', "speed = inf: must be finite"),
        ("PUT", "/api/speed", b'{"speed": NaN}', "speed = nan"),
        ("PUT", "/api/speed", b'{"speed": 1, "x": 2}', "x: unknown key"),
        ("POST", "/api/kick", b'{"duration_s": true}', "duration_s = true: must be a number"),
        ("POST", "/api/kick", b'{"torque": [1, 2]}', "torque"),
        ("POST", "/api/presets", b'{"name": "x1", "overwrite": "yes"}', "overwrite = 'yes': must be true or false"),
        ("POST", "/api/presets", b'{"name": ""}', "name = ''"),
        ("POST", "/api/load", b'{"name": "iiwa14_hold", "yaml": "x"}', "exactly one"),
        ("POST", "/api/load", b"{}", "exactly one"),
        ("POST", "/api/step?periods=0", b"", "periods = '0': must be >= 1"),
        ("POST", "/api/step?periods=abc", b"", "periods = 'abc': must be a whole number"),
    ],
)
def test_loose_conversions_are_refused_with_the_field_and_the_allowed_values(live, method, path, raw, fragment):
    """Finding 8: strings and booleans where numbers belong, and infinities, were accepted by some routes."""
    client, session, _ = live
    before = (session.snapshot().speed, session.snapshot().configured)
    r = _raw(client, method, path, raw)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(fragment in p for p in detail["problems"]) or fragment in detail["message"], detail
    assert (session.snapshot().speed, session.snapshot().configured) == before
    assert _raw(client, "PUT", "/api/speed", b'{"speed": 2}').status_code == 200  # a plain int is a number


def test_a_huge_list_is_refused_by_size_or_in_a_short_answer(live, advancing):
    """Finding 5: a 1M-element torque list answered a 34 MB 422 repeating every element."""
    client, session, _ = live
    r = _raw(client, "POST", "/api/kick", b'{"torque": [' + b"0.0," * 1_000_000 + b"0.0]}")
    assert r.status_code == 413 and "exceeds" in r.json()["detail"]["message"]
    r = _raw(client, "POST", "/api/kick", b'{"torque": [' + b"0," * 20_000 + b"0]}")
    assert r.status_code == 422 and len(r.content) < 4096, len(r.content)
    r = client.patch("/api/params", json={"controller": {"K": [1.0] * 30_000}})
    assert r.status_code == 422 and len(r.content) < 4096, len(r.content)
    advancing(session)


def test_a_body_over_the_limit_is_refused_before_it_is_read(live):
    """Finding 5: a 300 MB body was read whole (RSS to 1.4 GB) and answered 200."""
    client, session, _ = live
    big = b'{"speed": 1.0' + b" " * (MAX_BODY_BYTES + 10) + b"}"
    r = _raw(client, "PUT", "/api/speed", big)
    assert r.status_code == 413 and str(MAX_BODY_BYTES) in r.json()["detail"]["message"]

    reads = []

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(100):
            reads.append(1)
            yield b" " * 16384

    r = client.put("/api/speed", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    r = client.post("/api/load", json={"yaml": "x" * (MAX_BODY_BYTES + 1)})
    assert r.status_code == 413
    assert client.put("/api/speed", json={"speed": 1.0}).status_code == 200


STATE_CHANGES = [
    ("POST", "/api/pause", None),
    ("POST", "/api/reset", None),
    ("POST", "/api/resume", None),
    ("POST", "/api/step", None),
    ("PUT", "/api/speed", {"speed": 0.5}),
    ("PATCH", "/api/params", {"trigger": {"alpha": 0.05}}),
    ("POST", "/api/kick", {}),
    ("POST", "/api/load", {"name": "iiwa14_hold"}),
    ("POST", "/api/presets", {"name": "from_elsewhere"}),
]


@pytest.mark.parametrize("method, path, body", STATE_CHANGES)
@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1.evil.example:8081", "http://10.1.2.3:8081"])
def test_another_sites_page_cannot_change_the_run(live, method, path, body, origin):
    """Finding 4: a "simple" POST from any page the user visits paused or reset the run."""
    client, session, store = live
    before = session.snapshot()
    r = client.request(method, path, json=body, headers={"Origin": origin})
    assert r.status_code == 403, r.text
    assert "Origin" in r.json()["detail"]["message"]
    time.sleep(0.05)
    after = session.snapshot()
    assert (after.paused, after.run_id, after.speed, after.configured) == (
        before.paused,
        before.run_id,
        before.speed,
        before.configured,
    )
    assert store.names() == []


@pytest.mark.parametrize("origin", [None, "http://127.0.0.1:8081", "http://localhost:8081", "http://[::1]:8081"])
def test_the_dashboards_own_pages_and_non_browser_clients_may(live, origin, wait_for):
    client, session, _ = live
    headers = {"Origin": origin} if origin else {}
    assert client.post("/api/pause", headers=headers).status_code == 200
    wait_for(lambda: session.snapshot().paused)
    assert client.post("/api/resume", headers=headers).status_code == 200


def test_with_allowed_ports_a_page_on_another_port_of_the_same_host_is_another_site(tmp_path):
    from server.live.origins import OriginPolicy

    session = LiveSession(load_preset("iiwa14_hold"), paused=True)
    app = create_app(session, ApiConfig(policy=OriginPolicy.for_server("127.0.0.1", [8080, 8081])))
    with TestClient(app, base_url=API) as client:
        assert client.post("/api/pause", headers={"Origin": "http://127.0.0.1:8080"}).status_code == 200
        assert client.post("/api/pause", headers={"Origin": "http://127.0.0.1:3000"}).status_code == 403


@pytest.mark.parametrize(
    "host, status",
    [
        ("evil.example", 403),
        ("evil.example:8081", 403),
        ("localhost:8081", 200),
        ("127.0.0.1:8081", 200),
        ("[::1]:8081", 200),
        ("192.168.1.20:8081", 200),
    ],
)
def test_the_host_header_is_checked_on_every_route(live, host, status):
    """Finding 4: no Host check, so DNS rebinding reached the whole API (reads included)."""
    client, _, _ = live
    for path in ("/api/state", "/api/params", "/openapi.json"):
        r = client.get(path, headers={"Host": host})
        assert r.status_code == status, (path, r.text[:200])
        if status == 403:
            assert "Host" in r.json()["detail"]["message"]


def test_an_allowed_host_name_is_answered(tmp_path):
    from server.live.origins import OriginPolicy

    session = LiveSession(load_preset("iiwa14_hold"), paused=True)
    app = create_app(session, ApiConfig(policy=OriginPolicy.for_server("0.0.0.0", [8080, 8081], ["lab-pc.local"])))
    with TestClient(app, base_url="http://lab-pc.local:8081") as client:
        assert client.get("/api/health").status_code == 200
        assert client.post("/api/pause", headers={"Origin": "http://lab-pc.local:8080"}).status_code == 200
        assert client.get("/api/health", headers={"Host": "other-pc.local:8081"}).status_code == 403


def test_options_and_unknown_methods_answer_allow(live):
    client, _, _ = live
    r = client.options("/api/params")
    assert r.status_code == 204 and {"GET", "PATCH", "OPTIONS"} <= set(r.headers["allow"].replace(" ", "").split(","))
    r = client.options("/api/params", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "PATCH"})
    assert r.status_code == 403
    assert client.options("/api/nothing-here").status_code == 404
    r = client.delete("/api/state")
    assert r.status_code == 405 and "GET" in r.headers["allow"]
    assert r.json()["detail"]["message"]


def test_the_openapi_document_describes_the_errors_and_the_limits(live):
    """Finding 9: the 422 body, 403/404/409/413 and the refused ranges were not in the document."""
    client, _, _ = live
    spec = client.get("/openapi.json").json()
    error = {"$ref": "#/components/schemas/ErrorBody"}
    assert set(spec["components"]["schemas"]["ErrorBody"]["properties"]) == {"detail"}
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            assert op["responses"]["403"]["content"]["application/json"]["schema"] == error, (method, path)
            if method in ("put", "patch") or (method == "post" and "requestBody" in op):
                for code in ("413", "422"):
                    assert op["responses"][code]["content"]["application/json"]["schema"] == error, (method, path, code)
    ops = spec["paths"]
    step = ops["/api/step"]["post"]["parameters"][0]["schema"]
    assert (step["minimum"], step["maximum"]) == (1, 10000)
    assert "404" in ops["/api/presets/{name}"]["get"]["responses"] and "409" in ops["/api/presets"]["post"]["responses"]
    assert "409" in ops["/api/theory"]["get"]["responses"]
    assert ops["/api/presets/{name}"]["get"]["responses"]["200"]["content"].keys() == {"application/yaml"}
    patch = ops["/api/params"]["patch"]["requestBody"]["content"]["application/json"]["schema"]
    alpha = patch["properties"]["trigger"]["properties"]["alpha"]
    assert alpha["exclusiveMinimum"] == 0 and alpha["exclusiveMaximum"] == 1 and "required" not in patch
    speed = spec["components"]["schemas"]["SpeedBody"]["properties"]["speed"]["anyOf"][0]
    assert (speed["minimum"], speed["maximum"]) == (0.1, 100.0)
    for body in ("SaveBody", "LoadBody"):  # what the store refuses, as far as a pattern can say it
        name = spec["components"]["schemas"][body]["properties"]["name"]
        assert name["pattern"].startswith("^[A-Za-z0-9]") and name["maxLength"] == 64, name
    assert patch["properties"]["name"]["pattern"].startswith("^[A-Za-z0-9]")


@pytest.mark.parametrize(
    "method, path", [("PUT", "/api/speed"), ("POST", "/api/kick"), ("POST", "/api/load"), ("PATCH", "/api/params")]
)
def test_a_body_nested_too_deep_for_json_is_a_422_on_every_route(live, method, path, advancing):
    client, session, _ = live
    r = _raw(client, method, path, b"[" * 100_000 + b"]" * 100_000)
    assert r.status_code == 422 and r.json()["detail"] == {
        "message": "the body is nested too deeply",
        "problems": ["the body is nested too deeply"],
    }
    advancing(session)


def test_a_run_too_long_to_hold_live_is_refused_and_the_run_goes_on(live, advancing):
    """Found by the fuzz run: 2241 s at dt = 61 us (37M samples, tens of GB of record) was accepted and stalled the loop at reset."""
    from server.live.session import MAX_LIVE_SAMPLES

    client, session, _ = live
    before = client.get("/api/params").json()
    r = client.patch(
        "/api/params", json={"simulation": {"duration": 2241.5, "dt": 6.103515625e-05}, "trigger": {"h": 1.220703125e-04}}
    )
    assert r.status_code == 422, r.text
    problem = r.json()["detail"]["problems"][0]
    assert (
        problem.startswith("simulation.duration = 2241.5")
        and f"{MAX_LIVE_SAMPLES:,}" in problem
        and "allowed: (0, 61.0" in problem
    )
    yaml_text = (
        load_preset("iiwa14_hold").to_yaml().replace("duration: 6.0", "duration: 3600.0").replace("dt: 0.0001", "dt: 1.0e-06")
    )
    assert "3600.0" in yaml_text
    r = client.post("/api/load", json={"yaml": yaml_text})
    assert r.status_code == 422 and "MAX_LIVE_SAMPLES" in r.json()["detail"]["message"], r.text
    assert client.get("/api/params").json() == before
    assert client.patch("/api/params", json={"simulation": {"duration": 100.0}}).status_code == 200  # 1,000,000 samples: fine
    advancing(session)
