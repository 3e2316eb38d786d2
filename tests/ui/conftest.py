"""Fixtures of the page's tests: a bare viser server, and ``petc serve`` driven by Debian's Chromium.

The browser tests use :func:`serve_page`: it starts a ``DashboardServer`` on
a free block of ports and opens its page in headless Chromium through
Playwright (``executable_path`` only: never ``playwright install``, which
downloads a browser and fails offline). Without ``/usr/bin/chromium`` or
playwright they are skipped, unless ``PETC_REQUIRE_BROWSER=1`` (CI sets it),
which turns the skip into a failure. Screenshots go to ``out/e2e/`` for a
person to look at.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import viser

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SHOTS = Path(__file__).resolve().parents[2] / "out" / "e2e"


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    """A viser server on a free loopback port (no browser); its port is free again after the test."""
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    port = srv.get_port()
    yield srv
    srv.stop()
    assert _port_free(port), f"port {port} still bound after server.stop()"


@pytest.fixture
def dash(server, session, tmp_path):
    """A ``Dashboard`` over the test module's ``session`` fixture, its user presets in ``tmp_path``; links go nowhere."""
    from server.schema.store import UserPresets
    from ui.dashboard import Dashboard

    d = Dashboard(server, session, rerun_url="http://127.0.0.1:9/", api_url="http://127.0.0.1:9", store=UserPresets(tmp_path))
    yield d
    d.stop()


def need_browser() -> None:
    """Skip (or, with ``PETC_REQUIRE_BROWSER=1``, fail) without Chromium or playwright."""
    why = None
    if not os.path.exists(CHROMIUM):
        why = f"{CHROMIUM} is not installed (apt-get install -y chromium)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            why = "playwright is not installed (pip install playwright; never `playwright install`)"
    if why:
        if os.environ.get("PETC_REQUIRE_BROWSER") == "1":
            pytest.fail(why)
        pytest.skip(why)


@dataclass
class Served:
    """A running ``petc serve`` and its page in Chromium.

    Attributes:
        page: The Playwright page on the dashboard.
        urls: The URLs ``DashboardServer.start`` printed.
        server: The ``DashboardServer``.
        errors: JavaScript errors the page raised (a test ends with ``assert not errors``).
        presets_dir: The user presets folder of this server.
    """

    page: Any
    urls: dict[str, str]
    server: Any
    presets_dir: Path
    errors: list[str] = field(default_factory=list)

    def api(self) -> httpx.Client:
        """A client of the REST API (paths as ``/api/state``)."""
        return httpx.Client(base_url=self.urls["api"].rsplit("/api", 1)[0], timeout=10.0)

    def close_notifications(self) -> None:
        """Close the page's notifications (headless Chromium's "Software WebGL rendering detected" covers the scene)."""
        self.page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")

    def screenshot(self, name: str, **kw: Any) -> Path:
        """``out/e2e/<name>.png``; checked not to be blank-sized."""
        SHOTS.mkdir(parents=True, exist_ok=True)
        path = SHOTS / f"{name}.png"
        self.page.screenshot(path=str(path), **kw)
        assert path.stat().st_size > 20_000, f"{path} is suspiciously small"
        return path


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    """Headless Chromium (Playwright's ``Browser``) for the test module; skipped without it (see :func:`need_browser`)."""
    need_browser()
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
    try:
        yield browser
    finally:
        browser.close()
        pw.stop()


@pytest.fixture(scope="module")
def serve_page(tmp_path_factory, chromium) -> Iterator[Callable[..., Served]]:
    """``serve_page(preset, viewport=(1440, 900), **ServeConfig fields)``: start ``petc serve`` and open its page.

    Everything it started is stopped at the end of the test module.
    """
    from ui.app import DashboardServer, ServeConfig, free_port_block

    started: list[Any] = []

    def open_page(preset: Any, *, viewport: tuple[int, int] = (1440, 900), **config: Any) -> Served:
        base = free_port_block(4)
        user = tmp_path_factory.mktemp("user")
        cfg = ServeConfig(port=base, api_port=base + 1, rerun_port=base + 2, presets_dir=user, **config)
        server = DashboardServer(preset, cfg)
        urls = server.start()
        started.append(server)
        context = chromium.new_context(viewport={"width": viewport[0], "height": viewport[1]})
        page = context.new_page()
        served = Served(page, urls, server, user)
        page.on("pageerror", lambda e: served.errors.append(str(e)))
        page.goto(urls["dashboard"])
        return served

    yield open_page
    for server in reversed(started):
        server.stop()
