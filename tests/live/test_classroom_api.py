"""The classroom's REST routes: a student's token reaches only their own session, the instructor's routes need
the instructor's token; a wrong or missing token is a 401 or 403, never a 500; OpenAPI documents both."""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient

from server.live.api import ApiConfig, create_app
from server.live.classroom import Classroom
from server.live.session import LiveSession
from server.schema import load_preset

API = "http://127.0.0.1:8081"


@pytest.fixture
def app():
    def factory(preset):
        s = LiveSession(preset, speed=math.inf)
        s.start()
        return s

    c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.3"]), session_factory=factory, max_sessions=3)
    with TestClient(create_app(None, ApiConfig(classroom=c)), base_url=API) as client:
        yield client, c
    c.close()


def _bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_a_student_joins_and_drives_only_their_own_session(app, wait_for):
    client, c = app
    a = client.post("/api/sessions").json()
    b = client.post("/api/sessions").json()
    assert a["code"] != b["code"] and a["api"] == f"/api/sessions/{a['code']}"
    ra = client.patch(f"/api/sessions/{a['code']}/params", json={"trigger": {"alpha": 0.02}}, headers=_bearer(a["token"]))
    assert ra.status_code == 200, ra.text
    sa = client.get(f"/api/sessions/{a['code']}/state", headers=_bearer(a["token"])).json()
    sb = client.get(f"/api/sessions/{b['code']}/state", headers=_bearer(b["token"])).json()
    assert sa["params"]["trigger"]["alpha"] == 0.02 != sb["params"]["trigger"]["alpha"]
    # b's token on a's session: refused, whatever the route; a's session unchanged.
    for method, path, body in (
        ("GET", "state", None),
        ("PATCH", "params", {"trigger": {"alpha": 0.03}}),
        ("POST", "reset", None),
        ("GET", "run.npz", None),
    ):
        r = client.request(method, f"/api/sessions/{a['code']}/{path}", json=body, headers=_bearer(b["token"]))
        assert r.status_code == 403, (method, path, r.text)
        assert "no session with that code and token" in r.json()["detail"]["message"]
    assert c.seat(a["code"]).session.snapshot().configured.trigger.alpha == 0.02
    r = client.get(f"/api/sessions/{a['code']}/state")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert client.get("/api/sessions/NOSUCH/state", headers=_bearer(a["token"])).status_code == 403
    wait_for(lambda: c.seat(a["code"]).session.snapshot().done, what="a's run to end")
    npz = client.get(f"/api/sessions/{a['code']}/run.npz", headers=_bearer(a["token"]))
    assert npz.status_code == 200 and npz.content[:2] == b"PK"


def test_the_instructors_routes_need_the_instructors_token(app):
    client, c = app
    a = client.post("/api/sessions").json()
    teacher = _bearer(c.instructor_token)
    for method, path, body in (
        ("GET", "/api/sessions", None),
        ("POST", "/api/sessions/broadcast", {"params": {"trigger": {"alpha": 0.01}}}),
        ("PUT", "/api/sessions/locks", {"paths": ["trigger.alpha"]}),
        ("POST", "/api/sessions/pause", None),
        ("POST", "/api/sessions/end", None),
        ("DELETE", f"/api/sessions/{a['code']}", None),
    ):
        assert client.request(method, path, json=body).status_code == 401, path
        r = client.request(method, path, json=body, headers=_bearer(a["token"]))
        assert r.status_code == 403 and "instructor's token" in r.json()["detail"]["message"], path
    rows = client.get("/api/sessions", headers=teacher).json()
    assert [r["code"] for r in rows["sessions"]] == [a["code"]] and rows["max_sessions"] == 3
    # Read-only follow: the instructor reads a student's state, changes nothing there.
    assert client.get(f"/api/sessions/{a['code']}/state", headers=teacher).status_code == 200
    r = client.post(f"/api/sessions/{a['code']}/reset", headers=teacher)
    assert r.status_code == 403 and "read-only" in r.json()["detail"]["message"]


def test_locks_refuse_a_students_change_with_403_and_broadcast_reaches_every_session(app):
    client, c = app
    a, b = client.post("/api/sessions").json(), client.post("/api/sessions").json()
    teacher = _bearer(c.instructor_token)
    r = client.put("/api/sessions/locks", json={"paths": ["trigger.alpha", "nope.x"]}, headers=teacher)
    assert r.status_code == 422 and "'nope.x': not a field of the schema" in r.json()["detail"]["message"]
    assert client.put("/api/sessions/locks", json={"paths": ["trigger.alpha"]}, headers=teacher).json() == {
        "paths": ["trigger.alpha"]
    }
    assert client.get("/api/sessions/locks", headers=_bearer(a["token"])).json() == {"paths": ["trigger.alpha"]}
    assert client.get("/api/sessions/locks", headers=_bearer("not-a-token")).status_code == 403
    assert client.get("/api/sessions/locks").status_code == 401
    r = client.patch(f"/api/sessions/{a['code']}/params", json={"trigger": {"alpha": 0.05}}, headers=_bearer(a["token"]))
    assert r.status_code == 403 and "trigger.alpha: locked by the instructor" in r.json()["detail"]["message"]
    ok = client.patch(f"/api/sessions/{a['code']}/params", json={"trigger": {"beta0": 0.01}}, headers=_bearer(a["token"]))
    assert ok.status_code == 200
    r = client.post("/api/sessions/broadcast", json={"params": {"trigger": {"alpha": 0.04}}}, headers=teacher)
    assert r.status_code == 200 and r.json()["sessions"] == {
        a["code"]: {"ok": True, "refused": None},
        b["code"]: {"ok": True, "refused": None},
    }
    assert all(s.session.snapshot().configured.trigger.alpha == 0.04 for s in c.seats())
    r = client.post("/api/sessions/broadcast", json={"preset": "iiwa14_paper"}, headers=teacher)
    assert r.status_code == 200 and all(s.session.snapshot().configured.name == "iiwa14_paper" for s in c.seats())
    r = client.post("/api/sessions/broadcast", json={"preset": "no_such_preset"}, headers=teacher)
    assert r.status_code == 404
    r = client.post("/api/sessions/broadcast", json={}, headers=teacher)
    assert r.status_code == 422 and "either params or preset" in r.json()["detail"]["message"]


def test_the_classroom_full_is_a_clear_503_and_single_user_routes_say_where_to_go(app):
    client, c = app
    for _ in range(3):
        assert client.post("/api/sessions").status_code == 201
    r = client.post("/api/sessions")
    assert r.status_code == 503 and "the classroom is full (3 sessions" in r.json()["detail"]["message"]
    r = client.get("/api/state")
    assert r.status_code == 404 and "/api/sessions/{code}/" in r.json()["detail"]["message"]


def test_health_answers_200_in_a_classroom_with_the_seats_in_use_and_the_limit(app):
    """A container's probe reads ``/api/health``: a classroom is alive too, whatever its seats."""
    client, c = app
    r = client.get("/api/health")
    assert r.status_code == 200, r.text
    assert r.json() | {"urls": None} == {"status": "ok", "mode": "classroom", "seats_in_use": 0, "max_sessions": 3, "urls": None}
    a = client.post("/api/sessions").json()
    client.post("/api/sessions")
    assert client.get("/api/health").json()["seats_in_use"] == 2
    c.end(a["code"])
    assert client.get("/api/health").json()["seats_in_use"] == 1
    # A seat's own health names its run, as the single-user server's does.
    b = c.seats()[0]
    r = client.get(f"/api/sessions/{b.code}/health", headers=_bearer(b.token))
    assert r.status_code == 200 and r.json()["run_id"] == b.session.snapshot().run_id and r.json()["mode"] == "classroom"


def test_openapi_documents_the_classroom_routes_and_their_token(app):
    client, _ = app
    doc = client.get("/openapi.json").json()
    assert "/api/sessions/{code}/state" in doc["paths"] and "/api/sessions/broadcast" in doc["paths"]
    assert "/api/state" in doc["paths"]  # the single-user routes are still listed
    assert doc["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    state = doc["paths"]["/api/sessions/{code}/state"]["get"]
    assert {"401", "403"} <= set(state["responses"]) and state["security"] == [{"HTTPBearer": []}]


def test_without_classroom_the_classroom_routes_do_not_exist(live_session):
    s = live_session("iiwa14_hold")
    with TestClient(create_app(s, ApiConfig()), base_url=API) as client:
        assert client.post("/api/sessions").status_code in (404, 405)
        assert "/api/sessions" not in client.get("/openapi.json").json()["paths"]
        assert client.get("/api/state").status_code == 200


def test_each_seat_downloads_its_own_run_as_rrd(wait_for, read_rrd):
    """Each student's rerun recording: their own run's .rrd, behind their token (nothing streamed)."""
    from server.live.telemetry import session_rrd

    def factory(preset):
        s = LiveSession(preset, speed=math.inf)
        s.start()
        return s

    c = Classroom(load_preset("iiwa14_hold", ["simulation.duration=0.3"]), session_factory=factory, max_sessions=3)
    try:
        with TestClient(create_app(None, ApiConfig(classroom=c, rrd=session_rrd)), base_url=API) as client:
            a, b = client.post("/api/sessions").json(), client.post("/api/sessions").json()
            wait_for(lambda: all(c.seat(x["code"]).session.snapshot().done for x in (a, b)), what="both runs to end")
            c.seat(b["code"]).session.reset()  # b starts over: a run of its own, shorter for now
            r = client.get(f"/api/sessions/{a['code']}/run.rrd", headers=_bearer(a["token"]))
            assert r.status_code == 200, r.text
            assert r.headers["content-disposition"].endswith('_run0.rrd"')
            got = read_rrd(r.content)
            snap = c.seat(a["code"]).session.snapshot()
            t, _ = next(v for k, v in got.series.items() if "events" in k or "error" in k)
            assert got.application_id and t[-1] == pytest.approx(snap.record.arrays["t"][snap.n_samples - 1], abs=2e-3)
            assert client.get(f"/api/sessions/{a['code']}/run.rrd", headers=_bearer(b["token"])).status_code == 403
    finally:
        c.close()
