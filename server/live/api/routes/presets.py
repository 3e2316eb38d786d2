"""Presets: the list, one as YAML, saving the configured settings, loading one (by name or YAML text)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from fastapi.responses import Response

from server.live.api.bodies import NAME_PATH, LoadBody, SaveBody
from server.live.api.deps import SessionDep, StoreDep
from server.live.api.errors import ApiError, error_doc
from server.live.api.guard import WITH_BODY
from server.live.session.snapshot import unrun_changes
from server.schema import Preset, list_presets, load_preset, preset_from_upload
from server.schema.lineage import with_lineage
from server.schema.store import PresetNotFoundError, UserPresets

router = APIRouter(tags=["presets"])


def shipped_names() -> list[str]:
    """The names of the shipped presets."""
    return [n for n, _ in list_presets()]


def find_preset(name: str, store: UserPresets | None) -> Preset:
    """A shipped or user preset by name (never a path: names come from the URL or a body)."""
    if name in shipped_names():
        return load_preset(name)
    if store is None:
        raise PresetNotFoundError(f"unknown preset {name!r}; available: {', '.join(shipped_names())}")
    return store.load(name)  # checks the name: no paths from a URL


@router.get("/presets")
def presets(store: StoreDep) -> dict[str, Any]:
    """Shipped and user presets: name and description."""
    user = store.list() if store is not None else []
    return {
        "shipped": [{"name": n, "description": d} for n, d in list_presets()],
        "user": [{"name": n, "description": d} for n, d in user],
    }


@router.get(
    "/presets/{name}",
    response_class=Response,
    responses={
        200: {
            "content": {"application/yaml": {"schema": {"type": "object", "description": "a preset (GET /api/schema)"}}},
            "description": "the preset's YAML",
        },
        404: error_doc("no shipped or user preset of that name"),
        422: error_doc("not a preset name, or the file is not a valid preset"),
    },
)
def preset_yaml(name: Annotated[str, Path(**NAME_PATH)], store: StoreDep) -> Response:
    """A shipped or user preset as YAML."""
    return Response(find_preset(name, store).to_yaml(), media_type="application/yaml")


@router.post(
    "/presets",
    status_code=201,
    responses={
        **WITH_BODY,
        409: error_doc("a user preset of that name exists: send overwrite: true to replace it"),
        503: error_doc("no user presets folder is configured"),
    },
)
def save_preset(body: SaveBody, session: SessionDep, store: StoreDep) -> dict[str, Any]:
    """Save the configured settings as a user preset (never into the shipped presets).

    Its description keeps the lineage (``derived from <shipped> (via ...), changed: <every field>``);
    ``differs_from_run`` names the fields in which the configured settings are not those of the run on screen.
    """
    if store is None:
        raise ApiError(503, "no user presets folder is configured")
    snap = session.snapshot()
    conf, loaded = snap.configured, session.loaded
    path = store.save(with_lineage(conf, loaded if loaded.name == conf.name else None), body.name, overwrite=body.overwrite)
    not_run, before = unrun_changes(snap)
    return {
        "name": path.stem,
        "path": str(path),
        "wrote": "the configured settings",
        "differs_from_run": sorted({**not_run, **before}),
    }


@router.post("/load", responses={**WITH_BODY, 404: error_doc("no shipped or user preset of that name")})
def load(body: LoadBody, session: SessionDep, store: StoreDep) -> dict[str, Any]:
    """Replace all settings with a preset (by name, or YAML text) and reset."""
    if body.name is not None:
        preset = find_preset(body.name, store)
    else:
        preset = preset_from_upload(body.yaml.encode("utf-8"), source="upload")
    session.load(preset)
    return {"ok": True, "preset": preset.name}
