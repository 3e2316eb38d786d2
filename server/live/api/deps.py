"""What routes are given: the session, the API's config and the user presets store, as typed dependencies.

A route names what it needs by type, e.g. ``def reset(session: SessionDep)``;
:func:`server.live.api.app.create_app` puts the session and the config on
``app.state``, and these functions read them from there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import Depends, Request

from server.live.api.errors import ApiError
from server.live.classroom import Classroom
from server.live.origins import OriginPolicy
from server.live.session import LiveSession
from server.schema.store import UserPresets
from server.studies.tune import TuneJob

__all__ = [
    "ApiConfig",
    "SessionDep",
    "OptionalSessionDep",
    "ConfigDep",
    "StoreDep",
    "ClassroomDep",
    "get_session",
    "get_optional_session",
    "get_config",
    "get_store",
    "get_classroom",
]


@dataclass
class ApiConfig:
    """What the API needs besides the session.

    Attributes:
        urls: Name -> URL of every part (dashboard, api, docs, rerun_viewer, ...), for ``/api/health``.
        store: The user presets folder, or None.
        rrd: Returns a session's current run as ``.rrd`` bytes (``server.live.telemetry.session_rrd``), or None.
        theory: Returns the paper's bounds beside the run's figures
            (``server.studies.bounds.LiveTheory``), or None.
        policy: The ``Host`` and ``Origin`` headers answered (``server.live.origins``);
            the default allows IP addresses and loopback names only.
        classroom: The classroom of ``petc serve --classroom`` (its routes under ``/api/sessions``), or None.
        tune: The background study of ``/api/tune`` and the dashboard's Tune tab, or None.
    """

    urls: dict[str, str] = field(default_factory=dict)
    store: UserPresets | None = None
    rrd: Callable[[LiveSession], bytes] | None = None
    theory: Callable[[], dict[str, Any] | None] | None = None
    policy: OriginPolicy = field(default_factory=OriginPolicy)
    classroom: Classroom | None = None
    tune: TuneJob | None = None


async def get_optional_session(request: Request) -> LiveSession | None:
    """The live session a route acts on: a classroom seat's (resolved with its token by the seat routes' own
    dependency, ``server.live.api.routes.sessions``), else the one the app serves; None on a classroom's
    own paths (``/api/health`` answers there too)."""
    seat_session = getattr(request.state, "session", None)
    if seat_session is not None:
        return seat_session
    return request.app.state.session


async def get_session(session: Annotated[LiveSession | None, Depends(get_optional_session)]) -> LiveSession:
    """The live session a route acts on (:func:`get_optional_session`); 404 on a classroom's own paths."""
    if session is None:
        raise ApiError(
            404,
            "this server runs a classroom: each student's session answers under /api/sessions/{code}/... "
            "with the session's token (Authorization: Bearer <token>)",
        )
    return session


async def get_config(request: Request) -> ApiConfig:
    """The app's :class:`ApiConfig`."""
    return request.app.state.config


async def get_store(config: Annotated[ApiConfig, Depends(get_config)]) -> UserPresets | None:
    """The user presets folder, or None when none is configured."""
    return config.store


async def get_classroom(config: Annotated[ApiConfig, Depends(get_config)]) -> Classroom:
    """The classroom (404 when the server runs one session, without ``--classroom``)."""
    if config.classroom is None:
        raise ApiError(404, "this server runs one session: start it with petc serve --classroom for per-student sessions")
    return config.classroom


SessionDep = Annotated[LiveSession, Depends(get_session)]
OptionalSessionDep = Annotated[LiveSession | None, Depends(get_optional_session)]
ClassroomDep = Annotated[Classroom, Depends(get_classroom)]
ConfigDep = Annotated[ApiConfig, Depends(get_config)]
StoreDep = Annotated[UserPresets | None, Depends(get_store)]
