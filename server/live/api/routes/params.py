"""``/api/schema`` and ``/api/params``: the preset's schema, the configured settings, and changing them."""

from __future__ import annotations

import json
from typing import Any

from fastapi import APIRouter, Request

from server.engine.record import json_safe
from server.live.api.bodies import patch_schema
from server.live.api.deps import SessionDep
from server.live.api.errors import ApiError
from server.live.api.guard import WITH_BODY
from server.schema import Preset

router = APIRouter(tags=["params"])

_PATCH_DOC = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": patch_schema(), "example": {"trigger": {"alpha": 0.05}}}},
    }
}


@router.get("/schema")
def schema() -> dict[str, Any]:
    """JSON schema of a preset (and of the PATCH body, every field optional)."""
    return Preset.model_json_schema()


@router.get("/params")
def get_params(session: SessionDep) -> dict[str, Any]:
    """The configured settings: the full resolved preset (pending reset-only changes included)."""
    return json_safe(session.snapshot().configured.resolved())


@router.patch("/params", openapi_extra=_PATCH_DOC, responses=WITH_BODY)
async def patch_params(request: Request, session: SessionDep) -> dict[str, Any]:
    """Change settings with a partial nested body, e.g. ``{"trigger": {"alpha": 0.05}}``.

    Live fields apply at the next monitoring instant, the others on reset
    (listed in ``pending_reset``). 422 names each bad field and the allowed range.
    """
    snap = session.patch(read_json(await request.body()))
    return json_safe({"version": snap.version, "params": snap.configured.resolved(), "pending_reset": list(snap.pending_reset)})


def read_json(raw: bytes) -> Any:
    """A JSON body (already bounded by the guard), refused in one line if it is not JSON.

    Read by hand, not as a model: the body is a partial preset, merged and
    validated whole by the session.
    """
    if not raw.strip():
        raise ApiError(422, 'empty body; send JSON such as {"trigger": {"alpha": 0.05}}')
    try:
        return json.loads(raw)
    except RecursionError:
        raise ApiError(422, "the body is nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ApiError(422, f"the body is not valid JSON: {str(e)[:200]}") from None
