"""Fixtures of the page's tests: a bare viser server, and ``petc serve`` driven by Debian's Chromium.

The browser tests use :func:`serve_page`: it starts a ``DashboardServer`` on
a free block of ports and opens its page in headless Chromium through
Playwright (``executable_path`` only: never ``playwright install``, which
downloads a browser and fails offline). Without ``/usr/bin/chromium`` or
playwright they are skipped, unless ``PETC_REQUIRE_BROWSER=1`` (CI sets it),
which turns the skip into a failure. Screenshots go to ``out/e2e/`` for a
person to look at (take them with the ``screenshot`` fixture).

One Chromium serves the whole test session; each page gets a browser context
of its own (:func:`new_page`). The pages open with the 3D scene drawn at
:data:`SCENE_DPR`: the tests read the page's GUI, charts and the REST API,
never the scene's pixels, and on a CI machine without a GPU the scene's
software WebGL at full resolution took most of the page's time.
"""

from __future__ import annotations

import os
import socket
import warnings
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
SCENE_DPR = 0.25
"""The 3D scene's pixel ratio in the tests' pages (viser's ``fixedDpr`` dev setting).

Headless Chromium without a GPU renders the scene's WebGL in software
(SwiftShader); at the page's own ratio (1: viser's adaptive ratio stays there)
it drew about 1.5 frames a second, took the GPU process half a core, and every
click on the page waited seconds for it on a loaded 2-core machine. At 0.25 the
scene has 1/16 of the pixels and is otherwise the same (same meshes, same
updates, same canvas size in the layout). The ``screenshot`` fixture draws it
at the page's own ratio for the picture.
"""


def _page_url(url: str) -> str:
    """``url`` with viser's ``fixedDpr=SCENE_DPR`` added to its query (the dashboard's, the instructor's page)."""
    return f"{url}{'&' if '?' in url else '?'}fixedDpr={SCENE_DPR}"


_SCENE_AT_JS = """async (dpr) => {
    // The scene at pixel ratio dpr: set it, wait for the canvas to take its size, then for a frame drawn at it.
    const tp = window.__viserTestpoints || {}, c = (window.__viserMutable || {}).canvas;  // (the charts have canvases too)
    if (!tp.devSettings || !tp.rendererInfo || !c) return "";  // no viser scene on this page
    tp.devSettings.set({fixedDpr: dpr});
    const end = performance.now() + 20000, tick = () => new Promise((r) => setTimeout(r, 50));
    while (!(c.clientWidth > 0 && Math.abs(c.width - Math.round(c.clientWidth * dpr)) <= 1)) {
        if (performance.now() > end) return `the scene's canvas is ${c.width} px wide, not ${c.clientWidth * dpr}`;
        await tick();
    }
    const frame = tp.rendererInfo.render.frame;
    while (tp.rendererInfo.render.frame <= frame) {
        if (performance.now() > end) return "no frame drawn at that size";
        await tick();
    }
    return "";
}"""


def _screenshot(page: Any, path: Path | str, **kw: Any) -> Path:
    """``page.screenshot(path=path, **kw)`` with the 3D scene drawn at the browser's own pixel ratio (the
    page's default, as the pictures were always taken), then back to :data:`SCENE_DPR`.

    A scene that does not redraw within 20 s is taken as it is (a warning says so): the picture is for a
    person, not what the test checks."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    why = page.evaluate(_SCENE_AT_JS, page.evaluate("() => window.devicePixelRatio"))
    if why:
        warnings.warn(f"{path.name}: the scene is not redrawn at full resolution ({why})", stacklevel=2)
    try:
        page.screenshot(path=str(path), **{"timeout": 120_000, **kw})  # at full resolution, slow on a loaded machine
    finally:
        page.evaluate(
            "(dpr) => { const tp = window.__viserTestpoints; tp && tp.devSettings && tp.devSettings.set({fixedDpr: dpr}); }",
            SCENE_DPR,
        )
    return path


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
        return httpx.Client(base_url=self.urls["api"].rsplit("/api", 1)[0], timeout=30.0)  # a loaded machine answers late

    def close_notifications(self) -> None:
        """Close the page's notifications (headless Chromium's "Software WebGL rendering detected" covers the scene)."""
        self.page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")

    def screenshot(self, name: str, **kw: Any) -> Path:
        """``out/e2e/<name>.png``; checked not to be blank-sized."""
        path = _screenshot(self.page, SHOTS / f"{name}.png", **kw)
        assert path.stat().st_size > 20_000, f"{path} is suspiciously small"
        return path


def launch_chromium(executable: str = CHROMIUM) -> Iterator[Any]:
    """Yield headless Chromium (Playwright's ``Browser``) started from ``executable``, closed after; skipped
    without a browser (see :func:`need_browser`). The fixtures' body (tests/robot/ starts it niced)."""
    need_browser()
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    browser = pw.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
    try:
        yield browser
    finally:
        browser.close()
        pw.stop()


@pytest.fixture(scope="session")
def chromium() -> Iterator[Any]:
    """Headless Chromium, one for the test session (each page gets its own context)."""
    yield from launch_chromium()


@pytest.fixture
def screenshot() -> Callable[..., Path]:
    """``screenshot(page, path, **page.screenshot options)``: the page with its 3D scene at full resolution."""
    return _screenshot


@pytest.fixture(scope="module")
def new_page(chromium) -> Iterator[Callable[..., Any]]:
    """``new_page(url, viewport=(1440, 900), errors=None)``: a Playwright page on ``url``, the scene at
    :data:`SCENE_DPR`, in a browser context of its own (its own localStorage: another user); the page's
    JavaScript errors are appended to ``errors``. The contexts are closed at the end of the test module."""
    contexts: list[Any] = []

    def open_page(url: str, *, viewport: tuple[int, int] = (1440, 900), errors: list[str] | None = None) -> Any:
        context = chromium.new_context(viewport={"width": viewport[0], "height": viewport[1]})
        contexts.append(context)
        page = context.new_page()
        if errors is not None:
            page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(_page_url(url))
        return page

    yield open_page
    for context in reversed(contexts):
        context.close()


@pytest.fixture(scope="module")
def serve_page(tmp_path_factory, new_page) -> Iterator[Callable[..., Served]]:
    """``serve_page(preset, viewport=(1440, 900), **ServeConfig fields)``: start ``petc serve`` and open its page
    (see :func:`new_page`).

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
        errors: list[str] = []
        page = new_page(urls["dashboard"], viewport=viewport, errors=errors)
        return Served(page, urls, server, user, errors)

    yield open_page
    for server in reversed(started):
        server.stop()
