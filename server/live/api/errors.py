"""The API's errors: one body for every error answer, and one exception handler per kind of error.

No route catches an exception to re-word it: a route (or what it calls)
raises, and :func:`install_handlers` maps the type to its status and body:

==============================  ======  ==============================================
raised                          status  body
==============================  ======  ==============================================
:class:`ApiError`               its own its message and problems
``PresetNotFoundError``         404     the preset error's message and problem lines
``PresetExistsError``           409     same
``FieldLocked``                 403     same (a classroom field the instructor locked)
any other ``PresetError``       422     same
``TheoryNotApplicable``         409     its message (a comparison controller runs)
:class:`CommandRefused`         422     ``"<field>: <why>"``
``RequestValidationError``      422     one line per refused field, with what it allows
``HTTPException``               its own its detail (a 400 from a too-deep body: 422)
``RecursionError``              422     "the body is nested too deeply"
anything else                   500     "internal error: <type>; the simulation goes on"
==============================  ======  ==============================================
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Receive, Scope, Send

from server.live.api.bodies import ALLOWED
from server.live.session import FieldLocked
from server.schema import PresetError, describe_error, show_value
from server.schema.store import PresetExistsError, PresetNotFoundError
from server.studies.bounds import TheoryNotApplicable

__all__ = [
    "ErrorDetail",
    "ErrorBody",
    "ApiError",
    "CommandRefused",
    "refused_as",
    "preset_error_status",
    "validation_problems",
    "error_doc",
    "install_handlers",
]

_MAX_PROBLEMS = 20  # lines of one error body; a huge refused list must not answer a huge error


class ErrorDetail(BaseModel):
    message: str = Field(description="what went wrong, in one sentence")
    problems: list[str] = Field(description="one line per problem: the field, the value, what is allowed")


class ErrorBody(BaseModel):
    """The body of every error answer (4xx, 5xx)."""

    detail: ErrorDetail


def error_doc(description: str) -> dict[str, Any]:
    """An OpenAPI ``responses`` entry: an error answer with :class:`ErrorBody`."""
    return {"model": ErrorBody, "description": description}


class ApiError(Exception):
    """An error answer: ``status`` with :class:`ErrorBody`."""

    def __init__(
        self, status: int, message: str, problems: list[str] | None = None, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.problems = list(problems or [message])  # never empty: one line per problem
        self.headers = headers

    def response(self) -> JSONResponse:
        problems = self.problems[:_MAX_PROBLEMS]
        if len(self.problems) > _MAX_PROBLEMS:
            problems.append(f"... and {len(self.problems) - _MAX_PROBLEMS} more")
        return JSONResponse(
            status_code=self.status,
            content={"detail": {"message": self.message, "problems": problems}},
            headers=self.headers,
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """As an ASGI app: answer the request with this error (used before any route runs)."""
        await self.response()(scope, receive, send)


class CommandRefused(ValueError):
    """The session refused an argument of a run command that the body's schema cannot check (422).

    Args:
        field: The body field at fault, e.g. ``torque`` (a value beyond a joint's own limit).
        message: Why, as the session said it.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


@contextmanager
def refused_as(field: str) -> Iterator[None]:
    """Raise what the session refuses (its ``ValueError``) as :class:`CommandRefused` of ``field``.

    For the session's commands that report a bad argument as a plain
    ``ValueError``; a ``PresetError`` passes unchanged.
    """
    try:
        yield
    except PresetError:
        raise
    except ValueError as e:
        raise CommandRefused(field, str(e)) from None


_PRESET_STATUS: tuple[tuple[type[PresetError], int], ...] = (
    (PresetNotFoundError, 404),
    (PresetExistsError, 409),
    (FieldLocked, 403),
)


def preset_error_status(e: PresetError) -> int:
    """404 for an unknown preset, 409 for one that exists, 422 for every other preset error."""
    return next((status for kind, status in _PRESET_STATUS if isinstance(e, kind)), 422)


def _piece(x: object) -> str:
    """One part of an error location, as text that can be sent (a surrogate key is escaped), shortened."""
    text = str(x).encode("utf-8", "backslashreplace").decode("utf-8")
    return text if len(text) <= 40 else text[:37] + "..."


def validation_problems(exc: RequestValidationError) -> list[str]:
    """One line per refused field of a request (body, query or path), as the presets' own problem lines read."""
    lines: list[str] = []
    for e in exc.errors():
        loc = list(e["loc"][1:]) or list(e["loc"])  # without "body" / "query" / "path"
        path = ""
        for x in loc:
            path += f"[{x}]" if isinstance(x, int) else (f".{_piece(x)}" if path else _piece(x))
        line = path or "<body>"
        if e["type"] not in ("missing", "extra_forbidden") and "input" in e:
            line += f" = {show_value(e['input'], 60)}"
        line += ": unknown key" if e["type"] == "extra_forbidden" else f": {describe_error(e)}"
        field_allowed = ALLOWED.get(str(loc[0])) if loc and e["type"] != "extra_forbidden" else None
        lines.append(line + (f"; allowed: {field_allowed}" if field_allowed else ""))
    return list(dict.fromkeys(lines))  # a union reports each of its branches: one line per text


_TOO_DEEP = "the body is nested too deeply"


async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
    return exc.response()


async def _preset_error(request: Request, exc: PresetError) -> JSONResponse:
    return ApiError(preset_error_status(exc), str(exc), list(exc.problems or [str(exc)])).response()


async def _not_applicable(request: Request, exc: TheoryNotApplicable) -> JSONResponse:
    return ApiError(409, str(exc)).response()


async def _refused(request: Request, exc: CommandRefused) -> JSONResponse:
    return ApiError(422, exc.message, [f"{exc.field}: {exc.message}"]).response()


async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
    problems = validation_problems(exc)
    return ApiError(422, "invalid request: " + "; ".join(problems[:3]), problems).response()


async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    if isinstance(exc.__cause__, RecursionError):  # FastAPI's 400 for a body json.loads cannot nest so deep
        return ApiError(422, _TOO_DEEP).response()
    message = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
    return ApiError(exc.status_code, message, headers=getattr(exc, "headers", None)).response()


async def _too_deep(request: Request, exc: RecursionError) -> JSONResponse:
    return ApiError(422, _TOO_DEEP).response()


async def _bug(request: Request, exc: Exception) -> JSONResponse:  # the same body, should one ever happen
    return ApiError(500, f"internal error: {type(exc).__name__}; the simulation goes on").response()


def install_handlers(app: FastAPI) -> None:
    """Register the handlers of the table above on ``app`` (each type finds its nearest handler)."""
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(PresetError, _preset_error)
    app.add_exception_handler(TheoryNotApplicable, _not_applicable)
    app.add_exception_handler(CommandRefused, _refused)
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(RecursionError, _too_deep)
    app.add_exception_handler(Exception, _bug)
