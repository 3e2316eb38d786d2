"""The sections of a preset: one pydantic model each, with the checks that involve only that section.

Each leaf field has an ``Annotated`` type holding its constraints and a
metadata ``Field`` (:func:`~server.schema.fields.param`,
:func:`~server.schema.fields.info`) holding its description, unit, range,
live/reset class and GUI folder. The ranges of the controller, trigger and
``dt`` fields are the :class:`controller.params.Range` objects of
:mod:`controller.params`, so a YAML field, a dashboard slider and the
controller's own checks cannot disagree. Checks that span sections (the
per-joint lengths against the robot, the reference inside the limits, the
trigger period against the grid) are the Preset's: :mod:`server.schema.checks`.
"""

from __future__ import annotations

import math
import typing
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator

from controller.params import (
    TRIGGER_MODES,
    LawParams,
    PetcParams,
    Range,
    TriggerParams,
    box_faults,
    field_range,
    format_number,
)
from server.schema.errors import Problems
from server.schema.fields import InRange, JointsOrScalar, Text, info, param, show_value

__all__ = [
    "MODEL_DOF",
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
]

RobotModel = Literal["iiwa14", "iiwa14_authors", "fr3"]
"""``plant.model``: the robot models ``server.engine.robots`` builds."""

MODEL_DOF: dict[str, int] = {"iiwa14": 7, "iiwa14_authors": 7, "fr3": 7}
"""Joint count of each robot model (``plant.model``). Kept here rather than
imported from ``server.engine.robots`` so that presets load without MuJoCo."""
assert tuple(MODEL_DOF) == typing.get_args(RobotModel)

TriggerMode = Literal["petc", "cetc", "time"]
"""``trigger.mode``: :data:`controller.params.TRIGGER_MODES`."""
assert typing.get_args(TriggerMode) == TRIGGER_MODES

_TWO_PI = 2.0 * math.pi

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
# Sections. Constraints in the types (InRange, JointsOrScalar); description,
# unit, live/reset and GUI folder in the metadata (param, info).


class PlantSection(_Section):
    """The simulated robot (``server.engine.robots`` builds it) and what is added to it."""

    model: RobotModel = info(
        "robot model: iiwa14 (Menagerie/Drake inertias), iiwa14_authors (the paper's), fr3", gui="Plant", gui_order=0
    )
    damping: Annotated[float | tuple[float, ...] | None, JointsOrScalar(_R_DAMPING)] = param(
        _R_DAMPING, None, per_joint=True, gui="Plant", gui_order=1
    )
    armature: Annotated[float | tuple[float, ...] | None, JointsOrScalar(_R_ARMATURE)] = param(_R_ARMATURE, None, per_joint=True)
    payload_kg: Annotated[float, InRange(_R_PAYLOAD)] = param(_R_PAYLOAD, 0.0, gui="Plant", gui_order=2)
    gravity_compensation: StrictBool | None = info(
        "add G(q) of the arm without payload to the command, as the real FR3 does; null: true for fr3, false otherwise",
        None,
    )
    integrator: Literal["euler", "implicitfast", "implicit", "rk4"] = info("MuJoCo integrator", "implicitfast")


class ControllerSection(_Section):
    """Gains of the law (eq:petc_filter, eq:petc_control_policy, eq:petc_TBG); ranges from ``LawParams``."""

    K: tuple[Annotated[float, InRange(_R_K)], ...] = param(_R_K, per_joint=True, live=True, gui="Controller", tune=True)
    rho: Annotated[float, InRange(_R_RHO)] = param(_R_RHO, live=True, gui="Controller", tune=True)
    omega: Annotated[float, InRange(_R_OMEGA)] = param(_R_OMEGA, live=True, gui="Controller", tune=True)
    gamma1: Annotated[float, InRange(_R_GAMMA1)] = param(_R_GAMMA1, live=True, gui="Controller", tune=True)
    gamma2: Annotated[float, InRange(_R_GAMMA2)] = param(_R_GAMMA2, live=True, gui="Controller", tune=True)
    T: Annotated[float, InRange(_R_T)] = param(_R_T, gui="Controller")


class TriggerSection(_Section):
    """The periodic event trigger (eq:petc_mechanism); ranges from ``TriggerParams``."""

    mode: TriggerMode = info(
        "petc: eq:petc_mechanism every h; cetc: the same rule every dt; "
        "time: an update at every monitoring instant (alpha, beta0 ignored)",
        live=True,
        gui="Trigger",
    )
    h: Annotated[float, InRange(_R_H)] = param(_R_H, live=True, gui="Trigger", tune=True)
    alpha: Annotated[float, InRange(_R_ALPHA)] = param(_R_ALPHA, live=True, gui="Trigger", tune=True)
    beta0: Annotated[float, InRange(_R_BETA0)] = param(_R_BETA0, live=True, gui="Trigger", tune=True)


_QVec = tuple[Annotated[float, InRange(_R_Q)], ...]


class LimitsSection(_Section):
    """State and input constraints (eq:petc_SI_constraints), one value per joint."""

    q_lo: _QVec = param(_R_Q, doc="lower joint position limit q_lo", per_joint=True, live=True)
    q_hi: _QVec = param(_R_Q, doc="upper joint position limit q_hi", per_joint=True, live=True)
    dq_lo: tuple[Annotated[float, InRange(_R_DQ)], ...] = param(
        _R_DQ, doc="lower joint velocity limit nu_lo, <= 0", per_joint=True, live=True
    )
    dq_hi: tuple[Annotated[float, InRange(_R_DQ)], ...] = param(
        _R_DQ, doc="upper joint velocity limit nu_hi, >= 0", per_joint=True, live=True
    )
    u_lo: tuple[Annotated[float, InRange(_R_U)], ...] = param(
        _R_U, doc="lower torque limit u_lo (eq:petc_saturation_function), <= 0", per_joint=True, live=True
    )
    u_hi: tuple[Annotated[float, InRange(_R_U)], ...] = param(
        _R_U, doc="upper torque limit u_hi, >= 0", per_joint=True, live=True
    )
    eta: Annotated[float, InRange(_R_ETA)] | None = param(_R_ETA, None, live=True)

    @model_validator(mode="after")
    def _boxes(self) -> LimitsSection:
        lines = limits_problems(self)
        if lines:
            raise Problems(lines)
        return self


_BOXES = (("q_lo", "q_hi"), ("dq_lo", "dq_hi"), ("u_lo", "u_hi"))


def limits_problems(lim: LimitsSection) -> list[str]:
    """Ordered boxes (lo < hi per joint), containing 0 for velocity and torque, then eta.

    Lists of different lengths are left to the preset's check against the robot's joint count.
    """
    if len({len(getattr(lim, k)) for box in _BOXES for k in box}) != 1:
        return []
    lines: list[str] = []
    for lo, hi in _BOXES:
        a, b = getattr(lim, lo), getattr(lim, hi)
        for i in np.nonzero(box_faults(a, b)[0])[0]:
            lines.append(f"limits.{lo}[{i}] = {show_value(a[i])}: must be < limits.{hi}[{i}] = {show_value(b[i])}")
    for lo, hi, unit, what in (("dq_lo", "dq_hi", "rad/s", "velocity"), ("u_lo", "u_hi", "N m", "torque")):
        a, b = getattr(lim, lo), getattr(lim, hi)
        _, below, above = box_faults(a, b, 0.0)
        for i in range(len(a)):
            if below[i]:
                lines.append(
                    f"limits.{lo}[{i}] = {show_value(a[i])}: must be <= 0 (the {what} box must contain 0); allowed: <= 0 {unit}"
                )
            if above[i]:
                lines.append(
                    f"limits.{hi}[{i}] = {show_value(b[i])}: must be >= 0 (the {what} box must contain 0); allowed: >= 0 {unit}"
                )
    if lines:
        return lines
    q_lo, q_hi = np.array(lim.q_lo), np.array(lim.q_hi)
    eta_min = float(np.max((np.array(lim.dq_hi) - np.array(lim.dq_lo)) / (q_hi - q_lo)))
    if lim.eta is not None and not lim.eta > eta_min:
        lines.append(
            f"limits.eta = {show_value(lim.eta)}: must exceed max_i (dq_hi_i - dq_lo_i)/(q_hi_i - q_lo_i) = {eta_min:g}; "
            f"allowed: ({eta_min:g}, {format_number(_R_ETA.hi)}] 1/s, or null for {1.1 * eta_min:g}"
        )
    return lines


class DisturbanceSection(_Section):
    """External joint disturbance, entering the plant as ``qfrc_applied = -d`` (eq:ptcuel_eom)."""

    d: tuple[Annotated[float, InRange(_R_D)], ...] | None = param(
        _R_D, None, doc="constant joint disturbance d; null: zeros", per_joint=True, live=True, gui="Disturbance"
    )


class TricuspidReference(_Section):
    """The deltoid (three-cusped hypocycloid) of the end effector, turned into joint references by IK.

    p(t) = center + r (2 cos th + cos 2 th) e1 + r (2 sin th - sin 2 th) e2,
    th = 2 pi t / period (``controller.reference.deltoid``); it starts at the
    cusp center + 3 r e1.
    """

    kind: Literal["tricuspid"]
    center: tuple[Annotated[float, InRange(_R_CENTER)], ...] = param(_R_CENTER, min_length=3, max_length=3)
    radius: Annotated[float, InRange(_R_RADIUS)] = param(_R_RADIUS)
    period: Annotated[float, InRange(_R_PERIOD)] = param(_R_PERIOD)
    plane: Literal["xy", "yz", "xz"] = info("the plane's axes (e1, e2) in the base frame: xy = (x, y), yz = (y, z), xz = (x, z)")
    posture: _QVec = param(_R_Q, doc="IK start and null-space posture", per_joint=True)


class MinJerkReference(_Section):
    """Rest-to-rest minimum-jerk joint motion through waypoints (``controller.reference.minjerk``)."""

    kind: Literal["minjerk"]
    waypoints: tuple[_QVec, ...] = param(
        _R_Q, doc="joint positions passed at rest, the first is q_r(0)", per_joint="rows", min_length=2
    )
    durations: tuple[Annotated[float, InRange(_R_DURATION_SEG)], ...] = param(_R_DURATION_SEG, min_length=1)

    @model_validator(mode="after")
    def _one_duration_per_segment(self) -> MinJerkReference:
        m = len(self.waypoints)
        if len(self.durations) != m - 1:
            raise Problems(
                [
                    f"reference.durations = {show_value(self.durations)}: has {len(self.durations)} entries for {m} waypoints; "
                    f"allowed: {m - 1} duration{'s' if m > 2 else ''} (one per segment), each in {_R_DURATION_SEG.describe()}"
                ]
            )
        return self


class HoldReference(_Section):
    """A constant joint reference."""

    kind: Literal["hold"]
    q: _QVec = param(_R_Q, doc="held joint position", per_joint=True)


class SineReference(_Section):
    """Per-joint sines q_r = center + amplitude sin(2 pi frequency_hz t + phase)."""

    kind: Literal["sine"]
    center: _QVec = param(_R_Q, doc="sine centre per joint", per_joint=True)
    amplitude: tuple[Annotated[float, InRange(_R_AMPLITUDE)], ...] = param(_R_AMPLITUDE, per_joint=True)
    frequency_hz: Annotated[float, InRange(_R_FREQ)] = param(_R_FREQ)
    phase: tuple[Annotated[float, InRange(_R_PHASE)], ...] | None = param(
        _R_PHASE, None, doc="sine phase per joint; null: zeros", per_joint=True
    )


Reference = Annotated[
    TricuspidReference | MinJerkReference | HoldReference | SineReference,
    Field(discriminator="kind", description="the reference trajectory q_r(t), chosen by `kind`"),
]


class InitialSection(_Section):
    """Initial state, relative to the reference: q(0) = q_r(0) + offset."""

    offset: Annotated[float | tuple[float, ...], JointsOrScalar(_R_OFFSET, nullable=False)] = param(
        _R_OFFSET, 0.0, per_joint=True
    )
    dq: Annotated[float | tuple[float, ...] | None, JointsOrScalar(_R_DQ0)] = param(_R_DQ0, None, per_joint=True)


class NoiseSection(_Section):
    """Seeded Gaussian measurement noise: the law sees q + n_q and dq + n_dq, drawn from simulation.seed."""

    q_std: Annotated[float, InRange(_R_Q_STD)] = param(_R_Q_STD, 0.0, gui="Plant", gui_order=3)
    dq_std: Annotated[float, InRange(_R_DQ_STD)] = param(_R_DQ_STD, 0.0, gui="Plant", gui_order=4)


class SimulationSection(_Section):
    """Time grid t_k = k dt, k = 0..round(duration/dt) - 1 (docs/conventions.md)."""

    dt: Annotated[float, InRange(_R_DT)] = param(_R_DT)
    duration: Annotated[float, InRange(_R_DURATION)] = param(_R_DURATION, gui="Plant", gui_order=5)
    seed: Annotated[int, Field(strict=True, ge=0, le=2**32 - 1)] = param(_R_SEED, 0, allowed="a whole number in [0, 4294967295]")
    noise: NoiseSection = Field(default_factory=NoiseSection, description="seeded Gaussian measurement noise")


class PaperFigures(_Section):
    """The paper's published figures for this case, printed beside a run's."""

    source: Text = info("which table(s) of the paper")
    transmission_pct: Annotated[float, InRange(_R_PCT)] | None = param(_R_PCT, None)
    iet_mean_s: Annotated[float, InRange(_R_IET)] | None = param(
        _R_IET, None, doc="mean inter-event time (the paper's average release period)"
    )
    iet_min_s: Annotated[float, InRange(_R_IET)] | None = param(_R_IET, None, doc="minimum inter-event time")
    iet_max_s: Annotated[float, InRange(_R_IET)] | None = param(_R_IET, None, doc="maximum inter-event time")
    rmse_q_deg: tuple[Annotated[float, InRange(_R_RMSE_Q)], ...] | None = param(_R_RMSE_Q, None, per_joint=True)
    rmse_dq_deg_s: tuple[Annotated[float, InRange(_R_RMSE_DQ)], ...] | None = param(_R_RMSE_DQ, None, per_joint=True)
