"""The Preset: one scenario, validated data (pydantic) built from the sections.

A preset says everything a run needs: the plant (which robot model, extra
damping or rotor inertia, payload, gravity compensation, integrator), the
controller gains, the trigger, the constraints, the disturbance, the
reference, the initial state, the simulation grid and, for the paper's cases,
the paper's published figures.

Typical use::

    preset = load_preset("iiwa14_paper", ["trigger.alpha=0.01", "plant.damping=5"])
    params = preset.to_params()          # controller.params.PetcParams
    record["preset"] = json.dumps(preset.resolved())
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from controller.params import LawParams, Limits, PetcParams, TriggerParams
from server.schema.checks import cross_problems
from server.schema.comparisons import BaselineSection
from server.schema.errors import Problems
from server.schema.fields import PRESET_NAME_PATTERN, PRESET_NAME_RULE, Text, info, name_ok
from server.schema.paths import live_paths
from server.schema.sections import (
    MODEL_DOF,
    ControllerSection,
    DisturbanceSection,
    InitialSection,
    LimitsSection,
    PaperFigures,
    PlantSection,
    Reference,
    SimulationSection,
    SineReference,
    TriggerSection,
)
from server.schema.yaml_io import dump_yaml

__all__ = ["Preset", "LIVE_PATHS"]

# The real FR3 adds its own gravity torque on top of the command (Franka's controller interface).
_GRAVITY_COMPENSATION_DEFAULT = {"iiwa14": False, "iiwa14_authors": False, "fr3": True}


class Preset(BaseModel):
    """One scenario: plant, controller, trigger, limits, disturbance, reference, initial state, grid.

    Build it with :func:`load_preset`, :func:`preset_from_dict` or
    :func:`preset_from_yaml` (they raise :class:`PresetError`); constructing
    it directly raises pydantic's ``ValidationError``. ``model_copy(update=...)``
    skips validation: use :func:`apply_overrides` and reload instead.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Text = info(
        "preset name; equals the file stem for shipped presets",
        json_schema_extra={"pattern": f"^{PRESET_NAME_PATTERN}$"},  # checked by _name_ok
    )
    description: Text = info("one line, shown by `petc presets`", "")
    plant: PlantSection
    controller: ControllerSection
    trigger: TriggerSection
    limits: LimitsSection
    disturbance: DisturbanceSection = Field(default_factory=DisturbanceSection)
    reference: Reference
    initial: InitialSection = Field(default_factory=InitialSection)
    simulation: SimulationSection
    paper: PaperFigures | None = Field(None, description="the paper's published figures for this case")
    baseline: BaselineSection | None = info(
        "run a comparison controller (re-implemented) instead of the paper's law; null: the paper's law", None
    )

    @field_validator("name")
    @classmethod
    def _name_ok(cls, v: str) -> str:
        if not name_ok(v):
            raise PydanticCustomError("preset_name", PRESET_NAME_RULE)
        return v

    @field_validator("description")
    @classmethod
    def _one_line(cls, v: str) -> str:
        if "\n" in v.strip():
            raise PydanticCustomError("one_line", "must be one line")
        return v.strip()

    @model_validator(mode="after")
    def _cross_checks(self) -> Preset:
        lines = cross_problems(self)
        if lines:
            raise Problems(lines)
        return self

    # ---- derived values

    @property
    def n(self) -> int:
        """Number of joints of ``plant.model``."""
        return MODEL_DOF[self.plant.model]

    @property
    def gravity_compensation(self) -> bool:
        """``plant.gravity_compensation`` with null resolved (true for fr3 only)."""
        g = self.plant.gravity_compensation
        return _GRAVITY_COMPENSATION_DEFAULT[self.plant.model] if g is None else g

    def to_params(self) -> PetcParams:
        """The controller's parameters (``controller.params.PetcParams``).

        Each of ``LawParams``, ``TriggerParams`` and ``Limits`` is filled from the
        section whose fields bear its field names (lists become arrays), so a
        gain added to both is passed on with no edit here.
        """
        return PetcParams(
            law=_from_section(LawParams, self.controller),
            trigger=_from_section(TriggerParams, self.trigger),
            limits=_from_section(Limits, self.limits),
            dt=self.simulation.dt,
        )

    def resolved(self) -> dict[str, Any]:
        """A plain, JSON-serialisable dict with every default filled in.

        Per-joint values given as one number become lists of n, nulls that
        mean "zeros" become zeros, ``plant.gravity_compensation`` becomes a
        bool and ``limits.eta`` the value the controller uses. ``plant.damping``
        and ``plant.armature`` stay null when they mean "the model's own".
        The result is itself a valid preset (``preset_from_dict(p.resolved())``).
        """
        n = self.n
        d = self.model_dump(mode="json")

        def vec(v: Any, default: float | None) -> list[float] | None:
            if v is None:
                return None if default is None else [default] * n
            return [float(x) for x in v] if isinstance(v, (list, tuple)) else [float(v)] * n

        d["plant"]["gravity_compensation"] = self.gravity_compensation
        d["plant"]["damping"] = vec(self.plant.damping, None)
        d["plant"]["armature"] = vec(self.plant.armature, None)
        d["limits"]["eta"] = float(self.to_params().limits.eta)
        d["disturbance"]["d"] = vec(self.disturbance.d, 0.0)
        d["initial"]["offset"] = vec(self.initial.offset, 0.0)
        d["initial"]["dq"] = vec(self.initial.dq, 0.0)
        if isinstance(self.reference, SineReference):
            d["reference"]["phase"] = vec(self.reference.phase, 0.0)
        return d

    def to_yaml(self) -> str:
        """YAML text of this preset; ``preset_from_yaml(p.to_yaml()) == p``."""
        body = dump_yaml(self.model_dump(mode="json"))  # the schema's field order
        return f"# preset {self.name}, written by server.schema.Preset.to_yaml\n{body}"


def _from_section(cls: Any, section: BaseModel) -> Any:
    """``cls(**fields)`` from the section's fields of the same names (tuples as arrays)."""
    args = {}
    for f in dataclasses.fields(cls):
        if f.init:
            v = getattr(section, f.name)
            args[f.name] = np.array(v) if isinstance(v, tuple) else v
    return cls(**args)


LIVE_PATHS: tuple[str, ...] = live_paths(Preset)
"""Dotted key paths that apply at the next monitoring instant; all others apply on reset.

Derived from the fields' ``live`` metadata (:func:`server.schema.paths.live_paths`), not listed by hand."""
