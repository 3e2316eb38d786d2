"""The API's route table is pinned, and the errors a route does not catch are mapped by their handlers."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.live.api import ApiConfig, create_app

API = "http://127.0.0.1:8081"

# Every (method, path) the API answers, with its tags and documented statuses: a route may move
# between modules, never change.
ROUTES = [
    ("GET", "/api/health", ["status"], ["200", "403"]),
    ("GET", "/api/state", ["status"], ["200", "403"]),
    ("GET", "/api/schema", ["params"], ["200", "403"]),
    ("GET", "/api/params", ["params"], ["200", "403"]),
    ("PATCH", "/api/params", ["params"], ["200", "400", "403", "413", "422"]),
    ("POST", "/api/reset", ["run"], ["200", "403"]),
    ("POST", "/api/pause", ["run"], ["200", "403"]),
    ("POST", "/api/stop", ["run"], ["200", "403"]),
    ("POST", "/api/resume", ["run"], ["200", "403"]),
    ("POST", "/api/step", ["run"], ["200", "400", "403", "409", "413", "422"]),
    ("PUT", "/api/speed", ["run"], ["200", "400", "403", "413", "422"]),
    ("POST", "/api/kick", ["run"], ["200", "400", "403", "409", "413", "422"]),
    ("GET", "/api/presets", ["presets"], ["200", "403"]),
    ("POST", "/api/presets", ["presets"], ["201", "400", "403", "409", "413", "422", "503"]),
    ("GET", "/api/presets/{name}", ["presets"], ["200", "403", "404", "422"]),
    ("POST", "/api/load", ["presets"], ["200", "400", "403", "404", "413", "422"]),
    ("GET", "/api/theory", ["status"], ["200", "403", "409", "503"]),
    ("GET", "/api/run.npz", ["records"], ["200", "403"]),
    ("GET", "/api/run.rrd", ["records"], ["200", "403", "503"]),
    ("GET", "/api/loop", ["runs"], ["200", "403"]),
    ("POST", "/api/loop", ["runs"], ["200", "400", "403", "413", "422"]),
    ("GET", "/api/runs", ["runs"], ["200", "403"]),
    ("GET", "/api/runs/{run_id}/run.npz", ["runs"], ["200", "403", "404", "422"]),
    ("GET", "/api/runs/{run_id}/preset.yaml", ["runs"], ["200", "403", "404", "422"]),
    ("POST", "/api/runs/{run_id}/load", ["runs"], ["200", "400", "403", "404", "413", "422"]),
    ("POST", "/api/runs/{run_id}/pin", ["runs"], ["200", "400", "403", "404", "413", "422"]),
    ("GET", "/api/pin", ["runs"], ["200", "403"]),
    ("POST", "/api/pin", ["runs"], ["200", "400", "403", "404", "413", "422"]),
    ("DELETE", "/api/pin", ["runs"], ["200", "403"]),
    ("GET", "/api/compare", ["runs"], ["200", "403", "409"]),
    ("GET", "/api/tune", ["tune"], ["200", "403", "404"]),
    ("POST", "/api/tune", ["tune"], ["202", "400", "403", "404", "409", "413", "422"]),
    ("DELETE", "/api/tune", ["tune"], ["200", "403", "404"]),
    ("GET", "/api/tune/trials", ["tune"], ["200", "403", "404"]),
    ("POST", "/api/tune/trials/{number}/load", ["tune"], ["200", "400", "403", "404", "413", "422"]),
]

PLAIN = {("GET", "/openapi.json"), ("GET", "/docs"), ("GET", "/docs/oauth2-redirect"), ("GET", "/redoc")}
"""FastAPI's own pages, outside the OpenAPI document."""


@pytest.fixture(scope="module")
def app():
    from server.live.session import LiveSession
    from server.schema import load_preset

    session = LiveSession(load_preset("iiwa14_hold"))
    try:
        yield create_app(session, ApiConfig())
    finally:
        session.stop()


def test_the_route_table_is_the_pinned_one_in_its_order(app):
    spec = app.openapi()
    got = [(m.upper(), p, op["tags"], sorted(op["responses"])) for p, ops in spec["paths"].items() for m, op in ops.items()]
    # The OpenAPI document lists the paths in this order (the order of the routers); PATCH follows GET on a path.
    assert got == ROUTES
    ops = {(m.upper(), p): op for p, o in spec["paths"].items() for m, op in o.items()}
    assert ops[("POST", "/api/presets")]["responses"]["201"]
    for (method, path), op in ops.items():  # operation ids as FastAPI makes them from the function names
        assert op["operationId"].endswith(f"_{method.lower()}"), (method, path)


def test_the_plain_routes_stay(app):
    from starlette.routing import Route

    plain = {(m, r.path) for r in app.router.routes if isinstance(r, Route) for m in (r.methods or ()) if m != "HEAD"}
    assert PLAIN <= plain
    assert ("OPTIONS", "/{path:path}") in plain


@pytest.fixture
def kickable(live_session):
    session = live_session("iiwa14_hold", start=True)
    with TestClient(create_app(session, ApiConfig()), base_url=API) as client:
        yield client, session


def test_a_kick_beyond_a_joints_torque_limit_is_a_422_naming_torque(kickable):
    client, session = kickable
    r = client.post("/api/kick", json={"torque": [1e6] + [0.0] * 6})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail["message"].startswith("kick torque must stay within the torque limits")
    assert detail["problems"] == [f"torque: {detail['message']}"]
    assert client.post("/api/kick", json={"torque": [1.0] + [0.0] * 6}).status_code == 200


def test_theory_of_a_comparison_controller_is_a_409(live_session, wait_for):
    from server.studies.bounds import LiveTheory

    session = live_session("iiwa14_chen2023", paused=True)
    with TestClient(create_app(session, ApiConfig(theory=LiveTheory(session, samples=200))), base_url=API) as client:
        session.start()
        session.step(5)
        wait_for(lambda: session.snapshot().n_monitor >= 2, what="two monitoring instants")
        r = client.get("/api/theory")
        assert r.status_code == 409, r.text
        assert r.json()["detail"]["message"].startswith("the bounds are those of the paper's law; this run uses")


def test_an_unexpected_error_is_a_500_with_the_error_body(live_session):
    def broken(session) -> bytes:
        raise KeyError("boom")

    session = live_session("iiwa14_hold")
    with TestClient(create_app(session, ApiConfig(rrd=broken)), base_url=API, raise_server_exceptions=False) as client:
        r = client.get("/api/run.rrd")
    assert r.status_code == 500
    assert r.json()["detail"]["message"] == "internal error: KeyError; the simulation goes on"


@pytest.mark.parametrize(("page", "assets"), [("/docs", {".js", ".css", ".png"}), ("/redoc", {".js", ".png"})])
def test_the_docs_pages_load_only_this_servers_own_files(app, page, assets):
    """``/docs`` and ``/redoc`` work offline (the README promises no network after install): every script,
    style and icon they name is a path of this server, and each answers 200 with its file."""
    import re

    with TestClient(app, base_url=API) as client:
        r = client.get(page)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
        assert "://" not in r.text, "the page names another host"
        urls = re.findall(r"""(?:src|href)=["']([^"']+)["']""", r.text)
        assert {u[u.rindex(".") :] for u in urls} == assets, urls
        kinds = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
        for url in urls:
            assert url.startswith("/docs/assets/"), url
            got = client.get(url)
            assert got.status_code == 200 and got.headers["content-type"].startswith(kinds[url[url.rindex(".") :]]), url
            assert len(got.content) > 1000, url  # the file, not an error page
        if page == "/redoc":  # ReDoc's sidebar shows its maker's logo from their CDN: the policy keeps it unasked
            assert "img-src 'self' data: blob:" == r.headers["content-security-policy"]
        spec = re.search(r"""(?:url: |spec-url=)["']([^"']+)["']""", r.text)
        assert spec and spec.group(1) == "/openapi.json" and client.get(spec.group(1)).status_code == 200
