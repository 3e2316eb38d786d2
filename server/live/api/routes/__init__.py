"""One ``APIRouter`` per resource, gathered under ``/api`` in :data:`api_router`.

The order of inclusion is the order of the paths in the OpenAPI document.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.live.api.guard import GUARDED
from server.live.api.routes import downloads, params, presets, run, runs, sessions, status, theory, tune

__all__ = ["api_router", "classroom_router"]

api_router = APIRouter(prefix="/api", responses=GUARDED)
api_router.include_router(status.router)
api_router.include_router(params.router)
api_router.include_router(run.router)
api_router.include_router(presets.router)
api_router.include_router(theory.router)
api_router.include_router(downloads.router)
api_router.include_router(runs.router)
api_router.include_router(tune.router)

classroom_router = APIRouter()
"""``petc serve --classroom``: the instructor's routes and every student's own session (``/api/sessions``)."""
classroom_router.include_router(sessions.router)
classroom_router.include_router(sessions.seat_router)
