"""``/docs`` (Swagger UI) and ``/redoc`` render in Chromium with no network but this server.

Every request the page makes goes through Playwright's router: one to the API's
own address is answered by the app (FastAPI's ``TestClient``, no port opened),
any other is refused and noted. The page must draw the API's title and its
operations, and nothing may have been asked of another host. Saves
``out/e2e/docs.png`` and ``out/e2e/redoc.png`` for a person to look at. Skipped when
``/usr/bin/chromium`` or playwright is missing, unless ``PETC_REQUIRE_BROWSER=1``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.live.api import ApiConfig, create_app
from server.live.classroom import Classroom
from server.schema import load_preset

API = "http://127.0.0.1:8081"
SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    c = Classroom(load_preset("iiwa14_hold"), max_sessions=2)  # no seat joins: no session runs
    with TestClient(create_app(None, ApiConfig(classroom=c)), base_url=API) as client:
        yield client
    c.close()


def _offline_page(chromium: Any, client: TestClient, refused: list[str]) -> Any:
    """A page whose requests to :data:`API` the app answers; every other one is refused and listed in ``refused``."""
    context = chromium.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()

    def answer(route: Any) -> None:
        request = route.request
        if not request.url.startswith(API + "/"):
            refused.append(request.url)
            route.abort()
            return
        r = client.request(request.method, request.url, headers={"Host": "127.0.0.1:8081"})
        route.fulfill(status=r.status_code, body=r.content, headers=dict(r.headers))  # the server's own headers

    page.route("**/*", answer)
    return page


@pytest.mark.parametrize(
    ("path", "drawn"),
    [
        ("/docs", ".swagger-ui .info .title:has-text('PETC tuning dashboard')"),
        ("/redoc", "h1:has-text('PETC tuning dashboard')"),
    ],
)
def test_the_docs_render_without_a_network(chromium, client, screenshot, path, drawn):
    refused: list[str] = []
    errors: list[str] = []
    page = _offline_page(chromium, client, refused)
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(API + path)
        page.wait_for_selector(drawn, timeout=30_000)
        page.get_by_text("/api/health").first.wait_for(timeout=30_000)  # the operations are listed
        assert not refused, f"{path} asked another host: {refused}"
        assert not errors
        screenshot(page, SHOTS / f"{path.strip('/')}.png")
    finally:
        page.context.close()
