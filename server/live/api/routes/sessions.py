"""Classroom routes (``petc serve --classroom``): a student's own session, and the instructor's.

- :data:`seat_router`: every per-run route of the single-user API again,
  under ``/api/sessions/{code}/...`` (``state``, ``params``, ``reset``,
  ``run.npz``, ``runs``, ...). Each needs ``Authorization: Bearer <token>``:
  the seat's own token (everything), or the instructor's (reading only:
  ``GET``). A missing token is a 401, a wrong one (or an unknown code) a 403
  with one message, so a guess learns nothing.
- :data:`router`: ``POST /api/sessions`` (a new seat: its code and token; 503
  when the classroom is full), and with the instructor's token:
  ``GET /api/sessions`` (the table), ``POST /api/sessions/broadcast``,
  ``GET``/``PUT /api/sessions/locks``, ``POST /api/sessions/pause`` /
  ``resume`` / ``reset`` / ``end``, ``DELETE /api/sessions/{code}``.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import Field

from server.live.api.bodies import _NAME, _Body
from server.live.api.deps import ClassroomDep, StoreDep
from server.live.api.errors import ApiError, error_doc
from server.live.api.guard import GUARDED, WITH_BODY
from server.live.api.routes import downloads, params, run, runs, status
from server.live.api.routes.presets import find_preset
from server.live.classroom import Classroom, ClassroomFull, SeatNotFound

__all__ = ["router", "seat_router"]

_bearer = HTTPBearer(auto_error=False, description="the session's token (a student) or the instructor's")
_TOKEN_DOCS = {
    401: error_doc("no token: Authorization: Bearer <token>"),
    403: error_doc("a token that is not this session's (or the instructor's)"),
}
_CODE = Annotated[str, Path(min_length=1, max_length=16, pattern=r"^[A-Za-z0-9]+$", description="the session's code")]


def _token(credentials: HTTPAuthorizationCredentials | None) -> str:
    if credentials is None or not credentials.credentials:
        raise ApiError(401, "a token is needed: Authorization: Bearer <token>", headers={"WWW-Authenticate": "Bearer"})
    return credentials.credentials


async def _seat(
    request: Request,
    code: _CODE,
    classroom: ClassroomDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Resolve the seat of ``code`` for the request (``request.state.session``), or refuse."""
    token = _token(credentials)
    if classroom.is_instructor(token):
        if request.method not in ("GET", "HEAD"):
            raise ApiError(403, "the instructor's token opens a student's session read-only; broadcast to change settings")
        try:
            seat = classroom.seat(code)
        except SeatNotFound as e:
            raise ApiError(404, str(e)) from None
    else:
        try:
            seat = classroom.seat_for(code, token)
        except SeatNotFound as e:
            raise ApiError(403, str(e)) from None
        classroom.touch(seat)
    request.state.session = seat.session


seat_router = APIRouter(prefix="/api/sessions/{code}", dependencies=[Depends(_seat)], responses={**GUARDED, **_TOKEN_DOCS})
for _r in (status.router, params.router, run.router, downloads.router, runs.router):
    seat_router.include_router(_r, tags=["classroom: a student's session"])


async def _instructor(
    classroom: ClassroomDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> Classroom:
    """The classroom, if the token is the instructor's."""
    if not classroom.is_instructor(_token(credentials)):
        raise ApiError(403, "the instructor's token is needed (printed by petc serve --classroom)")
    return classroom


InstructorDep = Annotated[Classroom, Depends(_instructor)]

router = APIRouter(prefix="/api/sessions", tags=["classroom: the instructor"], responses=GUARDED)


@router.post("", status_code=201, responses={503: error_doc("the classroom is full (--max-sessions)")})
def join(classroom: ClassroomDep) -> dict[str, Any]:
    """A new student's session: its code (shown on the page) and its token (keep it: it is the session's key)."""
    try:
        seat = classroom.join()
    except ClassroomFull as e:
        raise ApiError(503, str(e)) from None
    return {"code": seat.code, "token": seat.token, "api": f"/api/sessions/{seat.code}"}


@router.get("", responses=_TOKEN_DOCS)
def table(classroom: InstructorDep) -> dict[str, Any]:
    """Every session: code, preset, sim time, transmission, max steady-state RMSE, breaches, violations, last change."""
    from server.engine.record import json_safe

    return json_safe(
        {
            "sessions": classroom.table(),
            "locks": sorted(classroom.locks),
            "max_sessions": classroom.max_sessions,
            "idle_timeout_s": classroom.idle_timeout_s,
        }
    )


class BroadcastBody(_Body):
    """A partial setting (``params``, as ``PATCH /api/params``) or a preset by name (``preset``): one of the two."""

    params: dict[str, Any] | None = Field(None, description='a partial setting, e.g. {"trigger": {"alpha": 0.05}}')
    preset: _NAME | None = Field(None, description="a shipped or user preset, loaded in every session and reset")


@router.post("/broadcast", responses={**WITH_BODY, **_TOKEN_DOCS})
def broadcast(body: BroadcastBody, classroom: InstructorDep, store: StoreDep) -> dict[str, Any]:
    """Send a partial setting or a preset to every session (past the locks); each session's answer."""
    if (body.params is None) == (body.preset is None):
        raise ApiError(422, "give either params or preset", ["<body>: give either params (a partial setting) or preset (a name)"])
    if body.preset is not None:
        results = classroom.broadcast(preset=find_preset(body.preset, store))
    else:
        results = classroom.broadcast(body=body.params)
    return {"sessions": {code: {"ok": why is None, "refused": why} for code, why in results.items()}}


class LocksBody(_Body):
    paths: list[Annotated[str, Field(strict=True, max_length=200)]] = Field(
        max_length=200, description="dotted paths of fields or sections students cannot change, e.g. trigger.h; [] unlocks"
    )


@router.get("/locks", responses=_TOKEN_DOCS)
def get_locks(classroom: ClassroomDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> dict:
    """The locked fields (any session's token, or the instructor's)."""
    token = _token(credentials)
    if not (classroom.is_instructor(token) or classroom.is_student(token)):
        raise ApiError(403, "a session's token or the instructor's is needed")
    return {"paths": sorted(classroom.locks)}


@router.put("/locks", responses={**WITH_BODY, **_TOKEN_DOCS})
def put_locks(body: LocksBody, classroom: InstructorDep) -> dict[str, Any]:
    """Lock these fields in every session (and in those that join later)."""
    classroom.set_locks(body.paths)
    return {"paths": sorted(classroom.locks)}


@router.post("/pause", responses=_TOKEN_DOCS)
def pause_all(classroom: InstructorDep) -> dict[str, Any]:
    classroom.pause_all()
    return {"ok": True}


@router.post("/resume", responses=_TOKEN_DOCS)
def resume_all(classroom: InstructorDep) -> dict[str, Any]:
    classroom.resume_all()
    return {"ok": True}


@router.post("/reset", responses=_TOKEN_DOCS)
def reset_all(classroom: InstructorDep) -> dict[str, Any]:
    classroom.reset_all()
    return {"ok": True}


@router.post("/end", responses=_TOKEN_DOCS)
def end_all(classroom: InstructorDep) -> dict[str, Any]:
    """Free every session (the students' pages say their session ended)."""
    classroom.end_all()
    return {"ok": True}


@router.delete("/{code}", responses={**_TOKEN_DOCS, 404: error_doc("no session with that code")})
def end_one(code: _CODE, classroom: InstructorDep) -> dict[str, Any]:
    """Free one session."""
    try:
        classroom.end(code)
    except SeatNotFound as e:
        raise ApiError(404, str(e)) from None
    return {"ok": True}
