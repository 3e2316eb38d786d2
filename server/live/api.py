"""The REST API of the dashboard (FastAPI; OpenAPI at ``/docs``).

A thin edge over :class:`server.live.session.LiveSession`: routes validate, hand the
session validated settings and return what it reports. The session is the
only writer of the run, so two clients PATCHing at once are serialised by it
and neither change is lost.

Every error answers ``{"detail": {"message": "...", "problems": ["...", ...]}}``
(:class:`ErrorBody`), with one line per problem naming the field and what is
allowed, e.g. ``trigger.alpha = 1.5: must be < 1; allowed: (0, 1)``; the
simulation keeps running. Before any route runs, :class:`RequestGuard`
refuses a ``Host`` that is not the dashboard's (403, DNS rebinding), a
state-changing request from another site's page (403, ``Origin``), and a
body over :data:`MAX_BODY_BYTES` (413), without reading more of it than the
limit.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import APIRouter, FastAPI, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Route, compile_path

from server.engine.record import json_safe
from server.live.origins import STATE_CHANGING_METHODS, OriginPolicy
from server.live.session import KICK_MAX_S, LIVE_PATHS, SPEED_MAX, SPEED_MIN, STEP_PERIODS_MAX, LiveSession
from server.schema import (
    MAX_YAML_BYTES,
    MODEL_DOF,
    TEXT_CHECK,
    Preset,
    PresetError,
    Text,
    describe_error,
    list_presets,
    load_preset,
    preset_from_upload,
    show_value,
)
from server.schema.store import NAME_PATTERN, PresetExistsError, PresetNotFoundError

__all__ = ["ApiConfig", "ApiError", "ErrorBody", "RequestGuard", "create_app", "MAX_BODY_BYTES"]

MAX_BODY_BYTES = 256 * 1024
"""Largest request body accepted [bytes]; a full preset is about 2 KB."""

_MAX_PROBLEMS = 20  # lines of one error body; a huge refused list must not answer a huge error


def shipped_names() -> list[str]:
    return [n for n, _ in list_presets()]


@dataclass
class ApiConfig:
    """What the API needs besides the session.

    Attributes:
        urls: Name -> URL of every part (dashboard, api, docs, rerun_viewer, ...), for ``/api/health``.
        store: The user presets folder (``server.schema.store.UserPresets``), or None.
        rrd: Returns the current run as ``.rrd`` bytes (``server.live.telemetry``), or None.
        theory: Returns the paper's bounds beside the run's figures
            (``server.studies.bounds.LiveTheory``), or None.
        policy: The ``Host`` and ``Origin`` headers answered (``server.live.origins``);
            the default allows IP addresses and loopback names only.
    """

    urls: dict[str, str] = field(default_factory=dict)
    store: Any = None
    rrd: Callable[[], bytes] | None = None
    theory: Callable[[], dict[str, Any] | None] | None = None
    policy: OriginPolicy = field(default_factory=OriginPolicy)


# -- errors ------------------------------------------------------------------------


class ErrorDetail(BaseModel):
    message: str = Field(description="what went wrong, in one sentence")
    problems: list[str] = Field(description="one line per problem: the field, the value, what is allowed")


class ErrorBody(BaseModel):
    """The body of every error answer (4xx, 5xx)."""

    detail: ErrorDetail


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

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        """As an ASGI app: answer the request with this error (used before any route runs)."""
        await self.response()(scope, receive, send)


def _from_preset_error(e: PresetError) -> ApiError:
    status = 404 if isinstance(e, PresetNotFoundError) else 409 if isinstance(e, PresetExistsError) else 422
    return ApiError(status, str(e), list(e.problems or [str(e)]))


def _error_doc(description: str) -> dict[str, Any]:
    return {"model": ErrorBody, "description": description}


_GUARDED = {403: _error_doc("Host is not this dashboard's, or a state change from another site's page (Origin)")}
_WITH_BODY = {
    **_GUARDED,
    400: _error_doc("the body could not be read as JSON (nested too deeply, say), or Content-Length is not a number"),
    413: _error_doc(f"the body is over {MAX_BODY_BYTES} bytes"),
    422: _error_doc("a field is refused: each problem names it and what is allowed"),
}


# -- the guard in front of every route --------------------------------------------------


class RequestGuard:
    """ASGI middleware in front of the app: ``Host``, ``Origin`` and body size, before any route.

    - ``Host`` must be allowed by ``policy`` (every request; 403);
    - ``Origin``, when present, must be the dashboard's own on POST, PUT,
      PATCH, DELETE and on a CORS preflight (403): a page of another site
      cannot change the run, even with a "simple" request that needs no
      preflight;
    - a body larger than ``max_body`` bytes answers 413 before it is read
      (``Content-Length``) or as soon as the limit is passed (chunked); what
      is read is held in memory and handed to the app, so no route reads an
      unbounded body.

    Starlette and FastAPI have no request-size limit of their own, and
    ``TrustedHostMiddleware`` knows neither origins nor this project's error
    body: hence this class.
    """

    def __init__(self, app: Any, policy: OriginPolicy, max_body: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.policy = policy
        self.max_body = int(max_body)

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":  # the API has no websocket route; lifespan passes
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method = scope["method"]
        why = self.policy.host_problem(headers.get("host"))
        if why is None and (
            method in STATE_CHANGING_METHODS or (method == "OPTIONS" and "access-control-request-method" in headers)
        ):
            why = self.policy.origin_problem(headers.get("origin"), headers.get("host"))
        if why is not None:
            await ApiError(403, why)(scope, receive, send)
            return
        length = headers.get("content-length")
        if length is not None:
            if not length.isdigit():
                await ApiError(400, f"Content-Length {length[:40]!r} is not a number of bytes")(scope, receive, send)
                return
            if int(length) > self.max_body:
                await self._too_large(int(length), scope, receive, send)
                return
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body = message.get("body", b"")
            size += len(body)
            if size > self.max_body:
                await self._too_large(None, scope, receive, send)
                return
            chunks.append(body)
            if not message.get("more_body", False):
                break
        whole, delivered = b"".join(chunks), False

        async def replay() -> dict[str, Any]:
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": whole, "more_body": False}
            return await receive()  # what comes after the body: a disconnect

        await self.app(scope, replay, send)

    async def _too_large(self, length: int | None, scope: dict[str, Any], receive: Any, send: Any) -> None:
        got = f"{length} bytes" if length is not None else f"more than {self.max_body} bytes"
        # Connection: close, since the rest of the body is not read.
        await ApiError(413, f"the body of {got} exceeds the limit of {self.max_body} bytes", headers={"Connection": "close"})(
            scope, receive, send
        )


# -- request bodies ---------------------------------------------------------------------

_Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
_JOINTS = sorted(set(MODEL_DOF.values()))


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SpeedBody(_Body):
    speed: Annotated[_Finite, Field(ge=SPEED_MIN, le=SPEED_MAX)] | None = Field(
        description=f"target real-time factor in [{SPEED_MIN}, {SPEED_MAX}]; null: as fast as possible",
        json_schema_extra={"allowed": f"a number in [{SPEED_MIN:g}, {SPEED_MAX:g}], or null for as fast as possible"},
    )


class KickBody(_Body):
    torque: Annotated[list[_Finite], Field(min_length=_JOINTS[0], max_length=_JOINTS[-1])] | None = Field(
        None,
        description="[N m] one per joint, each within its torque limit; null: a quarter of each torque limit, alternating in sign",
        json_schema_extra={
            "allowed": f"{'/'.join(map(str, _JOINTS))} numbers [N m], each within the joint's torque limit, or null"
        },
    )
    duration_s: Annotated[_Finite, Field(gt=0, le=KICK_MAX_S)] = Field(
        0.05, description=f"[s] in (0, {KICK_MAX_S:g}]", json_schema_extra={"allowed": f"(0, {KICK_MAX_S:g}] s"}
    )


# The pattern before the text check: pydantic leaves a pattern after a validator out of the JSON schema.
_NAME = Annotated[str, Field(strict=True, pattern=f"^{NAME_PATTERN}$", min_length=1, max_length=64), TEXT_CHECK]
_NAME_ALLOWED = f"{NAME_PATTERN}: 1 to 64 ASCII letters, digits, '_', '.', '-', starting with a letter or digit"


class SaveBody(_Body):
    name: _NAME = Field(
        description="file stem in the user presets folder: letters, digits, '_', '-', '.' (not a shipped preset's name)",
        json_schema_extra={"allowed": _NAME_ALLOWED},
    )
    overwrite: StrictBool = Field(False, description="replace an existing user preset of that name")


class LoadBody(_Body):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"minProperties": 1, "maxProperties": 1})

    # Not nullable: give exactly one of the two.
    name: _NAME = Field(
        None, description="a shipped or user preset to load (resets the run)", json_schema_extra={"allowed": _NAME_ALLOWED}
    )
    yaml: Annotated[Text, Field(max_length=MAX_YAML_BYTES)] = Field(
        None,
        description="preset YAML text to load instead (resets the run)",
        json_schema_extra={"allowed": f"at most {MAX_YAML_BYTES} bytes of YAML"},
    )

    @model_validator(mode="after")
    def _one(self) -> LoadBody:
        if (self.name is None) == (self.yaml is None):
            raise ValueError("give exactly one of name or yaml")
        return self


def _piece(x: Any) -> str:
    """One part of an error location, as text that can be sent (a surrogate key is escaped), shortened."""
    text = str(x).encode("utf-8", "backslashreplace").decode("utf-8")
    return text if len(text) <= 40 else text[:37] + "..."


def _allowed_by_field() -> dict[str, str]:
    out = {"periods": f"a whole number in [1, {STEP_PERIODS_MAX}]", "overwrite": "true, false"}
    for model in (SpeedBody, KickBody, SaveBody, LoadBody):
        for name, fi in model.model_fields.items():
            extra = fi.json_schema_extra if isinstance(fi.json_schema_extra, dict) else {}
            if "allowed" in extra:
                out[name] = str(extra["allowed"])
    return out


_ALLOWED = _allowed_by_field()
"""Request field name -> what it allows, for the problem lines."""


def _validation_problems(exc: RequestValidationError) -> list[str]:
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
        field_allowed = _ALLOWED.get(str(loc[0])) if loc and e["type"] != "extra_forbidden" else None
        lines.append(line + (f"; allowed: {field_allowed}" if field_allowed else ""))
    return list(dict.fromkeys(lines))  # a union reports each of its branches: one line per text


# -- the app ---------------------------------------------------------------------------------


def _state(session: LiveSession) -> dict[str, Any]:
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
            "events": s.events,
            "xi_norm": s.xi_norm,
            "preset": s.preset.name,
            "params": s.configured.resolved(),
            "in_force": s.preset.resolved(),
            "pending_reset": list(s.pending_reset),
            "message": s.message,
            "metrics": session.metrics(),
        }
    )


def _inline(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` with its ``$defs`` references replaced by their content (the preset schema has no cycle)."""
    defs = schema.get("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return walk({**defs[ref.rsplit("/", 1)[1]], **{k: v for k, v in node.items() if k != "$ref"}})
            return {k: walk(v) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(schema)


def _partial(node: Any) -> Any:
    """A schema of which every part is optional: what a PATCH body may hold."""
    if isinstance(node, dict):
        out = {k: _partial(v) for k, v in node.items() if k not in ("required", "discriminator", "default")}
        if "oneOf" in out:  # a partial section may fit several kinds
            out["anyOf"] = out.pop("oneOf")
        return out
    if isinstance(node, list):
        return [_partial(v) for v in node]
    return node


def patch_schema() -> dict[str, Any]:
    """JSON schema of a ``PATCH /api/params`` body: the preset's, every field optional, no other key."""
    schema = _partial(_inline(Preset.model_json_schema()))
    schema["description"] = (
        'a partial preset, e.g. {"trigger": {"alpha": 0.05}}; merged into the configured one and validated '
        "whole (GET /api/schema has the full preset's schema)"
    )
    return schema


def create_app(session: LiveSession, config: ApiConfig | None = None) -> FastAPI:
    """The FastAPI app over a running (or not yet started) session.

    The caller owns the session's thread (``ui.app`` starts and stops
    it with the rest); the app only talks to it.
    """
    config = config or ApiConfig()
    app = FastAPI(
        title="PETC tuning dashboard",
        description="Live PETC simulation: state, parameters, run control, presets and run records. "
        f"Fields under {', '.join(LIVE_PATHS)} apply at the next monitoring instant; the others on reset. "
        'Every error answers {"detail": {"message": ..., "problems": [...]}}.',
        version="0.2",
    )
    app.add_middleware(RequestGuard, policy=config.policy)
    api = APIRouter(prefix="/api", responses=_GUARDED)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return exc.response()

    @app.exception_handler(PresetError)
    async def _preset_error(request: Request, exc: PresetError) -> JSONResponse:
        return _from_preset_error(exc).response()

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        problems = _validation_problems(exc)
        return ApiError(422, "invalid request: " + "; ".join(problems[:3]), problems).response()

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if isinstance(exc.__cause__, RecursionError):  # FastAPI's 400 for a body json.loads cannot nest so deep
            return ApiError(422, "the body is nested too deeply").response()
        message = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
        return ApiError(exc.status_code, message, headers=getattr(exc, "headers", None)).response()

    @app.exception_handler(RecursionError)
    async def _too_deep(request: Request, exc: RecursionError) -> JSONResponse:
        return ApiError(422, "the body is nested too deeply").response()

    @app.exception_handler(Exception)
    async def _bug(request: Request, exc: Exception) -> JSONResponse:  # the same body, should one ever happen
        return ApiError(500, f"internal error: {type(exc).__name__}; the simulation goes on").response()

    @api.get("/health", tags=["status"])
    def health() -> dict[str, Any]:
        """Liveness, and the URL of every part of the dashboard."""
        s = session.snapshot()
        return {"status": "ok", "run_id": s.run_id, "t": s.t, "urls": config.urls}

    @api.get("/state", tags=["status"])
    def state() -> dict[str, Any]:
        """Simulated time, settings, metrics of the run so far, achieved real-time factor."""
        return _state(session)

    @api.get("/schema", tags=["params"])
    def schema() -> dict[str, Any]:
        """JSON schema of a preset (and of the PATCH body, every field optional)."""
        return Preset.model_json_schema()

    @api.get("/params", tags=["params"])
    def get_params() -> dict[str, Any]:
        """The configured settings: the full resolved preset (pending reset-only changes included)."""
        return json_safe(session.snapshot().configured.resolved())

    patch_doc = {
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": patch_schema(), "example": {"trigger": {"alpha": 0.05}}}},
        }
    }

    @api.patch("/params", tags=["params"], openapi_extra=patch_doc, responses=_WITH_BODY)
    async def patch_params(request: Request) -> dict[str, Any]:
        """Change settings with a partial nested body, e.g. ``{"trigger": {"alpha": 0.05}}``.

        Live fields apply at the next monitoring instant, the others on reset
        (listed in ``pending_reset``). 422 names each bad field and the allowed range.
        """
        snap = session.patch(_json(await request.body()))
        return json_safe(
            {"version": snap.version, "params": snap.configured.resolved(), "pending_reset": list(snap.pending_reset)}
        )

    @api.post("/reset", tags=["run"])
    def reset() -> dict[str, Any]:
        """Start the run again from t = 0 with the configured settings."""
        session.reset()
        return {"ok": True}

    @api.post("/pause", tags=["run"])
    def pause() -> dict[str, Any]:
        """Hold the run where it is."""
        session.pause()
        return {"ok": True}

    @api.post("/resume", tags=["run"])
    def resume() -> dict[str, Any]:
        """Run on, paced at the target speed."""
        session.resume()
        return {"ok": True}

    @api.post("/step", tags=["run"], responses=_WITH_BODY)
    def step(
        periods: Annotated[int, Query(ge=1, le=STEP_PERIODS_MAX, description=f"monitoring periods, 1-{STEP_PERIODS_MAX}")] = 1,
    ) -> dict[str, Any]:
        """Advance ``periods`` monitoring periods (pauses the run)."""
        session.step(periods)
        return {"ok": True}

    @api.put("/speed", tags=["run"], responses=_WITH_BODY)
    def speed(body: SpeedBody) -> dict[str, Any]:
        """Target real-time factor."""
        session.set_speed(math.inf if body.speed is None else body.speed)
        return {"ok": True}

    @api.post("/kick", tags=["run"], responses=_WITH_BODY)
    def kick(body: KickBody) -> dict[str, Any]:
        """A short torque impulse on the arm."""
        try:
            session.kick(body.torque, body.duration_s)
        except ValueError as e:  # a torque beyond a joint's limit, which the schema cannot say per joint
            raise ApiError(422, str(e), [f"torque: {e}"]) from None
        return {"ok": True}

    @api.get("/presets", tags=["presets"])
    def presets() -> dict[str, Any]:
        """Shipped and user presets: name and description."""
        user = config.store.list() if config.store is not None else []
        return {
            "shipped": [{"name": n, "description": d} for n, d in list_presets()],
            "user": [{"name": n, "description": d} for n, d in user],
        }

    def _find(name: str) -> Preset:
        """A shipped or user preset by name (never a path: names come from the URL or a body)."""
        if name in shipped_names():
            return load_preset(name)
        if config.store is None:
            raise PresetNotFoundError(f"unknown preset {name!r}; available: {', '.join(shipped_names())}")
        return config.store.load(name)  # checks the name: no paths from a URL

    @api.get(
        "/presets/{name}",
        tags=["presets"],
        response_class=Response,
        responses={
            200: {
                "content": {"application/yaml": {"schema": {"type": "object", "description": "a preset (GET /api/schema)"}}},
                "description": "the preset's YAML",
            },
            404: _error_doc("no shipped or user preset of that name"),
            422: _error_doc("not a preset name, or the file is not a valid preset"),
        },
    )
    def preset_yaml(name: Annotated[str, Path(pattern=f"^{NAME_PATTERN}$", max_length=64)]) -> Response:
        """A shipped or user preset as YAML."""
        return Response(_find(name).to_yaml(), media_type="application/yaml")

    @api.post(
        "/presets",
        tags=["presets"],
        status_code=201,
        responses={
            **_WITH_BODY,
            409: _error_doc("a user preset of that name exists: send overwrite: true to replace it"),
            503: _error_doc("no user presets folder is configured"),
        },
    )
    def save_preset(body: SaveBody) -> dict[str, Any]:
        """Save the configured settings as a user preset (never into the shipped presets)."""
        if config.store is None:
            raise ApiError(503, "no user presets folder is configured")
        path = config.store.save(session.snapshot().configured, body.name, overwrite=body.overwrite)
        return {"name": path.stem, "path": str(path)}

    @api.post("/load", tags=["presets"], responses={**_WITH_BODY, 404: _error_doc("no shipped or user preset of that name")})
    def load(body: LoadBody) -> dict[str, Any]:
        """Replace all settings with a preset (by name, or YAML text) and reset."""
        if body.name is not None:
            preset = _find(body.name)
        else:
            preset = preset_from_upload(body.yaml.encode("utf-8"), source="upload")
        session.load(preset)
        return {"ok": True, "preset": preset.name}

    @api.get(
        "/theory",
        tags=["status"],
        responses={
            409: _error_doc("a comparison controller is running, or the run has no two monitoring instants yet"),
            503: _error_doc("the theory is not enabled in this server"),
        },
    )
    def theory() -> dict[str, Any]:
        """The paper's bounds (eps_bar, a, l_1, nu, h*) for the settings in force, beside what the run measured.

        Model constants are sampled estimates (not guaranteed bounds); r and
        a_0, which the derivation leaves open, are the values the run implies.
        """
        if config.theory is None:
            raise ApiError(503, "the theory is not enabled in this server")
        try:
            out = config.theory()
        except ValueError as e:  # TheoryNotApplicable: a comparison controller is running
            raise ApiError(409, str(e)) from None
        if out is None:
            raise ApiError(409, "the run has no two monitoring instants yet; resume or step it")
        return json_safe(out)

    _octets = {
        200: {
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
            "description": "the file",
        }
    }

    @api.get("/run.npz", tags=["records"], response_class=Response, responses=_octets)
    def run_npz() -> Response:
        """The current run's record (format of ``petc simulate --out``, plus ``param_changes``)."""
        s = session.snapshot()
        return Response(
            session.export_npz(),
            media_type="application/octet-stream",
            headers={"Content-Disposition": f'attachment; filename="{s.preset.name}_run{s.run_id}.npz"'},
        )

    @api.get(
        "/run.rrd",
        tags=["records"],
        response_class=Response,
        responses={**_octets, 503: _error_doc("rerun is not enabled in this server")},
    )
    def run_rrd() -> Response:
        """The current run as a rerun recording (open it with ``rerun run.rrd``)."""
        if config.rrd is None:
            raise ApiError(503, "rerun is not enabled in this server")
        s = session.snapshot()
        return Response(
            config.rrd(),
            media_type="application/octet-stream",
            headers={"Content-Disposition": f'attachment; filename="{s.preset.name}_run{s.run_id}.rrd"'},
        )

    app.include_router(api)

    @app.options("/{path:path}", include_in_schema=False)
    def options(path: str) -> Response:
        """The methods a path answers (``Allow``); a preflight from another site was refused by the guard."""
        methods = _methods_of(app, "/" + path)
        if not methods:
            raise ApiError(404, f"no such path: /{path[:100]}")
        return Response(status_code=204, headers={"Allow": ", ".join(sorted(methods | {"OPTIONS"}))})

    return app


def _methods_of(app: FastAPI, path: str) -> set[str]:
    """The HTTP methods the app answers at ``path``, from its OpenAPI paths and its plain routes (docs, schema)."""
    methods: set[str] = set()
    for template, ops in app.openapi()["paths"].items():
        regex, _, _ = compile_path(template)
        if regex.match(path):
            methods |= {m.upper() for m in ops}
    for route in app.router.routes:
        if isinstance(route, Route) and route.include_in_schema is False and route.methods and "OPTIONS" not in route.methods:
            if route.path_regex.match(path):
                methods |= route.methods
    if "GET" in methods:
        methods.add("HEAD")
    return methods


def _json(raw: bytes) -> Any:
    """A JSON body (already bounded by :class:`RequestGuard`), refused in one line if it is not JSON."""
    if not raw.strip():
        raise ApiError(422, 'empty body; send JSON such as {"trigger": {"alpha": 0.05}}')
    try:
        return json.loads(raw)
    except RecursionError:
        raise ApiError(422, "the body is nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ApiError(422, f"the body is not valid JSON: {str(e)[:200]}") from None
