"""Typed, frozen parameters of the PETC controller.

Parameters and controller state are separate values (see ``controller.core``):
a parameter object never changes during a run segment; a new one is handed in
at a monitoring instant when a user retunes.

Every scalar field carries a :class:`Range` in its dataclass metadata, with its
unit and a one-line description. The preset schema (``server.schema``), the
CLI and later the dashboard sliders read these, so a YAML field, a slider and
a REST body cannot disagree about what is allowed.

Notation as in the paper (equation labels in brackets):
``K`` (eq:petc_filter), ``rho``, ``omega``, ``gamma1``, ``gamma2``
(eq:petc_control_policy), ``T`` (eq:petc_TBG), ``h``, ``alpha``, ``beta0``
(eq:petc_mechanism), the limits of eq:petc_SI_constraints.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "Range",
    "LawParams",
    "TriggerParams",
    "Limits",
    "box_faults",
    "PetcParams",
    "TRIGGER_MODES",
    "ParamError",
    "field_range",
    "format_number",
]

TRIGGER_MODES = ("petc", "cetc", "time")
"""``petc``: eq:petc_mechanism checked every ``h``; ``cetc``: the same rule
checked at every base sample (h = dt); ``time``: u <- u_c at every monitoring
instant (alpha and beta0 ignored)."""


class ParamError(ValueError):
    """A parameter outside its allowed range; the message names field and range."""


@dataclass(frozen=True)
class Range:
    """Allowed interval of a scalar (or of each element of a vector) parameter.

    Attributes:
        lo: Lower bound.
        hi: Upper bound.
        lo_open: True if ``lo`` itself is not allowed.
        hi_open: True if ``hi`` itself is not allowed.
        unit: Unit, as printed in messages and on sliders.
        doc: One-line description (a slider's hint).
    """

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    doc: str = ""

    def violation(self, x: float) -> str | None:
        """What is wrong with ``x`` (e.g. ``"must be < 1"``), or None if it is in range."""
        if not math.isfinite(x):
            return "must be finite"
        if self.lo_open and not x > self.lo:
            return f"must be > {format_number(self.lo)}"
        if not self.lo_open and not x >= self.lo:
            return f"must be >= {format_number(self.lo)}"
        if self.hi_open and not x < self.hi:
            return f"must be < {format_number(self.hi)}"
        if not self.hi_open and not x <= self.hi:
            return f"must be <= {format_number(self.hi)}"
        return None

    def contains(self, x: float) -> bool:
        return self.violation(x) is None

    def describe(self) -> str:
        """E.g. ``(0, 1)`` or ``(0, 1000] 1/s``."""
        s = f"{'(' if self.lo_open else '['}{format_number(self.lo)}, {format_number(self.hi)}{')' if self.hi_open else ']'}"
        return f"{s} {self.unit}".strip()

    def check(self, name: str, value: Any) -> None:
        """Raise :class:`ParamError` unless every element of ``value`` is in range."""
        arr = np.atleast_1d(np.asarray(value, dtype=float))
        for i, x in enumerate(arr):
            if not self.contains(float(x)):
                where = f"{name}[{i}]" if arr.size > 1 else name
                raise ParamError(f"{where} = {format_number(float(x))} is outside the allowed range {self.describe()}")


def format_number(x: float) -> str:
    """A number as messages print it: ``%g``, and ``inf``/``-inf``."""
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:g}"


def _p(rng: Range, **kw: Any) -> Any:
    return field(metadata={"range": rng}, **kw)


def field_range(cls: type, name: str) -> Range | None:
    """The :class:`Range` declared for ``cls.name``, or None."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get("range")
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def box_faults(lo: Any, hi: Any, point: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a per-joint box [lo, hi] fails: (empty, below, above), boolean arrays per joint.

    ``empty``: not lo < hi. ``below`` / ``above``: ``point`` (a number or one
    per joint; None: no point) is below lo / above hi. The one limit-box rule,
    used by :class:`Limits` and by the preset schema's checks.
    """
    a, b = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    empty = ~(a < b)
    if point is None:
        none = np.zeros(a.shape, dtype=bool)
        return empty, none, none
    x = np.asarray(point, dtype=float)
    return empty, ~(x >= a), ~(x <= b)


def _vec(x: Any, n: int | None = None) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    a.setflags(write=False)
    if n is not None and a.size != n:
        raise ParamError(f"expected {n} values, got {a.size}")
    return a


@dataclass(frozen=True)
class LawParams:
    """Gains of the adaptive barrier law (eq:petc_control_policy) and the TBG (eq:petc_TBG)."""

    K: np.ndarray = _p(Range(0.0, 1e5, lo_open=True, unit="1/s", doc="filter gain K_i of xi = deps + K eps (eq:petc_filter)"))
    """[1/s] Diagonal of K, shape (n,), each > 0."""
    rho: float = _p(Range(0.0, 1e3, lo_open=True, unit="N m", doc="barrier gain rho (eq:petc_control_policy)"))
    """[N m] Barrier gain."""
    omega: float = _p(Range(0.0, 1e3, lo_open=True, unit="rad/s", doc="barrier radius omega: the law keeps ||xi|| < omega"))
    """[rad/s] Barrier radius on ||xi||."""
    gamma1: float = _p(Range(0.0, 1e3, lo_open=True, unit="1/s", doc="adaptation rate gamma1 of chi"))
    """[1/s] Adaptation rate of chi."""
    gamma2: float = _p(
        Range(0.0, 1.0 / math.sqrt(2.0), lo_open=True, unit="", doc="adaptation gain gamma2, 0 < gamma2 <= 1/||J|| = 1/sqrt(2)")
    )
    """[-] Adaptation gain; the paper requires 0 < gamma2 <= ||J||^-1."""
    T: float = _p(
        Range(0.0, 600.0, lo_open=True, unit="s", doc="prescribed time T of the time-base generator (applies on reset)")
    )
    """[s] Prescribed settling time."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _vec(self.K))
        for f in dataclasses.fields(self):
            f.metadata["range"].check(f"controller.{f.name}", getattr(self, f.name))

    @property
    def n(self) -> int:
        return int(self.K.size)


@dataclass(frozen=True)
class TriggerParams:
    """Periodic event trigger (eq:petc_mechanism)."""

    mode: str
    """One of :data:`TRIGGER_MODES`."""
    h: float = _p(Range(0.0, 1.0, lo_open=True, unit="s", doc="monitoring period h, a whole multiple of dt"))
    """[s] Monitoring period (ignored in ``cetc`` mode, which checks every dt)."""
    alpha: float = _p(Range(0.0, 1.0, lo_open=True, hi_open=True, unit="", doc="relative threshold alpha, 0 < alpha < 1"))
    """[-] Relative threshold."""
    beta0: float = _p(
        Range(
            0.0,
            1.0,
            lo_open=True,
            hi_open=True,
            unit="N m/s",
            doc="slope beta0 of the decaying threshold beta(t) = beta0 (T - t)",
        )
    )
    """[N m/s] Slope of the absolute threshold beta(t)."""

    def __post_init__(self) -> None:
        if self.mode not in TRIGGER_MODES:
            raise ParamError(f"trigger.mode = {self.mode!r} is not one of {', '.join(TRIGGER_MODES)}")
        for f in dataclasses.fields(self):
            if "range" in f.metadata:
                f.metadata["range"].check(f"trigger.{f.name}", getattr(self, f.name))


@dataclass(frozen=True)
class Limits:
    """State and input constraints (eq:petc_SI_constraints), each shape (n,)."""

    q_lo: np.ndarray
    """[rad]"""
    q_hi: np.ndarray
    """[rad]"""
    dq_lo: np.ndarray
    """[rad/s] (the paper's nu_lo)"""
    dq_hi: np.ndarray
    """[rad/s] (the paper's nu_hi)"""
    u_lo: np.ndarray
    """[N m] Saturation of eq:petc_saturation_function."""
    u_hi: np.ndarray
    """[N m]"""
    eta: float | None = None
    """[1/s] eta of the state-constraint box; must exceed
    max_i (dq_hi_i - dq_lo_i)/(q_hi_i - q_lo_i). None: 1.1 times that bound."""

    def __post_init__(self) -> None:
        names = ("q_lo", "q_hi", "dq_lo", "dq_hi", "u_lo", "u_hi")
        vals = [_vec(getattr(self, k)) for k in names]
        n = vals[0].size
        for k, v in zip(names, vals):
            if v.size != n:
                raise ParamError(f"limits.{k} has {v.size} values, expected {n} (one per joint)")
            object.__setattr__(self, k, v)
        for lo, hi in (("q_lo", "q_hi"), ("dq_lo", "dq_hi"), ("u_lo", "u_hi")):
            a, b = getattr(self, lo), getattr(self, hi)
            bad = np.nonzero(box_faults(a, b)[0])[0]
            if bad.size:
                i = int(bad[0])
                raise ParamError(f"limits.{lo}[{i}] = {a[i]:g} must be below limits.{hi}[{i}] = {b[i]:g}")
        for k in ("dq_lo", "u_lo"):
            hi = k.replace("_lo", "_hi")
            _, below, above = box_faults(getattr(self, k), getattr(self, hi), 0.0)
            if np.any(below) or np.any(above):
                raise ParamError(f"limits.{k}..limits.{hi} must contain 0")
        eta_min = self.eta_min
        if self.eta is None:
            object.__setattr__(self, "eta", 1.1 * eta_min)
        elif not (math.isfinite(self.eta) and self.eta > eta_min):
            raise ParamError(f"limits.eta = {self.eta:g} must exceed max_i (dq_hi-dq_lo)/(q_hi-q_lo) = {eta_min:g} 1/s")

    @property
    def n(self) -> int:
        return int(self.q_lo.size)

    @property
    def eta_min(self) -> float:
        return float(np.max((self.dq_hi - self.dq_lo) / (self.q_hi - self.q_lo)))


@dataclass(frozen=True)
class PetcParams:
    """Everything the controller needs, for one run segment.

    Attributes:
        law: Gains of the law.
        trigger: The event trigger.
        limits: Constraints.
        dt: [s] Base (sampling) period of the loop; ``trigger.h`` must be a
            whole multiple of it (cf. dm_control's ``compute_n_steps``).
    """

    law: LawParams
    trigger: TriggerParams
    limits: Limits
    dt: float = _p(Range(1e-6, 0.01, unit="s", doc="base period dt of the loop (applies on reset)"))

    def __post_init__(self) -> None:
        field_range(PetcParams, "dt").check("simulation.dt", self.dt)
        if self.law.n != self.limits.n:
            raise ParamError(f"controller.K has {self.law.n} values but the limits have {self.limits.n} joints")
        _ = self.steps_per_monitor  # validates h against dt

    @property
    def n(self) -> int:
        return self.law.n

    @property
    def steps_per_monitor(self) -> int:
        """Base samples per monitoring period: 1 in ``cetc`` mode, else h/dt (an integer)."""
        if self.trigger.mode == "cetc":
            return 1
        return monitor_steps(self.trigger.h, self.dt)

    @property
    def h_eff(self) -> float:
        """[s] The monitoring period actually used (dt in ``cetc`` mode)."""
        return self.steps_per_monitor * self.dt


def monitor_steps(h: float, dt: float, *, names: tuple[str, str] = ("trigger.h", "simulation.dt")) -> int:
    """h/dt as an integer, refusing an h that is not a whole multiple of dt (``names`` in the message)."""
    ratio = h / dt
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6 * max(1.0, ratio):
        raise ParamError(
            f"{names[0]} = {h:g} s is not a whole multiple of {names[1]} = {dt:g} s "
            f"(allowed: {dt:g}, {2 * dt:g}, {3 * dt:g}, ... s)"
        )
    return k
