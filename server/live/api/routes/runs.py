"""Finished runs: looping or holding at the end, the list of kept runs, their records, A/B against a pinned run."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.live.api.bodies import LoopBody
from server.live.api.deps import SessionDep
from server.live.api.guard import WITH_BODY

router = APIRouter(tags=["runs"])


@router.get("/loop")
def get_loop(session: SessionDep) -> dict[str, Any]:
    """Whether a finished run starts again (``loop``: true) or holds at its end with its metrics (false)."""
    return {"loop": session.snapshot().loop_runs}


@router.post("/loop", responses=WITH_BODY)
def set_loop(body: LoopBody, session: SessionDep) -> dict[str, Any]:
    """Loop runs, or hold each at its end (paused, metrics kept); ``{"loop": true}`` while a run holds starts the next."""
    session.set_loop_runs(body.loop)
    return {"ok": True, "loop": body.loop}
