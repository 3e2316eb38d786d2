"""What a study minimizes or maximizes, and the constraints a trial must meet, each by name.

The paper's question is a trade-off: fewer transmissions (the trigger,
eq:petc_mechanism, checked every h) against tracking error, under the state,
input and barrier constraints that must hold (eq:petc_control_policy keeps
||xi|| < omega; eq:petc_saturation_function keeps u in its box).
:data:`OBJECTIVES` names each objective, a value of one run's metrics
(``--objectives transmission,rmse``, :func:`parse_objectives`), with its unit.
:data:`CONSTRAINTS` and :func:`constraint_values` follow optuna's convention:
a trial is feasible when every value is <= 0, so infeasible trials are kept
and shown apart. One of them is the error cap (``--max-rmse``,
:class:`ErrorCap`): a trial whose steady-state RMSE is above it is not
feasible, whatever its transmission.

An :class:`Objective` holds a lambda, which does not pickle: it pickles by
name, and the study's process rebuilds it from :data:`OBJECTIVES`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from server.studies.tune.errors import TuneError


@dataclass(frozen=True)
class Objective:
    """An objective by name: ``value(metrics)`` of one run, to ``direction``."""

    name: str
    label: str
    direction: str
    value: Callable[[Mapping[str, Any]], float]
    unit: str = ""

    def __reduce__(self) -> tuple[Any, ...]:  # by name: the study's process rebuilds it from OBJECTIVES
        return (_objective, (self.name,))


def _objective(name: str) -> Objective:
    return OBJECTIVES[name]


def _finite_max(xs: Sequence[float]) -> float:
    vals = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return max(vals) if vals else math.nan


def rmse_of(m: Mapping[str, Any]) -> float:
    """A run's max steady-state RMSE of q [deg] over the joints (NaN when the run ends before T)."""
    return _finite_max(m["rmse_q_deg"])


OBJECTIVES: dict[str, Objective] = {
    o.name: o
    for o in (
        Objective("transmission", "transmission [%]", "minimize", lambda m: float(m["transmission_pct"]), "%"),
        Objective("rmse", "max steady-state RMSE of q [deg]", "minimize", rmse_of, "deg"),
        Objective(
            "rmse_dq", "max steady-state RMSE of dq [deg/s]", "minimize", lambda m: _finite_max(m["rmse_dq_deg_s"]), "deg/s"
        ),
        Objective("iet", "mean inter-event time [s]", "maximize", lambda m: float(m["iet_mean_s"] or 0.0), "s"),
        Objective("energy", "control effort sum ||u||^2 dt [N^2 m^2 s]", "minimize", lambda m: float(m["u_energy"]), "N^2 m^2 s"),
        Objective(
            "settle",
            "settling time ||e|| < 1 deg [s]",
            "minimize",
            lambda m: float(m["settle_s"]) if m["settle_s"] is not None else float(m["sim_s"]),
            "s",
        ),
        Objective(
            "max_error",
            "max steady-state |e| [deg]",
            "minimize",
            lambda m: float(m["max_abs_e_steady_deg"]) if m["max_abs_e_steady_deg"] is not None else math.nan,
            "deg",
        ),
    )
}
"""The objectives by name. ``settle`` counts a run that never settles as its whole length."""

CONSTRAINTS = ("q_after_T", "dq_after_T", "u_after_T", "barrier_breaches", "miet_below_h", "rmse_over_cap")
"""The constraint values of a run, each feasible when <= 0: samples at t >= T out of the q, dq, u
limits; monitoring instants with ||xi|| >= omega (all the run); h - MIET [s] (0 with fewer than two events);
how far the max steady-state RMSE of q is above the error cap [deg] (0 within it or without a cap, infinite
when the run has no RMSE)."""


def constraint_values(m: Mapping[str, Any], h: float, max_rmse: float | None = None) -> list[float]:
    """A run's :data:`CONSTRAINTS` values at monitoring period ``h`` [s] under the error cap ``max_rmse`` [deg]."""
    vs = m["violations_steady"]
    miet = m["iet_min_s"]
    rmse = rmse_of(m)
    return [
        float(vs["q"]),
        float(vs["dq"]),
        float(vs["u"]),
        float(m["barrier_breaches"]),
        0.0 if miet is None else max(0.0, float(h) - float(miet) - 1e-9 * h),
        0.0 if max_rmse is None else (max(0.0, rmse - float(max_rmse)) if math.isfinite(rmse) else math.inf),
    ]


@dataclass(frozen=True)
class ErrorCap:
    """The error cap of a study (``--max-rmse``): a trial with a larger max steady-state RMSE of q is infeasible.

    Either ``deg`` (degrees) or ``times`` (a multiple of the starting point's RMSE, which the study
    resolves once trial 0 is run); neither: no cap.
    """

    deg: float | None = None
    times: float | None = None

    @property
    def text(self) -> str:
        """As ``--max-rmse`` takes it: ``0.2``, ``10x`` or ``none``."""
        if self.deg is not None:
            return f"{self.deg:g}"
        return f"{self.times:g}x" if self.times is not None else "none"

    def describe(self, resolved: float | None) -> str:
        """``max RMSE 0.2 deg``, ``max RMSE 1.1 deg (10x the starting point's)``, or ``no error cap``."""
        if self.deg is not None:
            return f"max RMSE {self.deg:.4g} deg"
        if self.times is None:
            return "no error cap"
        if resolved is None:
            return f"max RMSE {self.times:g}x the starting point's (not known yet)"
        return f"max RMSE {resolved:.4g} deg ({self.times:g}x the starting point's)"


def parse_max_rmse(text: str | float | None, source: str = "--max-rmse") -> ErrorCap:
    """``"0.2"`` (degrees), ``"10x"`` (10 times the starting point's RMSE) or ``"none"`` -> an :class:`ErrorCap`.

    Raises:
        TuneError: anything else, or out of range, named with ``source``.
    """
    allowed = "a number of degrees in (0, 180], a multiple of the starting point's RMSE as 10x (1x to 1e6x), or none"
    if text is None:
        return ErrorCap()
    if isinstance(text, bool):
        raise TuneError(f"{source} {text!r}: allowed: {allowed}")
    if isinstance(text, (int, float)):
        raw, times = str(text), False
    else:
        raw = text.strip().lower()
        if raw in ("", "none", "off"):
            return ErrorCap()
        times = raw.endswith("x")
        raw = raw[:-1].strip() if times else raw.removesuffix("deg").strip()
    try:
        v = float(raw)
    except ValueError:
        raise TuneError(f"{source} {text!r}: allowed: {allowed}") from None
    if times:
        if not (math.isfinite(v) and 1.0 <= v <= 1e6):
            raise TuneError(f"{source} {text!r}: the multiple is outside [1, 1e6]; allowed: {allowed}")
        return ErrorCap(times=v)
    if not (math.isfinite(v) and 0 < v <= 180.0):
        raise TuneError(f"{source} {text!r}: outside (0, 180] deg; allowed: {allowed}")
    return ErrorCap(deg=v)


def parse_objectives(text: str | Sequence[str]) -> list[Objective]:
    """``"transmission,rmse"`` -> the objectives; an unknown or repeated name raises :class:`TuneError`."""
    names = [s.strip() for s in (text.split(",") if isinstance(text, str) else text)]
    if not names or any(not n for n in names):
        raise TuneError(f"--objectives {text!r}: a comma list of names; allowed: {', '.join(OBJECTIVES)}")
    for n in names:
        if n not in OBJECTIVES:
            raise TuneError(f"--objectives: unknown objective {n!r}; allowed: {', '.join(OBJECTIVES)}")
    if len(set(names)) != len(names):
        raise TuneError(f"--objectives {text!r}: an objective is named twice")
    return [OBJECTIVES[n] for n in names]
