"""What a study minimizes or maximizes, and the constraints a trial must meet, each by name.

The paper's question is a trade-off: fewer transmissions (the trigger,
eq:petc_mechanism, checked every h) against tracking error, under the state,
input and barrier constraints that must hold (eq:petc_control_policy keeps
||xi|| < omega; eq:petc_saturation_function keeps u in its box).
:data:`OBJECTIVES` names each objective, a value of one run's metrics
(``--objectives transmission,rmse``, :func:`parse_objectives`).
:data:`CONSTRAINTS` and :func:`constraint_values` follow optuna's convention:
a trial is feasible when every value is <= 0, so infeasible trials are kept
and shown apart.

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

    def __reduce__(self) -> tuple[Any, ...]:  # by name: the study's process rebuilds it from OBJECTIVES
        return (_objective, (self.name,))


def _objective(name: str) -> Objective:
    return OBJECTIVES[name]


def _finite_max(xs: Sequence[float]) -> float:
    vals = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return max(vals) if vals else math.nan


OBJECTIVES: dict[str, Objective] = {
    o.name: o
    for o in (
        Objective("transmission", "transmission [%]", "minimize", lambda m: float(m["transmission_pct"])),
        Objective("rmse", "max steady-state RMSE of q [deg]", "minimize", lambda m: _finite_max(m["rmse_q_deg"])),
        Objective("rmse_dq", "max steady-state RMSE of dq [deg/s]", "minimize", lambda m: _finite_max(m["rmse_dq_deg_s"])),
        Objective("iet", "mean inter-event time [s]", "maximize", lambda m: float(m["iet_mean_s"] or 0.0)),
        Objective("energy", "control effort sum ||u||^2 dt [N^2 m^2 s]", "minimize", lambda m: float(m["u_energy"])),
        Objective(
            "settle",
            "settling time ||e|| < 1 deg [s]",
            "minimize",
            lambda m: float(m["settle_s"]) if m["settle_s"] is not None else float(m["sim_s"]),
        ),
        Objective(
            "max_error",
            "max steady-state |e| [deg]",
            "minimize",
            lambda m: float(m["max_abs_e_steady_deg"]) if m["max_abs_e_steady_deg"] is not None else math.nan,
        ),
    )
}
"""The objectives by name. ``settle`` counts a run that never settles as its whole length."""

CONSTRAINTS = ("q_after_T", "dq_after_T", "u_after_T", "barrier_breaches", "miet_below_h")
"""The constraint values of a run, each feasible when <= 0: samples at t >= T out of the q, dq, u
limits; monitoring instants with ||xi|| >= omega (all the run); h - MIET [s] (0 with fewer than two events)."""


def constraint_values(m: Mapping[str, Any], h: float) -> list[float]:
    vs = m["violations_steady"]
    miet = m["iet_min_s"]
    return [
        float(vs["q"]),
        float(vs["dq"]),
        float(vs["u"]),
        float(m["barrier_breaches"]),
        0.0 if miet is None else max(0.0, float(h) - float(miet) - 1e-9 * h),
    ]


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
