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

from server.live.origins import OriginPolicy
from server.live.session import LiveSession
from server.schema.store import UserPresets

__all__ = ["ApiConfig", "SessionDep", "ConfigDep", "StoreDep", "get_session", "get_config", "get_store"]


@dataclass
class ApiConfig:
    """What the API needs besides the session.

    Attributes:
        urls: Name -> URL of every part (dashboard, api, docs, rerun_viewer, ...), for ``/api/health``.
        store: The user presets folder, or None.
        rrd: Returns the current run as ``.rrd`` bytes (``server.live.telemetry``), or None.
        theory: Returns the paper's bounds beside the run's figures
            (``server.studies.bounds.LiveTheory``), or None.
        policy: The ``Host`` and ``Origin`` headers answered (``server.live.origins``);
            the default allows IP addresses and loopback names only.
    """

    urls: dict[str, str] = field(default_factory=dict)
    store: UserPresets | None = None
    rrd: Callable[[], bytes] | None = None
    theory: Callable[[], dict[str, Any] | None] | None = None
    policy: OriginPolicy = field(default_factory=OriginPolicy)


async def get_session(request: Request) -> LiveSession:
    """The live session the app serves."""
    return request.app.state.session


async def get_config(request: Request) -> ApiConfig:
    """The app's :class:`ApiConfig`."""
    return request.app.state.config


async def get_store(config: Annotated[ApiConfig, Depends(get_config)]) -> UserPresets | None:
    """The user presets folder, or None when none is configured."""
    return config.store


SessionDep = Annotated[LiveSession, Depends(get_session)]
ConfigDep = Annotated[ApiConfig, Depends(get_config)]
StoreDep = Annotated[UserPresets | None, Depends(get_store)]
