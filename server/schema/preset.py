"""Scenario presets: YAML data validated by one pydantic schema.

A preset says everything a run needs: the plant (which robot model, extra
damping or rotor inertia, payload, gravity compensation, integrator), the
controller gains, the trigger, the constraints, the disturbance, the
reference, the initial state, the simulation grid and, for the paper's cases,
the paper's published figures.

The ranges, units and descriptions of the controller, trigger and ``dt``
fields are not written here: they are read from the :class:`controller.params.Range`
metadata of :mod:`controller.params`, so a YAML field, a dashboard slider
(generated from :meth:`Preset.model_json_schema`) and the controller's own
checks cannot disagree. Every numeric field carries ``unit`` and ``range``
in its JSON schema (``json_schema_extra``); per-joint lists carry
``per_joint: true``.

Every loading function raises :class:`PresetError`, one problem per line::

    trigger.alpha = 1.5: must be < 1; allowed: (0, 1)
    controller.rhoo: unknown key; valid keys here: K, rho, omega, gamma1, gamma2, T

Typical use::

    preset = load_preset("iiwa14_paper", ["trigger.alpha=0.01", "plant.damping=5"])
    params = preset.to_params()          # controller.params.PetcParams
    record["preset"] = json.dumps(preset.resolved())
"""

import copy
import dataclasses
import difflib
import importlib.resources
import math
import os
import re
import stat
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    ValidationError,
    WithJsonSchema,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError

try:  # Python >= 3.11
    from importlib.resources.abc import Traversable
except ImportError:  # pragma: no cover - Python 3.10
    from importlib.abc import Traversable

from controller.params import (
    TRIGGER_MODES,
    LawParams,
    Limits,
    ParamError,
    PetcParams,
    Range,
    TriggerParams,
    field_range,
    format_number,
    monitor_steps,
)
from controller.reference import minjerk_profile
from server.schema.comparisons import BaselineSection, baseline_params

__all__ = [
    "MODEL_DOF",
    "PresetError",
    "Preset",
    "PlantSection",
    "ControllerSection",
    "TriggerSection",
    "LimitsSection",
    "DisturbanceSection",
    "TricuspidReference",
    "MinJerkReference",
    "HoldReference",
    "SineReference",
    "Reference",
    "InitialSection",
    "NoiseSection",
    "SimulationSection",
    "PaperFigures",
    "shipped_dir",
    "list_presets",
    "load_preset",
    "preset_from_dict",
    "preset_from_yaml",
    "preset_from_upload",
    "preset_from_file",
    "apply_overrides",
    "MAX_YAML_BYTES",
    "MAX_DEPTH",
    "check_structure",
    "MAX_NODES",
    "Text",
    "TEXT_CHECK",
    "text_problem",
    "describe_error",
    "show_value",
]

MODEL_DOF: dict[str, int] = {"iiwa14": 7, "iiwa14_authors": 7, "fr3": 7}
"""Joint count of each robot model (``plant.model``). Kept here rather than
imported from ``server.engine.robots`` so that presets load without MuJoCo."""

# The real FR3 adds its own gravity torque on top of the command (SPEC 6B).
_GRAVITY_COMPENSATION_DEFAULT = {"iiwa14": False, "iiwa14_authors": False, "fr3": True}

_TWO_PI = 2.0 * math.pi


class PresetError(ValueError):
    """A preset that cannot be loaded, with a message a user can act on.

    Attributes:
        source: The file or name the preset came from (``"<dict>"`` for data).
        problems: One line per problem, ``<key.path> = <value>: <what>; allowed: <range>``.
    """

    def __init__(self, message: str, *, source: str | None = None, problems: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.source = source
        self.problems = list(problems)

    @classmethod
    def _from_problems(cls, source: str, problems: Sequence[str]) -> "PresetError":
        k = len(problems)
        head = f"{source}: invalid preset ({k} problem{'s' if k != 1 else ''}):"
        return cls("\n".join([head, *problems]), source=source, problems=problems)


# --------------------------------------------------------------------------
# Field builders: constraints, description and JSON-schema metadata from one Range.


def _constraints(rng: Range) -> dict[str, float]:
    c: dict[str, float] = {}
    if math.isfinite(rng.lo):
        c["gt" if rng.lo_open else "ge"] = rng.lo
    if math.isfinite(rng.hi):
        c["lt" if rng.hi_open else "le"] = rng.hi
    return c


def _extra(rng: Range, **more: Any) -> dict[str, Any]:
    return {
        "unit": rng.unit,
        "range": {"lo": rng.lo, "hi": rng.hi, "lo_open": rng.lo_open, "hi_open": rng.hi_open},
        "allowed": rng.describe(),
        **more,
    }


def _description(rng: Range, doc: str | None = None) -> str:
    text = doc if doc is not None else rng.doc
    return f"{text} [{rng.unit}]" if rng.unit else text


def _number(rng: Range) -> Any:
    """The element type: a finite float inside ``rng``.

    Strict: a number only (an int is fine); not ``"0.05"``, not ``true``
    (pydantic's lax mode would read ``rho: yes`` as 1.0), so YAML, a REST body
    and a slider are held to the same rule.
    """
    return Annotated[float, Field(strict=True, allow_inf_nan=False, **_constraints(rng))]


def text_problem(s: str) -> str | None:
    """Why ``s`` is not text that can be stored and sent (UTF-8), or None.

    JSON's ``"\\ud800"`` and YAML's ``"\\uD800"`` decode to a lone UTF-16
    surrogate, which no UTF-8 file or HTTP answer can carry.
    """
    try:
        s.encode("utf-8")
    except UnicodeEncodeError as e:
        return f"character {e.start} (U+{ord(s[e.start]):04X}) is a lone UTF-16 surrogate, not text"
    return None


def _text(v: str) -> str:
    bad = text_problem(v)
    if bad:
        raise PydanticCustomError("not_text", "{what}", {"what": bad})
    return v


TEXT_CHECK = AfterValidator(_text)
"""Refuses a string with a lone surrogate (:func:`text_problem`); put it after any ``pattern`` of the field."""

Text = Annotated[str, Field(strict=True), TEXT_CHECK]
"""A string that is text: strict (not a number or true/false), without lone surrogates."""


def _meta(rng: Range, default: Any = ..., *, doc: str | None = None, per_joint: Any = False, **kw: Any) -> Any:
    """Field description and JSON-schema metadata (unit, range, allowed) from ``rng``.

    The constraints themselves sit in the field's type (:func:`_number`), so
    that they apply to each element of a list and to the non-null value of
    an optional field alike.
    """
    extra = _extra(rng, per_joint=per_joint) if per_joint else _extra(rng)
    return Field(default, description=_description(rng, doc), json_schema_extra=extra, **kw)


def _scalar_or_joints(rng: Range, *, nullable: bool) -> Any:
    """Type of a field that takes one number (all joints) or a list of n (or null)."""

    def one(x: Any, i: int | None) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):  # strict, as _number
            raise PydanticCustomError("joint_value", "{what}", {"what": "must be a number", "index": i, "value": x})
        f = float(x)
        bad = rng.violation(f)
        if bad:
            raise PydanticCustomError("joint_value", "{what}", {"what": bad, "index": i, "value": x})
        return f

    def validate(v: Any) -> float | tuple[float, ...] | None:
        if v is None:
            if nullable:
                return None
            raise PydanticCustomError(
                "joint_value", "{what}", {"what": "must be a number or a list of numbers", "index": None, "value": v}
            )
        if isinstance(v, (list, tuple)):
            if not v:
                raise PydanticCustomError(
                    "joint_value", "{what}", {"what": "must not be an empty list", "index": None, "value": v}
                )
            return tuple(one(x, i) for i, x in enumerate(v))
        return one(v, None)

    num = {"type": "number", **{k: v for k, v in _json_bounds(rng).items()}}
    any_of: list[dict[str, Any]] = [num, {"type": "array", "items": num, "minItems": 1}]
    if nullable:
        any_of.append({"type": "null"})
    # The before-validator does all the checking (one error naming the element);
    # the union after it only gives the value its serialiser.
    return Annotated[float | tuple[float, ...] | None, BeforeValidator(validate), WithJsonSchema({"anyOf": any_of})]


def _json_bounds(rng: Range) -> dict[str, float]:
    names = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}
    return {names[k]: v for k, v in _constraints(rng).items()}


# --------------------------------------------------------------------------
# Ranges of the fields that controller.params does not own (plant, reference, ...).

_R_DAMPING = Range(0.0, 1000.0, unit="N m s/rad", doc="viscous joint damping, replacing the model's; null keeps the model's own")
_R_ARMATURE = Range(
    0.0, 100.0, unit="kg m^2", doc="reflected rotor inertia (armature), replacing the model's; null keeps the model's own"
)
_R_PAYLOAD = Range(0.0, 20.0, unit="kg", doc="point mass at the flange, unknown to the controller")
_R_Q = Range(-_TWO_PI, _TWO_PI, unit="rad", doc="joint position")
_R_DQ = Range(-100.0, 100.0, unit="rad/s", doc="joint velocity")
_R_U = Range(-1e4, 1e4, unit="N m", doc="joint torque")
_R_ETA = Range(
    0.0, 1e6, lo_open=True, unit="1/s", doc="eta of the state-constraint box; null: 1.1 max_i (dq_hi-dq_lo)/(q_hi-q_lo)"
)
_R_D = Range(-1000.0, 1000.0, unit="N m", doc="constant joint disturbance d (eq:ptcuel_eom)")
_R_CENTER = Range(-2.0, 2.0, unit="m", doc="deltoid centre in the base frame")
_R_RADIUS = Range(0.0, 0.3, lo_open=True, unit="m", doc="deltoid rolling-circle radius r (cusps at 3 r from the centre)")
_R_PERIOD = Range(0.5, 600.0, unit="s", doc="time of one lap of the deltoid")
_R_DURATION_SEG = Range(0.0, 600.0, lo_open=True, unit="s", doc="duration of one minimum-jerk segment")
_R_AMPLITUDE = Range(0.0, math.pi, unit="rad", doc="sine amplitude per joint")
_R_FREQ = Range(0.0, 20.0, lo_open=True, unit="Hz", doc="sine frequency")
_R_PHASE = Range(-_TWO_PI, _TWO_PI, unit="rad", doc="sine phase per joint")
_R_OFFSET = Range(-math.pi, math.pi, unit="rad", doc="initial offset: q(0) = q_r(0) + offset (one number for all joints, or n)")
_R_DQ0 = Range(-10.0, 10.0, unit="rad/s", doc="initial joint velocity dq(0) (one number for all joints, or n); null: zeros")
_R_DURATION = Range(0.0, 3600.0, lo_open=True, unit="s", doc="length of the run")
_R_SEED = Range(0, 2**32 - 1, unit="", doc="seed of the measurement noise")
_R_Q_STD = Range(0.0, 1.0, unit="rad", doc="standard deviation of the Gaussian noise on measured q")
_R_DQ_STD = Range(0.0, 1.0, unit="rad/s", doc="standard deviation of the Gaussian noise on measured dq")
_R_PCT = Range(0.0, 100.0, unit="%", doc="transmission: events per base sample x 100")
_R_IET = Range(0.0, 3600.0, unit="s", doc="inter-event time")
_R_RMSE_Q = Range(0.0, 1e4, unit="deg", doc="steady-state position RMSE per joint")
_R_RMSE_DQ = Range(0.0, 1e4, unit="deg/s", doc="steady-state velocity RMSE per joint")


def _law(name: str) -> Range:
    rng = field_range(LawParams, name)
    assert rng is not None, name
    return rng


def _trig(name: str) -> Range:
    rng = field_range(TriggerParams, name)
    assert rng is not None, name
    return rng


_R_K, _R_RHO, _R_OMEGA, _R_GAMMA1, _R_GAMMA2, _R_T = (_law(k) for k in ("K", "rho", "omega", "gamma1", "gamma2", "T"))
_R_H, _R_ALPHA, _R_BETA0 = (_trig(k) for k in ("h", "alpha", "beta0"))
_R_DT = field_range(PetcParams, "dt")
assert _R_DT is not None


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------
# Sections. Constraints in the types (_number), description and unit in _meta.


class PlantSection(_Section):
    """The simulated robot (``server.engine.robots`` builds it) and what is added to it."""

    model: Literal[tuple(MODEL_DOF)] = Field(  # type: ignore[valid-type]
        description="robot model: iiwa14 (Menagerie/Drake inertias), iiwa14_authors (the paper's), fr3"
    )
    damping: _scalar_or_joints(_R_DAMPING, nullable=True) = _meta(_R_DAMPING, None, per_joint=True)  # type: ignore[valid-type]
    armature: _scalar_or_joints(_R_ARMATURE, nullable=True) = _meta(_R_ARMATURE, None, per_joint=True)  # type: ignore[valid-type]
    payload_kg: _number(_R_PAYLOAD) = _meta(_R_PAYLOAD, 0.0)  # type: ignore[valid-type]
    gravity_compensation: StrictBool | None = Field(
        None,
        description="add G(q) of the arm without payload to the command, as the real FR3 does; "
        "null: true for fr3, false otherwise",
    )
    integrator: Literal["euler", "implicitfast", "implicit", "rk4"] = Field("implicitfast", description="MuJoCo integrator")


class ControllerSection(_Section):
    """Gains of the law (eq:petc_filter, eq:petc_control_policy, eq:petc_TBG); ranges from ``LawParams``."""

    K: tuple[_number(_R_K), ...] = _meta(_R_K, per_joint=True)  # type: ignore[valid-type]
    rho: _number(_R_RHO) = _meta(_R_RHO)  # type: ignore[valid-type]
    omega: _number(_R_OMEGA) = _meta(_R_OMEGA)  # type: ignore[valid-type]
    gamma1: _number(_R_GAMMA1) = _meta(_R_GAMMA1)  # type: ignore[valid-type]
    gamma2: _number(_R_GAMMA2) = _meta(_R_GAMMA2)  # type: ignore[valid-type]
    T: _number(_R_T) = _meta(_R_T)  # type: ignore[valid-type]


class TriggerSection(_Section):
    """The periodic event trigger (eq:petc_mechanism); ranges from ``TriggerParams``."""

    mode: Literal[TRIGGER_MODES] = Field(  # type: ignore[valid-type]
        description="petc: eq:petc_mechanism every h; cetc: the same rule every dt; "
        "time: an update at every monitoring instant (alpha, beta0 ignored)"
    )
    h: _number(_R_H) = _meta(_R_H)  # type: ignore[valid-type]
    alpha: _number(_R_ALPHA) = _meta(_R_ALPHA)  # type: ignore[valid-type]
    beta0: _number(_R_BETA0) = _meta(_R_BETA0)  # type: ignore[valid-type]


_QVec = tuple[_number(_R_Q), ...]  # type: ignore[valid-type]


class LimitsSection(_Section):
    """State and input constraints (eq:petc_SI_constraints), one value per joint."""

    q_lo: _QVec = _meta(_R_Q, doc="lower joint position limit q_lo", per_joint=True)
    q_hi: _QVec = _meta(_R_Q, doc="upper joint position limit q_hi", per_joint=True)
    dq_lo: tuple[_number(_R_DQ), ...] = _meta(_R_DQ, doc="lower joint velocity limit nu_lo, <= 0", per_joint=True)  # type: ignore[valid-type]
    dq_hi: tuple[_number(_R_DQ), ...] = _meta(_R_DQ, doc="upper joint velocity limit nu_hi, >= 0", per_joint=True)  # type: ignore[valid-type]
    u_lo: tuple[_number(_R_U), ...] = _meta(  # type: ignore[valid-type]
        _R_U, doc="lower torque limit u_lo (eq:petc_saturation_function), <= 0", per_joint=True
    )
    u_hi: tuple[_number(_R_U), ...] = _meta(_R_U, doc="upper torque limit u_hi, >= 0", per_joint=True)  # type: ignore[valid-type]
    eta: _number(_R_ETA) | None = _meta(_R_ETA, None)  # type: ignore[valid-type]


class DisturbanceSection(_Section):
    """External joint disturbance, entering the plant as ``qfrc_applied = -d`` (eq:ptcuel_eom)."""

    d: tuple[_number(_R_D), ...] | None = _meta(_R_D, None, doc="constant joint disturbance d; null: zeros", per_joint=True)  # type: ignore[valid-type]


class TricuspidReference(_Section):
    """The deltoid (three-cusped hypocycloid) of the end effector, turned into joint references by IK.

    p(t) = center + r (2 cos th + cos 2 th) e1 + r (2 sin th - sin 2 th) e2,
    th = 2 pi t / period (``controller.reference.deltoid``); it starts at the
    cusp center + 3 r e1.
    """

    kind: Literal["tricuspid"]
    center: tuple[_number(_R_CENTER), ...] = _meta(_R_CENTER, min_length=3, max_length=3)  # type: ignore[valid-type]
    radius: _number(_R_RADIUS) = _meta(_R_RADIUS)  # type: ignore[valid-type]
    period: _number(_R_PERIOD) = _meta(_R_PERIOD)  # type: ignore[valid-type]
    plane: Literal["xy", "yz", "xz"] = Field(
        description="the plane's axes (e1, e2) in the base frame: xy = (x, y), yz = (y, z), xz = (x, z)"
    )
    posture: _QVec = _meta(_R_Q, doc="IK start and null-space posture", per_joint=True)


class MinJerkReference(_Section):
    """Rest-to-rest minimum-jerk joint motion through waypoints (``controller.reference.minjerk``)."""

    kind: Literal["minjerk"]
    waypoints: tuple[_QVec, ...] = _meta(
        _R_Q, doc="joint positions passed at rest, the first is q_r(0)", per_joint="rows", min_length=2
    )
    durations: tuple[_number(_R_DURATION_SEG), ...] = _meta(_R_DURATION_SEG, min_length=1)  # type: ignore[valid-type]


class HoldReference(_Section):
    """A constant joint reference."""

    kind: Literal["hold"]
    q: _QVec = _meta(_R_Q, doc="held joint position", per_joint=True)


class SineReference(_Section):
    """Per-joint sines q_r = center + amplitude sin(2 pi frequency_hz t + phase)."""

    kind: Literal["sine"]
    center: _QVec = _meta(_R_Q, doc="sine centre per joint", per_joint=True)
    amplitude: tuple[_number(_R_AMPLITUDE), ...] = _meta(_R_AMPLITUDE, per_joint=True)  # type: ignore[valid-type]
    frequency_hz: _number(_R_FREQ) = _meta(_R_FREQ)  # type: ignore[valid-type]
    phase: tuple[_number(_R_PHASE), ...] | None = _meta(  # type: ignore[valid-type]
        _R_PHASE, None, doc="sine phase per joint; null: zeros", per_joint=True
    )


Reference = Annotated[
    TricuspidReference | MinJerkReference | HoldReference | SineReference,
    Field(discriminator="kind", description="the reference trajectory q_r(t), chosen by `kind`"),
]
_REFERENCE_KINDS: dict[str, type[_Section]] = {
    "tricuspid": TricuspidReference,
    "minjerk": MinJerkReference,
    "hold": HoldReference,
    "sine": SineReference,
}


class InitialSection(_Section):
    """Initial state, relative to the reference: q(0) = q_r(0) + offset."""

    offset: _scalar_or_joints(_R_OFFSET, nullable=False) = _meta(_R_OFFSET, 0.0, per_joint=True)  # type: ignore[valid-type]
    dq: _scalar_or_joints(_R_DQ0, nullable=True) = _meta(_R_DQ0, None, per_joint=True)  # type: ignore[valid-type]


class NoiseSection(_Section):
    """Seeded Gaussian measurement noise: the law sees q + n_q and dq + n_dq (SPEC 3)."""

    q_std: _number(_R_Q_STD) = _meta(_R_Q_STD, 0.0)  # type: ignore[valid-type]
    dq_std: _number(_R_DQ_STD) = _meta(_R_DQ_STD, 0.0)  # type: ignore[valid-type]


class SimulationSection(_Section):
    """Time grid t_k = k dt, k = 0..round(duration/dt) - 1 (docs/conventions.md)."""

    dt: _number(_R_DT) = _meta(_R_DT)  # type: ignore[valid-type]
    duration: _number(_R_DURATION) = _meta(_R_DURATION)  # type: ignore[valid-type]
    seed: Annotated[int, Field(strict=True, ge=0, le=2**32 - 1)] = Field(
        0,
        description=_R_SEED.doc,
        json_schema_extra={**_extra(_R_SEED), "allowed": "a whole number in [0, 4294967295]"},
    )
    noise: NoiseSection = Field(default_factory=NoiseSection, description="seeded Gaussian measurement noise")


class PaperFigures(_Section):
    """The paper's published figures for this case, printed beside a run's."""

    source: Text = Field(description="which table(s) of the paper")
    transmission_pct: _number(_R_PCT) | None = _meta(_R_PCT, None)  # type: ignore[valid-type]
    iet_mean_s: _number(_R_IET) | None = _meta(_R_IET, None, doc="mean inter-event time (the paper's average release period)")  # type: ignore[valid-type]
    iet_min_s: _number(_R_IET) | None = _meta(_R_IET, None, doc="minimum inter-event time")  # type: ignore[valid-type]
    iet_max_s: _number(_R_IET) | None = _meta(_R_IET, None, doc="maximum inter-event time")  # type: ignore[valid-type]
    rmse_q_deg: tuple[_number(_R_RMSE_Q), ...] | None = _meta(_R_RMSE_Q, None, per_joint=True)  # type: ignore[valid-type]
    rmse_dq_deg_s: tuple[_number(_R_RMSE_DQ), ...] | None = _meta(_R_RMSE_DQ, None, per_joint=True)  # type: ignore[valid-type]


# --------------------------------------------------------------------------
# The preset


_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class _Problems(ValueError):
    """Cross-field problems, already formatted, raised from the model validator."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


class Preset(_Section):
    """One scenario: plant, controller, trigger, limits, disturbance, reference, initial state, grid.

    Build it with :func:`load_preset`, :func:`preset_from_dict` or
    :func:`preset_from_yaml` (they raise :class:`PresetError`); constructing
    it directly raises pydantic's ``ValidationError``. ``model_copy(update=...)``
    skips validation: use :func:`apply_overrides` and reload instead.
    """

    name: Text = Field(
        description="preset name; equals the file stem for shipped presets",
        json_schema_extra={"pattern": "^[A-Za-z0-9][A-Za-z0-9_.-]*$"},  # _NAME_RE, checked by _name_ok
    )
    description: Text = Field("", description="one line, shown by `petc presets`")
    plant: PlantSection
    controller: ControllerSection
    trigger: TriggerSection
    limits: LimitsSection
    disturbance: DisturbanceSection = Field(default_factory=DisturbanceSection)
    reference: Reference
    initial: InitialSection = Field(default_factory=InitialSection)
    simulation: SimulationSection
    paper: PaperFigures | None = Field(None, description="the paper's published figures for this case")
    baseline: BaselineSection | None = Field(  # type: ignore[valid-type]
        None, description="run a comparison controller (re-implemented) instead of the paper's law; null: the paper's law"
    )

    @field_validator("name")
    @classmethod
    def _name_ok(cls, v: str) -> str:
        if not _NAME_RE.fullmatch(v):
            raise PydanticCustomError("preset_name", "must be letters, digits, '_', '-' or '.', starting with a letter or digit")
        return v

    @field_validator("description")
    @classmethod
    def _one_line(cls, v: str) -> str:
        if "\n" in v.strip():
            raise PydanticCustomError("one_line", "must be one line")
        return v.strip()

    @model_validator(mode="after")
    def _cross_checks(self) -> "Preset":
        lines = _cross_problems(self)
        if lines:
            raise _Problems(lines)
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
        """The controller's parameters (``controller.params.PetcParams``)."""
        c, t, lim = self.controller, self.trigger, self.limits
        return PetcParams(
            law=LawParams(K=np.array(c.K), rho=c.rho, omega=c.omega, gamma1=c.gamma1, gamma2=c.gamma2, T=c.T),
            trigger=TriggerParams(mode=t.mode, h=t.h, alpha=t.alpha, beta0=t.beta0),
            limits=Limits(
                q_lo=np.array(lim.q_lo),
                q_hi=np.array(lim.q_hi),
                dq_lo=np.array(lim.dq_lo),
                dq_hi=np.array(lim.dq_hi),
                u_lo=np.array(lim.u_lo),
                u_hi=np.array(lim.u_hi),
                eta=lim.eta,
            ),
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
        body = yaml.dump(self.model_dump(mode="json"), Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=100)
        return f"# preset {self.name}, written by server.schema.Preset.to_yaml\n{body}"


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists of numbers: ``K: [1600.0, ...]`` as a person writes it."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flat = all(not isinstance(x, (list, tuple, dict)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


# --------------------------------------------------------------------------
# Cross-field checks


def _show(v: Any, limit: int = 80) -> str:
    """A value as the user wrote it (YAML-like), shortened; always encodable text (strings are repr'd)."""
    if v is None:
        s = "null"
    elif isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, (float, np.floating)):
        v = float(v)
        s = repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    elif isinstance(v, (int, np.integer)):
        s = str(int(v))
    elif isinstance(v, str):
        s = repr(v)
    elif isinstance(v, (list, tuple)):
        s = "[" + ", ".join(_show(x, limit) for x in v) + "]"
    elif isinstance(v, Mapping):
        s = "{" + ", ".join(f"{k}: {_show(x, limit)}" for k, x in v.items()) + "}"
    else:
        s = repr(v)
    if len(s) <= limit:
        return s
    return s[: limit - 5] + " ...]" if s.startswith("[") else s[: limit - 3] + "..."


show_value = _show
"""A value as the user wrote it, for a problem line: YAML-like, at most ``limit`` characters."""


def _joint_fields(model: BaseModel, prefix: str):
    """(path, value, rows) of every per-joint field of a section, present (not None)."""
    for name, fi in type(model).model_fields.items():
        extra = fi.json_schema_extra if isinstance(fi.json_schema_extra, dict) else {}
        kind = extra.get("per_joint")
        value = getattr(model, name)
        if kind and value is not None:
            yield f"{prefix}.{name}", value, kind == "rows", fi
        elif isinstance(value, BaseModel):
            yield from _joint_fields(value, f"{prefix}.{name}")


def _cross_problems(p: Preset) -> list[str]:
    n, model = p.n, p.plant.model
    lines: list[str] = []
    if p.baseline is not None:
        try:
            baseline_params(p)
        except ValueError as e:
            lines.append(f"baseline ({p.baseline.kind}): {e}")

    # 1. every per-joint list has n entries (nothing else is checkable otherwise)
    for section in type(p).model_fields:
        value = getattr(p, section)
        if not isinstance(value, BaseModel):
            continue
        for path, v, rows, fi in _joint_fields(value, section):
            allowed = fi.json_schema_extra.get("allowed", "")  # type: ignore[union-attr]
            items = list(enumerate(v)) if rows else [(None, v)]
            for i, row in items:
                if isinstance(row, tuple) and len(row) != n:
                    where = path if i is None else f"{path}[{i}]"
                    lines.append(
                        f"{where} = {_show(row)}: has {len(row)} entries, expected {n} (one per joint of {model}); "
                        f"allowed: one number per joint, each in {allowed}"
                    )
    if lines:
        return lines

    lim = p.limits
    q_lo, q_hi = np.array(lim.q_lo), np.array(lim.q_hi)
    dq_lo, dq_hi = np.array(lim.dq_lo), np.array(lim.dq_hi)

    # 2. limits: ordered boxes containing 0 for velocity and torque, eta
    for lo, hi in (("q_lo", "q_hi"), ("dq_lo", "dq_hi"), ("u_lo", "u_hi")):
        a, b = getattr(lim, lo), getattr(lim, hi)
        for i in range(n):
            if not a[i] < b[i]:
                lines.append(f"limits.{lo}[{i}] = {_show(a[i])}: must be < limits.{hi}[{i}] = {_show(b[i])}")
    for lo, hi, unit, what in (("dq_lo", "dq_hi", "rad/s", "velocity"), ("u_lo", "u_hi", "N m", "torque")):
        a, b = getattr(lim, lo), getattr(lim, hi)
        for i in range(n):
            if a[i] > 0:
                lines.append(
                    f"limits.{lo}[{i}] = {_show(a[i])}: must be <= 0 (the {what} box must contain 0); allowed: <= 0 {unit}"
                )
            if b[i] < 0:
                lines.append(
                    f"limits.{hi}[{i}] = {_show(b[i])}: must be >= 0 (the {what} box must contain 0); allowed: >= 0 {unit}"
                )
    if lines:
        return lines
    eta_min = float(np.max((dq_hi - dq_lo) / (q_hi - q_lo)))
    if lim.eta is not None and not lim.eta > eta_min:
        lines.append(
            f"limits.eta = {_show(lim.eta)}: must exceed max_i (dq_hi_i - dq_lo_i)/(q_hi_i - q_lo_i) = {eta_min:g}; "
            f"allowed: ({eta_min:g}, {format_number(_R_ETA.hi)}] 1/s, or null for {1.1 * eta_min:g}"
        )

    # 3. the monitoring period against the base period and the run length
    dt, duration, h = p.simulation.dt, p.simulation.duration, p.trigger.h
    try:
        monitor_steps(h, dt)
    except ParamError:
        k = max(1, math.floor(h / dt))
        lines.append(
            f"trigger.h = {_show(h)}: is not a whole multiple of simulation.dt = {dt:g} s "
            f"(nearest: {k * dt:g} or {(k + 1) * dt:g} s); allowed: {dt:g}, {2 * dt:g}, {3 * dt:g}, ... s"
        )
    if h > duration:
        lines.append(
            f"trigger.h = {_show(h)}: is longer than the run (simulation.duration = {duration:g} s); "
            f"allowed: {dt:g} .. {duration:g} s, a whole multiple of simulation.dt"
        )

    # 4. the reference stays inside the constraint box
    ref = p.reference
    q_r0: np.ndarray | None = None

    def inside_q(path: str, q: Sequence[float]) -> None:
        for i, x in enumerate(q):
            if not q_lo[i] <= x <= q_hi[i]:
                lines.append(
                    f"{path}[{i}] = {_show(x)}: outside the joint limits; "
                    f"allowed: [{q_lo[i]:g}, {q_hi[i]:g}] rad (limits.q_lo[{i}] .. limits.q_hi[{i}])"
                )

    vmax = np.minimum(-dq_lo, dq_hi)
    if isinstance(ref, TricuspidReference):
        inside_q("reference.posture", ref.posture)
    elif isinstance(ref, HoldReference):
        inside_q("reference.q", ref.q)
        q_r0 = np.array(ref.q)
    elif isinstance(ref, MinJerkReference):
        m = len(ref.waypoints)
        if len(ref.durations) != m - 1:
            lines.append(
                f"reference.durations = {_show(ref.durations)}: has {len(ref.durations)} entries for {m} waypoints; "
                f"allowed: {m - 1} duration{'s' if m > 2 else ''} (one per segment), each in {_R_DURATION_SEG.describe()}"
            )
        for j, w in enumerate(ref.waypoints):
            inside_q(f"reference.waypoints[{j}]", w)
        # Peak speed of a rest-to-rest segment: max ds/dtau (at tau = 1/2) |dq| / T_j.
        peak = float(minjerk_profile(np.array(0.5))[1])
        for j, T_j in enumerate(ref.durations[: m - 1]):
            dw = np.abs(np.subtract(ref.waypoints[j + 1], ref.waypoints[j]))
            v = peak * dw / T_j
            for i in np.nonzero(v > vmax)[0]:
                lines.append(
                    f"reference.durations[{j}] = {_show(T_j)}: the segment peaks at {v[i]:.3g} rad/s on joint index {i}, "
                    f"beyond the velocity limit {vmax[i]:g} rad/s; allowed: >= {peak * dw[i] / vmax[i]:.3g} s"
                )
        q_r0 = np.array(ref.waypoints[0])
    elif isinstance(ref, SineReference):
        c, a = np.array(ref.center), np.array(ref.amplitude)
        phase = np.zeros(n) if ref.phase is None else np.array(ref.phase)
        inside_q("reference.center", c)
        for i in range(n):
            room = min(q_hi[i] - c[i], c[i] - q_lo[i])
            if q_lo[i] <= c[i] <= q_hi[i] and a[i] > room:
                lines.append(
                    f"reference.amplitude[{i}] = {_show(a[i])}: center {c[i]:g} +- amplitude leaves the joint limits "
                    f"[{q_lo[i]:g}, {q_hi[i]:g}] rad; allowed: [0, {room:g}] rad"
                )
            w = _TWO_PI * ref.frequency_hz
            if a[i] * w > vmax[i]:
                lines.append(
                    f"reference.amplitude[{i}] = {_show(a[i])}: peak speed 2 pi f a = {a[i] * w:.3g} rad/s exceeds the "
                    f"velocity limit {vmax[i]:g} rad/s at {ref.frequency_hz:g} Hz; allowed: [0, {vmax[i] / w:.3g}] rad"
                )
        q_r0 = c + a * np.sin(phase)

    # 5. the initial state inside the box (q_r(0) of a tricuspid needs IK: checked where it is built)
    off = p.initial.offset
    if q_r0 is not None:
        offv = np.array(off, dtype=float) if isinstance(off, tuple) else np.full(n, float(off))
        q0 = q_r0 + offv
        for i in range(n):
            if not q_lo[i] <= q0[i] <= q_hi[i]:
                where = f"initial.offset[{i}]" if isinstance(off, tuple) else "initial.offset"
                lo = max(_R_OFFSET.lo, q_lo[i] - q_r0[i])
                hi = min(_R_OFFSET.hi, q_hi[i] - q_r0[i])
                lines.append(
                    f"{where} = {_show(offv[i] if isinstance(off, tuple) else off)}: puts q(0)[{i}] = q_r(0)[{i}] + offset = "
                    f"{q0[i]:.4g} outside the joint limits [{q_lo[i]:g}, {q_hi[i]:g}] rad; "
                    + (
                        f"allowed: [{lo:.4g}, {hi:.4g}] rad for joint index {i}"
                        if lo <= hi
                        else "no offset fits: move the reference"
                    )
                )
    dq0 = p.initial.dq
    if dq0 is not None:
        dqv = np.array(dq0, dtype=float) if isinstance(dq0, tuple) else np.full(n, float(dq0))
        for i in range(n):
            if not dq_lo[i] <= dqv[i] <= dq_hi[i]:
                where = f"initial.dq[{i}]" if isinstance(dq0, tuple) else "initial.dq"
                lines.append(
                    f"{where} = {_show(float(dqv[i]))}: outside the velocity limits of joint index {i}; "
                    f"allowed: [{dq_lo[i]:g}, {dq_hi[i]:g}] rad/s"
                )

    # 6. backstop: whatever controller.params itself refuses
    if not lines:
        try:
            p.to_params()
        except ParamError as e:
            lines.append(str(e))
    return lines


# --------------------------------------------------------------------------
# pydantic errors -> one line each


def _sub_schema(annotation: Any) -> type[BaseModel] | dict[str, type[BaseModel]] | None:
    """The section model (or the kind -> model map of a union) under a field's annotation."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is Annotated:
        return _sub_schema(args[0])
    models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
    if len(models) == 1 and len(args) == 1:
        return models[0]
    if models and all("kind" in m.model_fields for m in models):
        return {typing.get_args(m.model_fields["kind"].annotation)[0]: m for m in models}
    return None


@dataclasses.dataclass
class _Where:
    path: str
    field: FieldInfo | None
    parent: type[BaseModel] | None


def _locate(loc: Sequence[Any]) -> _Where:
    """Dotted path of a pydantic error location, the field it ends in and its section."""
    cur: Any = Preset
    parent: type[BaseModel] | None = Preset
    fi: FieldInfo | None = None
    path = ""
    for item in loc:
        if isinstance(item, int):
            path += f"[{item}]"
            continue
        if isinstance(cur, dict):
            if item in cur:  # the discriminator's tag, not a key the user wrote
                cur = parent = cur[item]
                continue
            cur = None
        path = f"{path}.{item}" if path else str(item)
        if isinstance(cur, type) and issubclass(cur, BaseModel):
            parent = cur
            fi = cur.model_fields.get(item)
            cur = _sub_schema(fi.annotation) if fi is not None else None
        else:
            fi, parent, cur = None, None, None
    return _Where(path or "<top level>", fi, parent)


def _allowed(fi: FieldInfo | None) -> str:
    if fi is None:
        return ""
    extra = fi.json_schema_extra if isinstance(fi.json_schema_extra, dict) else {}
    if "allowed" in extra:
        return str(extra["allowed"])
    ann = fi.annotation
    args = typing.get_args(ann)
    if typing.get_origin(ann) is Literal:
        return ", ".join(str(a) for a in args)
    if ann is bool or (set(args) == {bool, type(None)}):
        return "true, false" + (", null" if type(None) in args else "")
    return ""


_WHAT = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "finite_number": "must be finite",
    "float_parsing": "must be a number",
    "float_type": "must be a number",
    "int_parsing": "must be a whole number",
    "int_type": "must be a whole number",
    "int_from_float": "must be a whole number",
    "bool_parsing": "must be true or false",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "string_pattern_mismatch": "has a character that is not allowed here",
    "string_unicode": "is not text (a lone UTF-16 surrogate)",
    "tuple_type": "must be a list",
    "list_type": "must be a list",
    "model_type": "must be a mapping of keys (key: value)",
    "model_attributes_type": "must be a mapping of keys (key: value)",
    "dict_type": "must be a mapping of keys (key: value)",
}


def describe_error(e: Mapping[str, Any]) -> str:
    """What a pydantic error (one item of ``ValidationError.errors()``) says, as a problem line says it.

    E.g. ``must be < 1``, ``must be a number, not a string (no quotes)``.
    """
    typ, ctx, value = e["type"], e.get("ctx") or {}, e.get("input")
    if typ == "literal_error":
        return "is not one of the allowed values"
    if typ in ("float_type", "int_type") and isinstance(value, (bool, str)):  # strict numbers
        return _WHAT[typ] + (", not true/false" if isinstance(value, bool) else ", not a string (no quotes)")
    if typ in ("too_short", "too_long"):
        return _length_problem(typ, ctx, None)
    if typ == "missing":
        return "missing"
    if typ in _WHAT:
        return _WHAT[typ].format(**{k: (format_number(v) if isinstance(v, float) else v) for k, v in ctx.items()})
    what = str(e["msg"]).removeprefix("Value error, ")
    return what[:1].lower() + what[1:]


def _length_problem(typ: str, ctx: dict[str, Any], fi: FieldInfo | None) -> str:
    lo = hi = None
    for m in fi.metadata if fi is not None else ():
        lo = getattr(m, "min_length", lo)
        hi = getattr(m, "max_length", hi)
    if lo is not None and lo == hi:
        return f"must have exactly {lo} entr{'y' if lo == 1 else 'ies'}"
    k = ctx.get("min_length") if typ == "too_short" else ctx.get("max_length")
    word = "at least" if typ == "too_short" else "at most"
    return f"must have {word} {k} entr{'y' if k == 1 else 'ies'}"


def _problem_lines(err: ValidationError) -> list[str]:
    lines: list[str] = []
    for e in err.errors():
        typ, loc, ctx, value = e["type"], e["loc"], e.get("ctx") or {}, e.get("input")
        if typ == "value_error" and isinstance(ctx.get("error"), _Problems):
            lines.extend(ctx["error"].lines)
            continue
        w = _locate(loc)
        if typ == "missing":
            allowed = _allowed(w.field)
            lines.append(f"{w.path}: missing" + (f"; allowed: {allowed}" if allowed else ""))
            continue
        if typ == "extra_forbidden":
            valid = list(w.parent.model_fields) if w.parent is not None else []
            key = str(loc[-1])
            hint = difflib.get_close_matches(key, valid, n=1)
            lines.append(
                f"{w.path}: unknown key; valid keys here: {', '.join(valid)}" + (f"; did you mean {hint[0]}?" if hint else "")
            )
            continue
        if typ in ("union_tag_invalid", "union_tag_not_found"):
            kinds = ", ".join(_REFERENCE_KINDS)
            if typ == "union_tag_not_found":
                lines.append(f"{w.path}.kind: missing; allowed: {kinds}")
            else:
                lines.append(f"{w.path}.kind = {_show(ctx.get('tag'))}: unknown kind; allowed: {kinds}")
            continue
        path, shown = w.path, value
        if typ == "joint_value":
            if ctx.get("index") is not None:
                path = f"{path}[{ctx['index']}]"
            shown = ctx.get("value")
            what = str(ctx.get("what"))
        elif typ in ("too_short", "too_long"):
            lines.append(f"{path} = {_show(shown)}: {_length_problem(typ, ctx, w.field)}")
            continue
        else:
            what = describe_error(e)
        allowed = _allowed(w.field)
        extra = w.field.json_schema_extra if w.field is not None and isinstance(w.field.json_schema_extra, dict) else {}
        if allowed and extra.get("per_joint") is True and typ != "joint_value" and not isinstance(loc[-1], int):
            allowed = f"a list, one number per joint, each in {allowed}"
        lines.append(f"{path} = {_show(shown)}: {what}" + (f"; allowed: {allowed}" if allowed else ""))
    return lines


# --------------------------------------------------------------------------
# Loading


MAX_YAML_BYTES: int = 128 * 1024
"""Largest preset text accepted [bytes of UTF-8], checked before parsing.

A shipped preset is 2-3.5 KB; 128 KiB leaves room for long minimum-jerk
waypoint lists and comments while bounding the parser's work (the pure-Python
YAML parser reads about 150 KB/s of dense lists)."""

MAX_DEPTH: int = 20
"""Deepest nesting of lists and mappings accepted, the top-level mapping being level 1.

The shipped presets need 4 (``reference.waypoints[j]``). Checked while the
YAML node tree is composed (before the recursive composer could exhaust the
Python stack) and, for dict bodies, by :func:`preset_from_dict`."""

MAX_NODES: int = 10_000
"""Most values (mapping keys, mapping values, list items, the lists and
mappings themselves) in one preset. A shipped preset has 150-200; the
limit bounds the parse and validation time and the length of error reports."""

# A number written with more characters than this is refused before int()/float()
# see it: Python >= 3.11 refuses > 4300 digits with a ValueError anyway, 3.10
# would spend quadratic time on them (and on sexagesimal 1:0:0:...).
_MAX_NUMBER_CHARS = 100

_YAML_TAG = "tag:yaml.org,2002:"
# Explicit tags a preset may carry: the JSON-compatible core schema. Everything
# else (!!python/..., !!binary, !!set, !!omap, !!timestamp, local !tags) is refused.
_PLAIN_TAGS = frozenset(_YAML_TAG + t for t in ("str", "int", "float", "bool", "null", "seq", "map"))


def _kib(n: int) -> str:
    return f"{n / 1024:.1f} KiB" if n < 1024 * 1024 else f"{n / (1024 * 1024):.1f} MiB"


def _too_big(source: str, size: str) -> PresetError:
    msg = (
        f"{source}: too large to be a preset: {size}; the limit is MAX_YAML_BYTES = {MAX_YAML_BYTES} bytes "
        f"({_kib(MAX_YAML_BYTES)}; a shipped preset is about 3 KB)"
    )
    return PresetError(msg, source=source, problems=[msg])


class _Refused(yaml.MarkedYAMLError):
    """Well-formed YAML that a preset may not contain (an alias, a tag, too deep, too many values)."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem=problem, problem_mark=mark)


def _tag_shown(tag: str) -> str:
    return "!!" + tag[len(_YAML_TAG) :] if tag.startswith(_YAML_TAG) else tag


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader for hostile input.

    On top of ``yaml.SafeLoader`` (no Python objects), it refuses: a key given
    twice in one mapping (yaml would keep the last silently), a key that is a
    list, a mapping or not a string, anchors and aliases (no preset needs them,
    and they are how a "billion laughs" document blows up), explicit tags outside
    the JSON-compatible core schema, nesting deeper than :data:`MAX_DEPTH`, more
    than :data:`MAX_NODES` values, numbers longer than 100 characters. Every
    refusal is a ``yaml.MarkedYAMLError`` with the line and column, raised while
    the node tree is composed, before anything is constructed.
    """

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        mark = event.start_mark
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(f"alias *{event.anchor} refused: a preset may not use anchors or aliases (&name / *name)", mark)
        if event.anchor is not None:
            raise _Refused(f"anchor &{event.anchor} refused: a preset may not use anchors or aliases (&name / *name)", mark)
        tag = getattr(event, "tag", None)
        if tag not in (None, "!") and tag not in _PLAIN_TAGS:
            raise _Refused(
                f"tag {_tag_shown(tag)} refused: a preset is plain YAML (mappings, lists, numbers, strings, "
                "true/false, null); allowed explicit tags: " + ", ".join(sorted(_tag_shown(t) for t in _PLAIN_TAGS)),
                mark,
            )
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise _Refused(
                f"more than MAX_NODES = {MAX_NODES} values (keys, values, list items); a shipped preset has about 200",
                mark,
            )
        collection = isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent))
        if collection:
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _Refused(
                    f"nested deeper than MAX_DEPTH = {MAX_DEPTH} levels of lists/mappings; a shipped preset needs 4",
                    mark,
                )
        try:
            return super().compose_node(parent, index)
        finally:
            if collection:
                self._depth -= 1

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        # SafeConstructor lets a few Python errors through (2001-13-45 -> ValueError
        # from datetime, 5000 digits -> ValueError from int): give them a place.
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, ArithmeticError) as e:
            shown = node.value if isinstance(node, yaml.ScalarNode) else node.id
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read the value {_show(shown, 40)}: {str(e).splitlines()[0]}", node.start_mark
            ) from None


def _construct_number(kind: str) -> Any:
    base = getattr(yaml.SafeLoader, f"construct_yaml_{kind}")

    def construct(loader: _UniqueKeyLoader, node: yaml.ScalarNode) -> Any:
        if len(node.value) > _MAX_NUMBER_CHARS:
            raise _Refused(
                f"a number written with {len(node.value)} characters refused; at most {_MAX_NUMBER_CHARS}", node.start_mark
            )
        return base(loader, node)

    return construct


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:
        if not isinstance(key_node, yaml.ScalarNode):
            raise _Refused("a list or mapping used as a key; keys are names (plant, rho, ...)", key_node.start_mark)
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, str):
            written = key_node.value if len(key_node.value) <= 40 else key_node.value[:37] + "..."
            kind = (
                "true/false"
                if isinstance(key, bool)
                else "null"
                if key is None
                else "a number"
                if isinstance(key, (int, float))
                else type(key).__name__
            )
            raise _Refused(
                f"the key {written or '(empty)'} reads as {kind}, not a name; keys are names "
                f"(quote it if it is one: '{written}')",
                key_node.start_mark,
            )
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, f"found the key {key!r} twice", key_node.start_mark
            )
        seen[key] = True
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_UniqueKeyLoader.add_constructor(_YAML_TAG + "int", _construct_number("int"))
_UniqueKeyLoader.add_constructor(_YAML_TAG + "float", _construct_number("float"))
# PyYAML follows YAML 1.1, where `1e-4` (no dot) is a string; read it as the
# number everybody means (YAML 1.2).
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _check_text(text: Any, source: str) -> None:
    """Refuse what is not text, or text over :data:`MAX_YAML_BYTES`, before parsing."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        msg = f"{source}: got bytes, expected text (str); decode it first, or use preset_from_upload(data) for uploaded bytes"
        raise PresetError(msg, source=source, problems=[msg])
    if not isinstance(text, str):
        msg = f"{source}: expected YAML text (str), got {type(text).__name__}"
        raise PresetError(msg, source=source, problems=[msg])
    if len(text) > MAX_YAML_BYTES:  # at least one byte per character: no need to encode
        raise _too_big(source, f"{len(text)} characters")
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_YAML_BYTES:
        raise _too_big(source, f"{size} bytes of UTF-8")


def _parse_yaml(text: str, source: str) -> Any:
    _check_text(text, source)
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except _Refused as e:
        m = e.problem_mark
        msg = f"{source}:{m.line + 1}:{m.column + 1}: {e.problem}"
        raise PresetError(msg, source=source, problems=[msg]) from None
    except yaml.reader.ReaderError as e:
        # Control characters, NUL, unpaired surrogates: not text; often a binary file.
        ch = e.character if isinstance(e.character, int) else ord(e.character)
        line = text.count("\n", 0, e.position) + 1
        col = e.position - (text.rfind("\n", 0, e.position) + 1) + 1
        msg = (
            f"{source}:{line}:{col}: not YAML text: the character U+{ch:04X} is not allowed "
            "(control characters and unpaired surrogates are refused; is it a binary file?)"
        )
        raise PresetError(msg, source=source, problems=[msg]) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e)
        context = getattr(e, "context", None)
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source
        msg = (
            f"{where}: malformed YAML (line {mark.line + 1}, column {mark.column + 1}): {problem}"
            if mark
            else f"{where}: malformed YAML: {problem}"
        )
        if context:
            msg += f" ({context})"
        msg = " ".join(msg.split("\n"))
        raise PresetError(msg, source=source, problems=[msg]) from None
    except RecursionError:  # pragma: no cover - MAX_DEPTH stops the composer long before
        msg = f"{source}: nested too deeply; the limit is MAX_DEPTH = {MAX_DEPTH} levels of lists/mappings"
        raise PresetError(msg, source=source, problems=[msg]) from None


def check_structure(data: Any, source: str) -> None:
    """Refuse plain data (a REST body, parsed YAML) beyond :data:`MAX_DEPTH` or :data:`MAX_NODES`.

    Iterative, so a 10 000-deep or self-referencing body cannot exhaust the
    stack (pydantic, ``copy.deepcopy`` and the error formatter all recurse);
    counts before it descends, so a list of a million items is refused
    without walking it. Also refuses non-string keys, strings longer than
    :data:`MAX_YAML_BYTES` and keys or strings that are not text (a lone
    surrogate, :func:`text_problem`), before anything echoes them.
    """

    def fail(what: str) -> typing.NoReturn:
        msg = f"{source}: {what}"
        raise PresetError(msg, source=source, problems=[msg])

    def where(path: str) -> str:
        return path if len(path) <= 120 else "..." + path[-117:]

    nodes = 1
    stack: list[tuple[Any, int, str]] = [(data, 1, "")]
    while stack:
        obj, depth, path = stack.pop()
        if isinstance(obj, str):
            if len(obj) > MAX_YAML_BYTES:
                fail(
                    f"{where(path) or '<top level>'}: a string of {len(obj)} characters; "
                    f"the limit is MAX_YAML_BYTES = {MAX_YAML_BYTES}"
                )
            bad = text_problem(obj)
            if bad:
                fail(f"{where(path) or '<top level>'} = {_show(obj, 40)}: {bad}; allowed: Unicode text")
            continue
        if isinstance(obj, Mapping):
            items: Any = obj.items()
            nodes += 2 * len(obj)
        elif isinstance(obj, (list, tuple, set, frozenset)):
            items = enumerate(obj)
            nodes += len(obj)
        else:
            continue
        if depth > MAX_DEPTH:
            fail(
                f"{where(path) or '<top level>'}: nested deeper than MAX_DEPTH = {MAX_DEPTH} levels of "
                "lists/mappings; a shipped preset needs 4"
            )
        if nodes > MAX_NODES:
            fail(
                f"{where(path) or '<top level>'}: more than MAX_NODES = {MAX_NODES} values (keys, values, list items); "
                "a shipped preset has about 200"
            )
        is_map = isinstance(obj, Mapping)
        for k, v in items:
            if is_map and not isinstance(k, str):
                fail(f"{where(path) or '<top level>'}: the key {_show(k, 40)} is not a string; keys are names (plant, rho, ...)")
            if is_map and len(k) > 100:
                fail(
                    f"{where(path) or '<top level>'}: a key of {len(k)} characters; keys are names (plant, rho, ...), at most 100"
                )
            if is_map and text_problem(k):
                fail(
                    f"{where(path) or '<top level>'}: the key {_show(k, 40)}: {text_problem(k)}; keys are names (plant, rho, ...)"
                )
            key = (f"{path}.{k[:40]}" if path else k[:40]) if is_map else f"{path}[{k}]"
            stack.append((v, depth + 1, key))


def shipped_dir() -> Traversable:
    """The installed ``presets`` package, where the shipped ``*.yaml`` files are."""
    return importlib.resources.files("presets")


def _shipped() -> dict[str, Traversable]:
    return {e.name[: -len(".yaml")]: e for e in shipped_dir().iterdir() if e.name.endswith(".yaml") and e.is_file()}


def list_presets() -> list[tuple[str, str]]:
    """(name, description) of every shipped preset, sorted by name."""
    out = []
    for name, entry in _shipped().items():
        data = _parse_yaml(entry.read_text(encoding="utf-8"), f"presets/{entry.name}")
        desc = data.get("description", "") if isinstance(data, Mapping) else ""
        out.append((name, str(desc or "")))
    return sorted(out)


def preset_from_dict(data: Mapping[str, Any], *, source: str = "<dict>") -> Preset:
    """Validate plain data (as read from YAML or a REST body) into a :class:`Preset`.

    The data is first checked, without recursion, against :data:`MAX_DEPTH`
    and :data:`MAX_NODES` (and for string keys), so that a hostile body
    (10 000 levels deep, a million items, a cycle) is refused in one line
    before pydantic walks it.

    Raises:
        PresetError: one line per problem, naming the key path, the value and what is allowed.
    """
    check_structure(data, source)
    if not isinstance(data, Mapping):
        msg = f"{source}: a preset must be a mapping of sections (name, description, plant, controller, ...), got {_show(data)}"
        raise PresetError(msg, source=source, problems=[msg])
    try:
        return Preset.model_validate(dict(data))
    except ValidationError as e:
        raise PresetError._from_problems(source, _problem_lines(e)) from None


def preset_from_yaml(text: str, *, source: str = "<yaml>", overrides: Sequence[str] = ()) -> Preset:
    """Parse YAML text, apply ``overrides`` (see :func:`apply_overrides`), validate.

    ``text`` must be a ``str`` of at most :data:`MAX_YAML_BYTES` (UTF-8); bytes
    are refused (use :func:`preset_from_upload`, which decodes them strictly).
    Parsing is ``yaml.SafeLoader`` with more refused: anchors and aliases, tags
    other than the core ``!!str !!int !!float !!bool !!null !!seq !!map``,
    duplicate or non-string keys, nesting beyond :data:`MAX_DEPTH`, more than
    :data:`MAX_NODES` values.

    Raises:
        PresetError: one line for an input refused before validation
            (``<source>:<line>:<column>: <what>; <the limit>``), else one per problem.
    """
    data = _parse_yaml(text, source)
    if data is None:
        msg = f"{source}: is empty; a preset is a mapping of sections (name, description, plant, controller, ...)"
        raise PresetError(msg, source=source, problems=[msg])
    if not isinstance(data, Mapping):
        return preset_from_dict(data, source=source)  # raises with the type
    return preset_from_dict(_apply(data, overrides, source), source=source)


def _decode(data: bytes, source: str) -> str:
    # UTF-16/32 put a NUL byte next to every ASCII character: catch them (BOM or not) by name.
    if data[:2] in (b"\xff\xfe", b"\xfe\xff") or (len(data) >= 2 and b"\x00" in data[:4]):
        msg = f"{source}: looks like UTF-16/UTF-32 text or binary data (NUL bytes at the start); save the preset as UTF-8"
        raise PresetError(msg, source=source, problems=[msg])
    try:
        return data.decode("utf-8", "strict")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        col = e.start - (data.rfind(b"\n", 0, e.start) + 1) + 1
        msg = (
            f"{source}:{line}:{col}: not UTF-8 text: byte 0x{data[e.start]:02x} at offset {e.start} ({e.reason}); "
            "a preset is a UTF-8 YAML file"
        )
        raise PresetError(msg, source=source, problems=[msg]) from None


def preset_from_upload(data: bytes, *, source: str = "<upload>", overrides: Sequence[str] = ()) -> Preset:
    """Validate an uploaded preset file (its raw bytes, as a browser sends them).

    The size is checked before anything else (:data:`MAX_YAML_BYTES`), then
    the bytes are decoded as UTF-8, strictly (a UTF-8 byte-order mark is
    fine; UTF-16, Latin-1 or binary data are refused), then parsed as
    :func:`preset_from_yaml` does.

    Args:
        data: The file's bytes (``bytes``, ``bytearray`` or ``memoryview``).
        source: The name shown in messages, e.g. the uploaded file's name.
        overrides: As for :func:`preset_from_yaml`.

    Raises:
        PresetError: too large, not UTF-8, malformed or refused YAML, invalid preset.
    """
    if isinstance(data, memoryview):
        data = data.tobytes()
    if not isinstance(data, (bytes, bytearray)):
        msg = f"{source}: expected the uploaded file's bytes, got {type(data).__name__}"
        raise PresetError(msg, source=source, problems=[msg])
    if len(data) > MAX_YAML_BYTES:
        raise _too_big(source, f"{len(data)} bytes")
    return preset_from_yaml(_decode(bytes(data), source), source=source, overrides=overrides)


def _read_bounded(path: Path, source: str) -> bytes:
    """The bytes of a regular file of at most :data:`MAX_YAML_BYTES`, never more read."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            msg = f"{source}: not a regular file"
            raise PresetError(msg, source=source, problems=[msg])
        if st.st_size > MAX_YAML_BYTES:
            raise _too_big(source, f"{st.st_size} bytes")
        # O_NONBLOCK: should the file be swapped for a FIFO after the stat, open must not wait for a writer.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                msg = f"{source}: not a regular file"
                raise PresetError(msg, source=source, problems=[msg])
            data = f.read(MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        msg = f"{source}: no such preset file"
        raise PresetError(msg, source=source, problems=[msg]) from None
    except OSError as e:
        msg = f"{source}: cannot read the file: {e.strerror or e}"
        raise PresetError(msg, source=source, problems=[msg]) from None
    if len(data) > MAX_YAML_BYTES:  # it grew after the stat
        raise _too_big(source, f"more than {MAX_YAML_BYTES} bytes")
    return data


def preset_from_file(path: str | os.PathLike[str], *, overrides: Sequence[str] = ()) -> Preset:
    """Load a preset YAML file: at most :data:`MAX_YAML_BYTES` are read, decoded as strict UTF-8.

    Args:
        path: The file. Only regular files are read (not FIFOs or devices).
        overrides: As for :func:`preset_from_yaml`.

    Raises:
        PresetError: missing, unreadable, too large, not UTF-8, or any problem
            :func:`preset_from_yaml` reports (``source`` is the path).
    """
    source = os.fspath(path)
    data = _read_bounded(Path(source), source)
    return preset_from_yaml(_decode(data, source), source=source, overrides=overrides)


def _looks_like_path(s: str) -> bool:
    return s.endswith((".yaml", ".yml")) or "/" in s or os.sep in s


def load_preset(name_or_path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> Preset:
    """Load a shipped preset by name, or a ``.yaml`` file by path, then apply overrides and validate.

    Args:
        name_or_path: A shipped preset's name (see :func:`list_presets`) or a path.
        overrides: ``"key.path=value"`` strings, value parsed as YAML
            (``"trigger.alpha=0.01"``, ``"controller.K=[1,2,3,4,5,6,7]"``,
            ``"simulation.noise.dq_std=0.02"``), applied in order.

    Raises:
        PresetError: unknown name (lists the shipped presets), missing or
            malformed file (file, line, column), unknown override key path
            (lists the valid keys), or any invalid field.
    """
    shipped = _shipped()
    s = os.fspath(name_or_path)
    if isinstance(name_or_path, os.PathLike) or _looks_like_path(s) or s not in shipped:
        path = Path(s)
        if path.is_file():
            return preset_from_file(path, overrides=overrides)
        if _looks_like_path(s) or isinstance(name_or_path, os.PathLike):
            msg = f"{s}: no such preset file"
            raise PresetError(msg, source=s, problems=[msg])
        names = sorted(shipped)
        hint = difflib.get_close_matches(s, names, n=1)
        msg = f"unknown preset {s!r}; available: {', '.join(names)} (or a path to a .yaml file)" + (
            f"; did you mean {hint[0]}?" if hint else ""
        )
        raise PresetError(msg, source=s, problems=[msg])
    entry = shipped[s]
    source = f"presets/{entry.name}"
    data = _parse_yaml(entry.read_text(encoding="utf-8"), source)
    if isinstance(data, Mapping) and data.get("name") != s:
        msg = f"name = {_show(data.get('name'))}: must equal the file stem of a shipped preset; allowed: {s!r}"
        raise PresetError._from_problems(source, [msg])
    if not isinstance(data, Mapping):
        return preset_from_dict(data, source=source)
    return preset_from_dict(_apply(data, overrides, source), source=source)


# --------------------------------------------------------------------------
# Overrides


def _apply(data: Mapping[str, Any], overrides: Sequence[str], source: str) -> dict[str, Any]:
    try:
        return apply_overrides(data, overrides)
    except PresetError as e:
        if e.source is None:
            raise PresetError._from_problems(source, e.problems or [str(e)]) from None
        raise


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[str] | str) -> dict[str, Any]:
    """A copy of ``data`` with ``"key.path=value"`` overrides applied in order (``data`` is not changed).

    The value is parsed with ``yaml.safe_load`` (``5``, ``[1, 2]``, ``true``,
    ``null``, ``{kind: hold, q: [...]}``, ``1e-4``). Every key on the path must exist
    in the schema; missing intermediate sections are created. Inside
    ``reference`` the valid keys are those of its current ``kind``; to switch
    kinds, set the whole section: ``reference={kind: hold, q: [...]}``.
    The result is not validated: :func:`preset_from_dict` does that.

    Raises:
        PresetError: a malformed override, or a key path unknown to the schema
            (naming it and the valid keys at that level).
    """
    if isinstance(overrides, str):
        overrides = [overrides]
    out: dict[str, Any] = copy.deepcopy(dict(data))
    for ov in overrides:
        key, sep, raw = str(ov).partition("=")
        key = key.strip()
        if not sep or not key:
            msg = f"override {ov!r}: expected key.path=value, e.g. trigger.alpha=0.01"
            raise PresetError(msg, problems=[msg])
        try:
            value = yaml.load(raw, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
        except yaml.YAMLError as e:
            msg = f"override {ov!r}: the value is not valid YAML ({getattr(e, 'problem', None) or e})"
            raise PresetError(msg, problems=[msg]) from None
        _set_path(out, key.split("."), value, ov)
    return out


def _set_path(data: dict[str, Any], keys: list[str], value: Any, ov: str) -> None:
    def fail(what: str) -> None:
        msg = f"override {ov!r}: {what}"
        raise PresetError(msg, problems=[msg])

    cls: type[BaseModel] = Preset
    node = data
    for depth, k in enumerate(keys):
        here = ".".join(keys[: depth + 1])
        fields = cls.model_fields
        if k not in fields:
            hint = difflib.get_close_matches(k, list(fields), n=1)
            fail(f"{here}: unknown key; valid keys here: {', '.join(fields)}" + (f"; did you mean {hint[0]}?" if hint else ""))
        if depth == len(keys) - 1:
            node[k] = value
            return
        sub = _sub_schema(fields[k].annotation)
        if sub is None:
            fail(f"{here} is a value, not a section; write {here}=<value>")
        child = node.get(k)
        if child is None:
            child = node[k] = {}
        if not isinstance(child, dict):
            fail(f"{here} is {_show(child)} in this preset, not a mapping; set it whole: {here}={{...}}")
        if isinstance(sub, dict):
            kind = child.get("kind")
            if kind not in sub:
                fail(
                    f"{here}.kind = {_show(kind)} is not a known kind ({', '.join(sub)}); "
                    f"set the whole section, e.g. {here}={{kind: hold, q: [...]}}"
                )
            cls = sub[kind]
        else:
            cls = sub
        node = child
