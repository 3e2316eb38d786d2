"""``GET /api/health`` and ``GET /api/state``: is it up, and where the run stands."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter

from server.engine.record import json_safe
from server.live.api.deps import ApiConfig, ConfigDep, OptionalSessionDep, SessionDep
from server.live.session import LiveSession

router = APIRouter(tags=["status"])


@router.get("/health")
def health(session: OptionalSessionDep, config: ConfigDep) -> dict[str, Any]:
    """Liveness in every mode (a container's probe reads it), and the URL of every part of the dashboard.

    ``mode`` is ``"single"`` (``petc serve``: one session, ``seats_in_use`` and ``max_sessions`` both 1)
    or ``"classroom"`` (``petc serve --classroom``: the seats taken and ``--max-sessions``). Where a
    session answers (the single-user server, or a seat's ``/api/sessions/{code}/health``), its ``run_id``
    and simulated time ``t`` [s] too.
    """
    body: dict[str, Any] = {"status": "ok", **_mode_of(config)}
    if session is not None:
        s = session.snapshot()
        body |= {"run_id": s.run_id, "t": s.t}
    return body | {"urls": config.urls}


def _mode_of(config: ApiConfig) -> dict[str, Any]:
    """The server's mode, the seats in use and their limit."""
    classroom = config.classroom
    if classroom is None:
        return {"mode": "single", "seats_in_use": 1, "max_sessions": 1}
    return {"mode": "classroom", "seats_in_use": len(classroom.seats()), "max_sessions": classroom.max_sessions}


@router.get("/state")
def state(session: SessionDep) -> dict[str, Any]:
    """Simulated time, settings, metrics of the run so far, achieved real-time factor."""
    return state_of(session)


def state_of(session: LiveSession) -> dict[str, Any]:
    """The body of ``GET /api/state``."""
    s = session.snapshot()
    return json_safe(
        {
            "run_id": s.run_id,
            "version": s.version,
            "t": s.t,
            "paused": s.paused,
            "done": s.done,
            "speed": None if math.isinf(s.speed) else s.speed,
            "real_time_factor": s.rtf,
            "budget_rate": s.rate,  # a classroom's shared budget: the share of the speed given (1: all)
            "events": s.events,
            "xi_norm": s.xi_norm,
            "preset": s.preset.name,
            "params": s.configured.resolved(),
            "in_force": s.preset.resolved(),
            "pending_reset": list(s.pending_reset),
            "message": s.message,
            "metrics": session.metrics(),
            "health": session.health().as_dict(),
            "loop": s.loop_runs,
            "starting": s.starting,
            "arm": s.arm.to_json() if s.arm is not None else None,  # a real arm (petc serve --robot); null: simulated
        }
    )
