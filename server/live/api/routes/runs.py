"""Finished runs: looping or holding at the end, the list of kept runs, their records, A/B against a pinned run."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from fastapi.responses import Response

from server.engine.record import json_safe
from server.live.api.bodies import LoopBody, PinBody
from server.live.api.deps import SessionDep
from server.live.api.errors import ApiError, error_doc
from server.live.api.guard import WITH_BODY
from server.live.api.routes.downloads import _OCTETS
from server.live.runs import NothingPinned, RunNotKept, RunSummary
from server.live.session import LiveSession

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


@router.get("/runs")
def runs(session: SessionDep) -> dict[str, Any]:
    """The last finished runs (oldest first): id, preset, settings summary, end time, metrics; and the pinned one."""
    pinned = session.pinned()
    return {
        "runs": [r.to_json() for r in session.runs.list()],
        "pinned": pinned.run_id if pinned is not None else None,
        "max_runs": session.runs.max_runs,
    }


def _kept(session: LiveSession, run_id: int) -> RunSummary:
    try:
        return session.runs.get(run_id)
    except RunNotKept as e:
        raise ApiError(404, str(e)) from None


@router.get(
    "/runs/{run_id}/run.npz",
    response_class=Response,
    responses={
        **_OCTETS,
        404: error_doc("no kept run has that id, or its record was dropped to bound memory"),
        422: error_doc("run_id is not a whole number >= 0"),
    },
)
def run_npz(run_id: Annotated[int, Path(ge=0)], session: SessionDep) -> Response:
    """A kept run's record (format of ``petc simulate --out``)."""
    run = _kept(session, run_id)
    try:
        data = run.npz_bytes()
    except RunNotKept as e:
        raise ApiError(404, str(e)) from None
    return Response(
        data,
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{run.preset}_run{run.run_id}.npz"'},
    )


_YAML = {200: {"content": {"application/x-yaml": {"schema": {"type": "string"}}}, "description": "the preset file"}}


@router.get(
    "/runs/{run_id}/preset.yaml",
    response_class=Response,
    responses={
        **_YAML,
        404: error_doc("no kept run has that id"),
        422: error_doc("run_id is not a whole number >= 0"),
    },
)
def run_preset_yaml(run_id: Annotated[int, Path(ge=0)], session: SessionDep) -> Response:
    """A kept run's settings as a preset file: ``petc simulate --preset <file>`` reproduces its metrics.

    Its description names the shipped preset it descends from and every field changed against it; its first
    lines say when it would not reproduce the run exactly (``notes`` of ``GET /api/runs``: retuned while it ran,
    kicked, cut short), header ``X-PETC-Reproduces`` ``true`` or ``false``.
    """
    run = _kept(session, run_id)
    try:
        text = run.preset_yaml()
    except RunNotKept as e:
        raise ApiError(404, str(e)) from None
    return Response(
        text,
        media_type="application/x-yaml",
        headers={
            "Content-Disposition": f'attachment; filename="{run.preset}_run{run.run_id}.yaml"',
            "X-PETC-Reproduces": "false" if run.notes else "true",
        },
    )


@router.post(
    "/runs/{run_id}/load",
    responses={**WITH_BODY, 404: error_doc("no kept run has that id"), 422: error_doc("the settings cannot run live")},
)
def load_run(run_id: Annotated[int, Path(ge=0)], session: SessionDep) -> dict[str, Any]:
    """Use a kept run's settings: load them as the current settings and reset (the Runs tab's "Use these settings")."""
    run = _kept(session, run_id)
    if run.config is None:
        raise ApiError(404, f"run {run_id} was kept without its settings")
    session.load(run.config)
    return {"ok": True, "loaded": run.config.name, "from_run": run.run_id}


def _pin(session: LiveSession, run_id: int) -> dict[str, Any]:
    try:
        run = session.pin(run_id)
    except RunNotKept as e:
        raise ApiError(404, str(e)) from None
    return {"ok": True, "pinned": run.run_id, "preset": run.preset}


@router.post("/runs/{run_id}/pin", responses={**WITH_BODY, 404: error_doc("no kept run has that id")})
def pin_run(run_id: Annotated[int, Path(ge=0)], session: SessionDep) -> dict[str, Any]:
    """Pin a kept run as A (replaces the pinned one)."""
    return _pin(session, run_id)


@router.get("/pin")
def get_pin(session: SessionDep) -> dict[str, Any]:
    """The run pinned as A (null when none), with its settings summary and metrics."""
    pinned = session.pinned()
    return {"pinned": pinned.to_json() if pinned is not None else None}


@router.post("/pin", responses={**WITH_BODY, 404: error_doc("no kept run has that id")})
def pin(body: PinBody, session: SessionDep) -> dict[str, Any]:
    """Pin a kept run as A: ``{"run_id": 3}``."""
    return _pin(session, body.run_id)


@router.delete("/pin")
def unpin(session: SessionDep) -> dict[str, Any]:
    """Pin no run as A."""
    session.unpin()
    return {"ok": True, "pinned": None}


@router.get("/compare", responses={409: error_doc("no run is pinned as A")})
def compare(session: SessionDep) -> dict[str, Any]:
    """A (the pinned run) against B (the running run, or the last finished): per metric A, B, B - A, relative change [%]."""
    try:
        return json_safe(session.compare())
    except NothingPinned as e:
        raise ApiError(409, str(e)) from None
