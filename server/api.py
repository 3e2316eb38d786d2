"""The REST API of the dashboard (FastAPI; OpenAPI at ``/docs``).

A thin edge over :class:`server.live.LiveSession`: routes validate, hand the
session validated settings and return what it reports. The session is the
only writer of the run, so two clients PATCHing at once are serialised by it
and neither change is lost.

Errors: a refused setting answers 422 with
``{"detail": {"message": "...", "problems": ["trigger.alpha = 1.5: must be < 1; allowed: (0, 1)", ...]}}``,
naming each field and the allowed range; the simulation keeps running.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable

from fastapi import APIRouter, FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field

from .live import LIVE_PATHS, SPEED_MAX, SPEED_MIN, LiveSession
from .preset_store import PresetExistsError, PresetNotFoundError
from .presets import Preset, PresetError, list_presets, load_preset, preset_from_upload
from .record import json_safe


def shipped_names() -> list[str]:
    return [n for n, _ in list_presets()]

__all__ = ["ApiConfig", "create_app", "MAX_BODY_BYTES"]

MAX_BODY_BYTES = 256 * 1024
"""Largest request body accepted [bytes]; a full preset is about 2 KB."""


@dataclass
class ApiConfig:
    """What the API needs besides the session.

    Attributes:
        urls: Name -> URL of every part (dashboard, api, docs, rerun_viewer, ...), for ``/api/health``.
        store: The user presets folder (``server.preset_store.UserPresets``), or None.
        rrd: Returns the current run as ``.rrd`` bytes (``server.telemetry``), or None.
        theory: Returns the paper's bounds beside the run's figures
            (``server.bounds.LiveTheory``), or None.
    """

    urls: dict[str, str] = field(default_factory=dict)
    store: Any = None
    rrd: Callable[[], bytes] | None = None
    theory: Callable[[], dict[str, Any] | None] | None = None


def _problem(e: Exception, status: int = 422) -> HTTPException:
    problems = list(getattr(e, "problems", None) or [str(e)])
    return HTTPException(status_code=status, detail={"message": str(e), "problems": problems})


async def _json_body(request: Request) -> Any:
    raw = await request.body()
    if len(raw) > MAX_BODY_BYTES:
        raise HTTPException(413, detail={"message": f"body of {len(raw)} bytes exceeds the limit of {MAX_BODY_BYTES} bytes", "problems": []})
    if not raw.strip():
        raise HTTPException(422, detail={"message": "empty body; send JSON such as {\"trigger\": {\"alpha\": 0.05}}", "problems": []})
    try:
        return json.loads(raw)
    except RecursionError:
        raise HTTPException(422, detail={"message": "the body is nested too deeply", "problems": []}) from None
    except (ValueError, UnicodeDecodeError) as e:
        raise HTTPException(422, detail={"message": f"the body is not valid JSON: {e}", "problems": []}) from None


class SpeedBody(BaseModel):
    speed: float | None = Field(
        description=f"target real-time factor in [{SPEED_MIN}, {SPEED_MAX}]; null: as fast as possible"
    )


class KickBody(BaseModel):
    torque: list[float] | None = Field(None, description="[N m] per joint; null: a quarter of each torque limit, alternating in sign")
    duration_s: float = Field(0.05, description="[s] in (0, 1]")


class SaveBody(BaseModel):
    name: str = Field(description="file stem in the user presets folder: letters, digits, '_', '-', '.'")
    overwrite: bool = Field(False, description="replace an existing user preset of that name")


class LoadBody(BaseModel):
    name: str | None = Field(None, description="a shipped or user preset to load (resets the run)")
    yaml: str | None = Field(None, description="preset YAML text to load instead (resets the run)")


def _state(session: LiveSession, config: ApiConfig) -> dict[str, Any]:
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


def create_app(session: LiveSession, config: ApiConfig | None = None) -> FastAPI:
    """The FastAPI app over a running (or not yet started) session.

    The caller owns the session's thread (``server.serve`` starts and stops
    it with the rest); the app only talks to it.
    """
    config = config or ApiConfig()
    app = FastAPI(
        title="PETC tuning dashboard",
        description="Live PETC simulation: state, parameters, run control, presets and run records. "
        f"Fields under {', '.join(LIVE_PATHS)} apply at the next monitoring instant; the others on reset.",
        version="0.2",
    )
    api = APIRouter(prefix="/api")

    @api.get("/health", tags=["status"])
    def health() -> dict[str, Any]:
        """Liveness, and the URL of every part of the dashboard."""
        s = session.snapshot()
        return {"status": "ok", "run_id": s.run_id, "t": s.t, "urls": config.urls}

    @api.get("/state", tags=["status"])
    def state() -> dict[str, Any]:
        """Simulated time, settings, metrics of the run so far, achieved real-time factor."""
        return _state(session, config)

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
            "content": {
                "application/json": {
                    "schema": {"type": "object", "description": "a partial preset (see GET /api/schema)"},
                    "example": {"trigger": {"alpha": 0.05}},
                }
            },
        }
    }

    @api.patch("/params", tags=["params"], openapi_extra=patch_doc)
    async def patch_params(request: Request) -> dict[str, Any]:
        """Change settings with a partial nested body, e.g. ``{"trigger": {"alpha": 0.05}}``.

        Live fields apply at the next monitoring instant, the others on reset
        (listed in ``pending_reset``). 422 names each bad field and the allowed range.
        """
        body = await _json_body(request)
        try:
            snap = session.patch(body)
        except PresetError as e:
            raise _problem(e) from None
        return json_safe({"version": snap.version, "params": snap.configured.resolved(), "pending_reset": list(snap.pending_reset)})

    @api.post("/reset", tags=["run"])
    def reset() -> dict[str, Any]:
        """Start the run again from t = 0 with the configured settings."""
        session.reset()
        return {"ok": True}

    @api.post("/pause", tags=["run"])
    def pause() -> dict[str, Any]:
        session.pause()
        return {"ok": True}

    @api.post("/resume", tags=["run"])
    def resume() -> dict[str, Any]:
        session.resume()
        return {"ok": True}

    @api.post("/step", tags=["run"])
    def step(periods: int = 1) -> dict[str, Any]:
        """Advance ``periods`` monitoring periods (pauses the run)."""
        try:
            session.step(periods)
        except ValueError as e:
            raise _problem(e) from None
        return {"ok": True}

    @api.put("/speed", tags=["run"])
    def speed(body: SpeedBody) -> dict[str, Any]:
        """Target real-time factor."""
        try:
            session.set_speed(math.inf if body.speed is None else body.speed)
        except ValueError as e:
            raise _problem(e) from None
        return {"ok": True}

    @api.post("/kick", tags=["run"])
    def kick(body: KickBody) -> dict[str, Any]:
        """A short torque impulse on the arm."""
        try:
            session.kick(body.torque, body.duration_s)
        except ValueError as e:
            raise _problem(e) from None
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
        try:
            if name in shipped_names():
                return load_preset(name)
            if config.store is None:
                raise PresetNotFoundError(f"unknown preset {name!r}; available: {', '.join(shipped_names())}")
            return config.store.load(name)  # checks the name: no paths from a URL
        except PresetNotFoundError as e:
            raise _problem(e, 404) from None
        except PresetError as e:
            raise _problem(e) from None

    @api.get("/presets/{name}", tags=["presets"], response_class=Response)
    def preset_yaml(name: str) -> Response:
        """A shipped or user preset as YAML."""
        return Response(_find(name).to_yaml(), media_type="application/yaml")

    @api.post("/presets", tags=["presets"], status_code=201)
    def save_preset(body: SaveBody) -> dict[str, Any]:
        """Save the configured settings as a user preset (never into the shipped presets)."""
        if config.store is None:
            raise HTTPException(503, detail={"message": "no user presets folder is configured", "problems": []})
        try:
            path = config.store.save(session.snapshot().configured, body.name, overwrite=body.overwrite)
        except PresetError as e:
            raise _problem(e, 409 if isinstance(e, PresetExistsError) else 422) from None
        return {"name": path.stem, "path": str(path)}

    @api.post("/load", tags=["presets"])
    def load(body: LoadBody) -> dict[str, Any]:
        """Replace all settings with a preset (by name, or YAML text) and reset."""
        if (body.name is None) == (body.yaml is None):
            raise HTTPException(422, detail={"message": "give exactly one of name or yaml", "problems": []})
        if body.name is not None:
            preset = _find(body.name)
        else:
            if len(body.yaml.encode()) > MAX_BODY_BYTES:
                raise HTTPException(413, detail={"message": f"yaml exceeds {MAX_BODY_BYTES} bytes", "problems": []})
            try:
                preset = preset_from_upload(body.yaml.encode("utf-8"), source="upload")
            except PresetError as e:
                raise _problem(e) from None
        session.load(preset)
        return {"ok": True, "preset": preset.name}

    @api.get("/theory", tags=["status"])
    def theory() -> dict[str, Any]:
        """The paper's bounds (eps_bar, a, l_1, nu, h*) for the settings in force, beside what the run measured.

        Model constants are sampled estimates (not guaranteed bounds); r and
        a_0, which the derivation leaves open, are the values the run implies.
        """
        if config.theory is None:
            raise HTTPException(503, detail={"message": "the theory is not enabled in this server", "problems": []})
        try:
            out = config.theory()
        except ValueError as e:  # TheoryNotApplicable: a comparison controller is running
            raise HTTPException(409, detail={"message": str(e), "problems": []}) from None
        if out is None:
            raise HTTPException(409, detail={"message": "the run has no two monitoring instants yet; resume or step it", "problems": []})
        return json_safe(out)

    @api.get("/run.npz", tags=["records"], response_class=Response)
    def run_npz() -> Response:
        """The current run's record (format of ``petc simulate --out``, plus ``param_changes``)."""
        s = session.snapshot()
        return Response(
            session.export_npz(),
            media_type="application/octet-stream",
            headers={"Content-Disposition": f'attachment; filename="{s.preset.name}_run{s.run_id}.npz"'},
        )

    @api.get("/run.rrd", tags=["records"], response_class=Response)
    def run_rrd() -> Response:
        """The current run as a rerun recording (open it with ``rerun run.rrd``)."""
        if config.rrd is None:
            raise HTTPException(503, detail={"message": "rerun is not enabled in this server", "problems": []})
        s = session.snapshot()
        return Response(
            config.rrd(),
            media_type="application/octet-stream",
            headers={"Content-Disposition": f'attachment; filename="{s.preset.name}_run{s.run_id}.rrd"'},
        )

    app.include_router(api)

    @app.exception_handler(RecursionError)
    async def _too_deep(request: Request, exc: RecursionError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": {"message": "the body is nested too deeply", "problems": []}})

    return app
