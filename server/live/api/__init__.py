"""The REST API of the dashboard (FastAPI; OpenAPI at ``/docs``).

A thin edge over :class:`server.live.session.LiveSession`: routes validate, hand the
session validated settings and return what it reports. The session is the
only writer of the run, so two clients PATCHing at once are serialised by it
and neither change is lost.

Every error answers ``{"detail": {"message": "...", "problems": ["...", ...]}}``
(:class:`ErrorBody`), with one line per problem naming the field and what is
allowed, e.g. ``trigger.alpha = 1.5: must be < 1; allowed: (0, 1)``; the
simulation keeps running. Before any route runs, :class:`RequestGuard`
refuses a ``Host`` that is not the dashboard's (403, DNS rebinding), a
state-changing request from another site's page (403, ``Origin``), and a
body over :data:`MAX_BODY_BYTES` (413), without reading more of it than the
limit.

The parts, one concern each:

- :mod:`.app`: :func:`create_app`, which puts the parts together;
- :mod:`.deps`: :class:`ApiConfig` and the session, the config and the user
  presets store as ``Annotated[..., Depends(...)]`` route parameters;
- :mod:`.errors`: :class:`ApiError`, :class:`ErrorBody` and the exception
  handlers (one per kind of error; no route catches an error to re-word it);
- :mod:`.guard`: :class:`RequestGuard` (Host, Origin, body size);
- :mod:`.bodies`: the strict request bodies and the PATCH body's schema;
- :mod:`.routes`: one ``APIRouter`` per resource (status, params, run,
  presets, theory, records).
"""

from __future__ import annotations

from server.live.api.app import create_app
from server.live.api.deps import ApiConfig
from server.live.api.errors import ApiError, ErrorBody
from server.live.api.guard import MAX_BODY_BYTES, RequestGuard

__all__ = ["ApiConfig", "ApiError", "ErrorBody", "RequestGuard", "create_app", "MAX_BODY_BYTES"]
