"""The guard in front of every route: ``Host``, ``Origin`` and body size (:class:`RequestGuard`)."""

from __future__ import annotations

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.live.api.errors import ApiError, error_doc
from server.live.origins import STATE_CHANGING_METHODS, OriginPolicy

__all__ = ["MAX_BODY_BYTES", "RequestGuard", "GUARDED", "WITH_BODY"]

MAX_BODY_BYTES = 256 * 1024
"""Largest request body accepted [bytes]; a full preset is about 2 KB."""

GUARDED = {403: error_doc("Host is not this dashboard's, or a state change from another site's page (Origin)")}
"""The OpenAPI ``responses`` of every route: what the guard answers to any request."""

WITH_BODY = {
    **GUARDED,
    400: error_doc("the body could not be read as JSON (nested too deeply, say), or Content-Length is not a number"),
    413: error_doc(f"the body is over {MAX_BODY_BYTES} bytes"),
    422: error_doc("a field is refused: each problem names it and what is allowed"),
}
"""The OpenAPI ``responses`` of a route that reads a body or a query."""


class RequestGuard:
    """ASGI middleware in front of the app: ``Host``, ``Origin`` and body size, before any route.

    - ``Host`` must be allowed by ``policy`` (every request; 403);
    - ``Origin``, when present, must be the dashboard's own on POST, PUT,
      PATCH, DELETE and on a CORS preflight (403): a page of another site
      cannot change the run, even with a "simple" request that needs no
      preflight;
    - a body larger than ``max_body`` bytes answers 413 before it is read
      (``Content-Length``) or as soon as the limit is passed (chunked); what
      is read is held in memory and handed to the app, so no route reads an
      unbounded body.

    Starlette and FastAPI have no request-size limit of their own, and
    ``TrustedHostMiddleware`` knows neither origins nor this project's error
    body: hence this class.
    """

    def __init__(self, app: ASGIApp, policy: OriginPolicy, max_body: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.policy = policy
        self.max_body = int(max_body)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":  # the API has no websocket route; lifespan passes
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method = scope["method"]
        why = self.policy.host_problem(headers.get("host"))
        if why is None and (
            method in STATE_CHANGING_METHODS or (method == "OPTIONS" and "access-control-request-method" in headers)
        ):
            why = self.policy.origin_problem(headers.get("origin"), headers.get("host"))
        if why is not None:
            await ApiError(403, why)(scope, receive, send)
            return
        length = headers.get("content-length")
        if length is not None:
            if not length.isdigit():
                await ApiError(400, f"Content-Length {length[:40]!r} is not a number of bytes")(scope, receive, send)
                return
            if int(length) > self.max_body:
                await self._too_large(int(length), scope, receive, send)
                return
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body = message.get("body", b"")
            size += len(body)
            if size > self.max_body:
                await self._too_large(None, scope, receive, send)
                return
            chunks.append(body)
            if not message.get("more_body", False):
                break
        whole, delivered = b"".join(chunks), False

        async def replay() -> Message:
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": whole, "more_body": False}
            return await receive()  # what comes after the body: a disconnect

        await self.app(scope, replay, send)

    async def _too_large(self, length: int | None, scope: Scope, receive: Receive, send: Send) -> None:
        got = f"{length} bytes" if length is not None else f"more than {self.max_body} bytes"
        # Connection: close, since the rest of the body is not read.
        await ApiError(413, f"the body of {got} exceeds the limit of {self.max_body} bytes", headers={"Connection": "close"})(
            scope, receive, send
        )
