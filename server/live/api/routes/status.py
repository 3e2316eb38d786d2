"""``GET /api/health`` and ``GET /api/state``: is it up, and where the run stands."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter

from server.engine.record import json_safe
from server.live.api.deps import ConfigDep, SessionDep
from server.live.session import LiveSession

router = APIRouter(tags=["status"])


@router.get("/health")
def health(session: SessionDep, config: ConfigDep) -> dict[str, Any]:
    """Liveness, and the URL of every part of the dashboard."""
    s = session.snapshot()
    return {"status": "ok", "run_id": s.run_id, "t": s.t, "urls": config.urls}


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
        }
    )
