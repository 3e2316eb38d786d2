"""Run commands: reset, pause, stop, resume, step, speed, kick."""

from __future__ import annotations

import math
from typing import Annotated, Any

from fastapi import APIRouter, Query

from server.live.api.bodies import KickBody, SpeedBody
from server.live.api.deps import SessionDep
from server.live.api.errors import ApiError, error_doc, refused_as
from server.live.api.guard import WITH_BODY
from server.live.session import STEP_PERIODS_MAX, LiveSession

router = APIRouter(tags=["run"])


@router.post("/reset")
def reset(session: SessionDep) -> dict[str, Any]:
    """Start the run again from t = 0 with the configured settings."""
    session.reset()
    return {"ok": True}


@router.post("/pause")
def pause(session: SessionDep) -> dict[str, Any]:
    """Hold the run where it is."""
    session.pause()
    return {"ok": True}


@router.post("/stop")
def stop(session: SessionDep) -> dict[str, Any]:
    """End the motion: on a real arm (``petc serve --robot``) at its next cycle, the run kept as it is and said
    stopped; it does not resume (``POST /api/reset`` starts a new run, the move to the start posture first).
    On a simulated arm, a pause. ``was_moving``: a real arm was moving."""
    moving = session.stop_motion("stop (REST API)")
    return {"ok": True, "was_moving": moving}


@router.post("/resume")
def resume(session: SessionDep) -> dict[str, Any]:
    """Run on, paced at the target speed. A run at its end stays finished (``"finished": true``, a message):
    ``POST /api/reset`` starts a new run."""
    if session.resume():
        return {"ok": True}
    snap = session.snapshot()
    return {
        "ok": True,
        "finished": True,
        "message": f"run {snap.run_id} is finished (t = {snap.t:g} s of {snap.preset.simulation.duration:g} s); "
        "POST /api/reset starts a new run",
    }


_REAL_ARM = {409: error_doc("the dashboard drives a real arm (petc serve --robot)")}


@router.post("/step", responses={**WITH_BODY, **_REAL_ARM})
def step(
    session: SessionDep,
    periods: Annotated[int, Query(ge=1, le=STEP_PERIODS_MAX, description=f"monitoring periods, 1-{STEP_PERIODS_MAX}")] = 1,
) -> dict[str, Any]:
    """Advance ``periods`` monitoring periods (pauses the run); 409 on a real arm."""
    _simulated_only(session, "step")
    session.step(periods)
    return {"ok": True}


@router.put("/speed", responses=WITH_BODY)
def speed(body: SpeedBody, session: SessionDep) -> dict[str, Any]:
    """Target real-time factor."""
    session.set_speed(math.inf if body.speed is None else body.speed)
    return {"ok": True}


@router.post("/kick", responses={**WITH_BODY, **_REAL_ARM})
def kick(body: KickBody, session: SessionDep) -> dict[str, Any]:
    """A short torque impulse on the arm; 409 on a real arm."""
    _simulated_only(session, "kick")
    with refused_as("torque"):  # a torque beyond a joint's limit, which the schema cannot say per joint
        session.kick(body.torque, body.duration_s)
    return {"ok": True}


def _simulated_only(session: LiveSession, what: str) -> None:
    """409 for a command a real arm refuses (``petc serve --robot``)."""
    if session.real_arm:
        raise ApiError(409, f"{what} is for a simulated arm, and this dashboard drives a real one (petc serve --robot)")
