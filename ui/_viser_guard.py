"""The viser page behind the dashboard's ``Host`` and ``Origin`` rule (``server.live.origins``).

viser 1.1 serves its page and its websocket from one ``websockets`` server
and accepts any ``Origin``: a page of another site could open the websocket
and drive the arm, or read the scene after a DNS rebinding. viser offers no
hook for the handshake, so :func:`guarded_viser_server` gives the
``websockets.asyncio.server.serve`` call that viser makes while it starts a
check in front of viser's own request handler: an HTTP request (the page, its
files) must name an allowed ``Host``; a websocket must also come from the
dashboard's own ``Origin``. Either is refused with 403 before viser sees it.

The substitution is visible to viser's module only (``viser.infra._infra``
looks ``websockets`` up through a stand-in that differs in ``serve`` alone)
and lasts while the server starts; viser is pinned (``viser>=1.1,<1.2``) and
``tests/ui/test_serve.py`` fails if a release moves that call.
"""

from __future__ import annotations

import http
import threading
import types
from collections.abc import Awaitable, Callable, Mapping
from typing import Any

import viser
import viser.infra._infra as _infra
import websockets.asyncio.server as _ws_server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from server.live.origins import OriginPolicy

__all__ = ["guarded_viser_server", "handshake_problem"]

_ProcessRequest = Callable[[ServerConnection, Request], Awaitable[Response | None] | Response | None]
"""What ``websockets`` calls on each request before the handshake: a response refuses it, None lets it through."""

_lock = threading.Lock()  # one server starts at a time: the policy below belongs to it
_starting: OriginPolicy | None = None


def handshake_problem(policy: OriginPolicy, headers: Mapping[str, str]) -> str | None:
    """Why viser must refuse a request with these headers, or None (``headers``: a mapping, any case)."""
    host = headers.get("Host")
    why = policy.host_problem(host)
    if why is None and headers.get("Upgrade", "").lower() == "websocket":
        why = policy.origin_problem(headers.get("Origin"), host)
    return why


def _guarded_serve(
    handler: Callable[[ServerConnection], Awaitable[None]],
    *args: Any,
    process_request: _ProcessRequest | None = None,
    **kwargs: Any,
) -> _ws_server.serve:
    policy = _starting
    if policy is not None:
        viser_handler = process_request

        def process_request(connection: ServerConnection, request: Request) -> Awaitable[Response | None] | Response | None:  # noqa: F811 - wraps viser's
            why = handshake_problem(policy, request.headers)
            if why is not None:
                return connection.respond(http.HTTPStatus.FORBIDDEN, why + "\n")
            return viser_handler(connection, request) if viser_handler is not None else None

    return _ws_server.serve(handler, *args, process_request=process_request, **kwargs)


class _StandIn(types.ModuleType):
    """A module that is ``real`` except for the attributes given."""

    def __init__(self, real: types.ModuleType, **override: object) -> None:
        super().__init__(real.__name__)
        self._real, self._override = real, override

    def __getattr__(self, name: str) -> Any:  # a module's attribute: any type
        if name in ("_real", "_override"):
            raise AttributeError(name)
        return self._override[name] if name in self._override else getattr(self._real, name)


def _install() -> None:
    import websockets

    if isinstance(_infra.websockets, _StandIn):
        return
    server = _StandIn(_ws_server, serve=_guarded_serve)
    _infra.websockets = _StandIn(websockets, asyncio=_StandIn(websockets.asyncio, server=server))


def guarded_viser_server(host: str, port: int, policy: OriginPolicy, **kwargs: Any) -> viser.ViserServer:
    """``viser.ViserServer(host, port, **kwargs)`` whose page and websocket answer only ``policy``'s requests."""
    global _starting
    with _lock:
        _install()
        _starting = policy
        try:
            return viser.ViserServer(host=host, port=port, **kwargs)  # binds (and calls serve) before it returns
        finally:
            _starting = None
