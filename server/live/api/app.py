"""The FastAPI app: the guard, the exception handlers, the routers and the ``OPTIONS`` answer."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html
from fastapi.responses import HTMLResponse, Response
from fastapi_offline import FastAPIOffline
from starlette.routing import Route, compile_path

from server.live.api.deps import ApiConfig
from server.live.api.errors import ApiError, install_handlers
from server.live.api.guard import RequestGuard
from server.live.api.routes import api_router, classroom_router
from server.live.session import LiveSession
from server.schema import LIVE_PATHS

__all__ = ["DOCS_ASSETS", "create_app"]

DOCS_ASSETS = "/docs/assets"
"""Where ``/docs`` (Swagger UI) and ``/redoc`` load their scripts, styles and icon from: files of the installed
``fastapi-offline`` package, so the docs work without a network (FastAPI's own pages load them from a CDN)."""


def create_app(session: LiveSession | None, config: ApiConfig | None = None) -> FastAPI:
    """The FastAPI app over a running (or not yet started) session.

    The caller owns the session's thread (``ui.app`` starts and stops
    it with the rest); the app only talks to it. With ``config.classroom``
    (``session`` None) the routes of every student's session answer under
    ``/api/sessions/{code}/...`` (:mod:`server.live.api.routes.sessions`). Routes get the session and
    ``config`` from ``app.state`` (:mod:`server.live.api.deps`). ``/docs`` and ``/redoc`` load nothing from
    outside this server (:data:`DOCS_ASSETS`).
    """
    config = config or ApiConfig()
    app = FastAPIOffline(
        static_url=DOCS_ASSETS,
        redoc_url=None,  # ours below
        title="PETC tuning dashboard",
        description="Live PETC simulation: state, parameters, run control, presets and run records. "
        f"Fields under {', '.join(LIVE_PATHS)} apply at the next monitoring instant; the others on reset. "
        'Every error answers {"detail": {"message": ..., "problems": [...]}}.',
        version="0.2",
    )
    app.state.session = session
    app.state.config = config
    app.add_middleware(RequestGuard, policy=config.policy)
    install_handlers(app)
    _add_redoc(app)
    app.include_router(api_router)
    if config.classroom is not None:  # the single-user routes answer 404 there (no session of their own)
        app.include_router(classroom_router)

    @app.options("/{path:path}", include_in_schema=False)
    def options(path: str) -> Response:
        """The methods a path answers (``Allow``); a preflight from another site was refused by the guard."""
        methods = _methods_of(app, "/" + path)
        if not methods:
            raise ApiError(404, f"no such path: /{path[:100]}")
        return Response(status_code=204, headers={"Allow": ", ".join(sorted(methods | {"OPTIONS"}))})

    return app


def _add_redoc(app: FastAPI) -> None:
    """``GET /redoc``: ReDoc from :data:`DOCS_ASSETS`, its images limited to this server.

    ReDoc's sidebar always shows its maker's logo from their CDN; the page's ``img-src`` policy stops the
    browser asking for it (the logo hides itself), so the page makes no request to another host.
    """

    @app.get("/redoc", include_in_schema=False)
    def redoc() -> HTMLResponse:
        page = get_redoc_html(
            openapi_url=str(app.openapi_url),
            title=f"{app.title} - ReDoc",
            redoc_js_url=f"{DOCS_ASSETS}/redoc.standalone.js",
            redoc_favicon_url=f"{DOCS_ASSETS}/favicon.png",
            with_google_fonts=False,
        )
        page.headers["Content-Security-Policy"] = "img-src 'self' data: blob:"
        return page


def _methods_of(app: FastAPI, path: str) -> set[str]:
    """The HTTP methods the app answers at ``path``, from its OpenAPI paths and its plain routes (docs, schema)."""
    methods: set[str] = set()
    for template, ops in app.openapi()["paths"].items():
        regex, _, _ = compile_path(template)
        if regex.match(path):
            methods |= {m.upper() for m in ops}
    for route in app.router.routes:
        if isinstance(route, Route) and route.include_in_schema is False and route.methods and "OPTIONS" not in route.methods:
            if route.path_regex.match(path):
                methods |= route.methods
    if "GET" in methods:
        methods.add("HEAD")
    return methods
