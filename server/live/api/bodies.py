"""The request bodies of the API: strict models (no coercion, no unknown key), and the PATCH body's schema.

Each field says what it allows in ``json_schema_extra["allowed"]``; the
problem lines of a refused request read it (:data:`ALLOWED`).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

from server.live.session import KICK_MAX_S, SPEED_MAX, SPEED_MIN, STEP_PERIODS_MAX
from server.schema import MAX_YAML_BYTES, MODEL_DOF, TEXT_CHECK, Preset, Text
from server.schema.store import NAME_PATTERN
from server.studies.tune import OBJECTIVES, searchable_fields

__all__ = [
    "SpeedBody",
    "KickBody",
    "SaveBody",
    "LoadBody",
    "LoopBody",
    "PinBody",
    "TuneBody",
    "ALLOWED",
    "NAME_PATH",
    "patch_schema",
]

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
NAME_PATH = {"pattern": f"^{NAME_PATTERN}$", "max_length": 64}
"""The constraints of a preset name in a URL path (``GET /api/presets/{name}``)."""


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


class LoopBody(_Body):
    loop: StrictBool = Field(
        description="true: a finished run starts again; false: it holds at its end, paused, with its metrics",
        json_schema_extra={"allowed": "true, false"},
    )


class PinBody(_Body):
    run_id: Annotated[int, Field(strict=True, ge=0)] = Field(
        description="a kept run's id (GET /api/runs) to pin as A",
        json_schema_extra={"allowed": "the run_id of a kept run (GET /api/runs), a whole number >= 0"},
    )


_TUNE_FIELDS = tuple(searchable_fields())
_OBJECTIVES = tuple(OBJECTIVES)


class TuneBody(_Body):
    fields: list[Literal[_TUNE_FIELDS]] | None = Field(  # type: ignore[valid-type]
        None,
        description="the fields searched, each over its allowed range; null: alpha, beta0, h, K (a scale), rho, omega, gamma1, gamma2",
        json_schema_extra={"allowed": f"a list of {', '.join(_TUNE_FIELDS)}, or null"},
    )
    space: dict[str, Any] | None = Field(
        None,
        description="ranges as in a petc tune --space file: field -> [lo, hi] | {lo, hi, log} | 'fixed'",
        json_schema_extra={"allowed": "field -> [lo, hi], {lo, hi, log} or 'fixed', within the schema's ranges"},
    )
    objectives: Annotated[list[Literal[_OBJECTIVES]], Field(min_length=1, max_length=3)] = Field(  # type: ignore[valid-type]
        ["transmission", "rmse"],
        description="objectives by name (the first two are drawn)",
        json_schema_extra={"allowed": f"1 to 3 of {', '.join(_OBJECTIVES)}"},
    )
    trials: Annotated[int, Field(strict=True, ge=2, le=5000)] = Field(
        100, description="trials in the study", json_schema_extra={"allowed": "a whole number in [2, 5000]"}
    )
    population: Annotated[int, Field(strict=True, ge=2, le=1000)] | None = Field(
        None,
        description="trials asked at once (NSGA-II's population); null: min(trials, 40)",
        json_schema_extra={"allowed": "a whole number in [2, 1000], or null"},
    )
    seed: Annotated[int, Field(strict=True, ge=0, le=2**32 - 1)] = Field(
        0, description="the sampler's seed", json_schema_extra={"allowed": "a whole number in [0, 4294967295]"}
    )
    sampler: Literal["nsga2", "tpe"] = Field("nsga2", description="optuna's sampler", json_schema_extra={"allowed": "nsga2, tpe"})
    max_rmse: Annotated[float, Field(strict=True, gt=0, le=180)] | str | None = Field(
        "10x",
        description="the error cap, a constraint: degrees, a multiple of the starting point's RMSE ('10x'), or null for none",
        json_schema_extra={"allowed": "a number of degrees in (0, 180], 'Nx' with N in [1, 1e6], or null"},
    )
    scenario: dict[str, Any] | None = Field(
        None,
        description="one scenario every trial runs under, as a petc tune --scenario file: field -> value "
        "(e.g. {'simulation.noise.dq_std': 0.02})",
        json_schema_extra={"allowed": "field -> value of fields the study does not search, or null"},
    )
    duration: Annotated[float, Field(strict=True, gt=0)] | None = Field(
        None,
        description="simulated time per run [s]; null: the preset's",
        json_schema_extra={"allowed": "a number of seconds >= T + 10 dt, or null"},
    )


def _allowed_by_field() -> dict[str, str]:
    out = {"periods": f"a whole number in [1, {STEP_PERIODS_MAX}]", "overwrite": "true, false"}
    for model in (SpeedBody, KickBody, SaveBody, LoadBody, LoopBody, PinBody, TuneBody):
        for name, fi in model.model_fields.items():
            extra = fi.json_schema_extra if isinstance(fi.json_schema_extra, dict) else {}
            if "allowed" in extra:
                out[name] = str(extra["allowed"])
    return out


ALLOWED = _allowed_by_field()
"""Request field name -> what it allows, for the problem lines."""


# -- the PATCH body ---------------------------------------------------------------------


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
