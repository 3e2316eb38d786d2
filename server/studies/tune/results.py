"""A study's outcome as rows: :class:`TuneResult`, and :func:`collect`, which makes the rows of a study's trials.

A row is one counted trial (finished, and not cut short by a stop): its
number and state, its parameters (``trigger.h`` also in seconds), its
objectives and constraint values, ``feasible``, ``pareto``, ``wall_s`` [s]
and ``error``, the columns of trials.csv (:mod:`server.studies.tune.outputs`).
The front is the feasible Pareto front, sorted along the first objective,
each setting once (trials of identical settings are one point: the first).
:func:`first_choice` is the point offered first (the lowest first objective
at or below the starting point's second), :func:`importances` optuna's
parameter importances over the feasible trials.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from server.studies.tune.objectives import CONSTRAINTS

if TYPE_CHECKING:
    import optuna

    from server.studies.tune.objectives import Objective
    from server.studies.tune.study import TuneConfig


@dataclass
class TuneResult:
    """A study's outcome: every trial as a row, the Pareto front, the starting preset's row."""

    config: TuneConfig
    study: optuna.Study
    rows: list[dict[str, Any]]
    front: list[dict[str, Any]]
    start: dict[str, Any] | None
    wall_s: float = 0.0
    trials_run: int = 0
    where: str = ""
    interrupted: bool = False


def _row(cfg: TuneConfig, t: Any, front_ids: set[int]) -> dict[str, Any]:
    from optuna.trial import TrialState

    r: dict[str, Any] = {"number": t.number, "state": t.state.name}
    for d in cfg.space:
        r[d.name] = t.params.get(d.name)
        if d.kind == "steps" and d.name in t.params:
            r[d.path] = round(int(t.params[d.name]) * float(cfg.preset.simulation.dt), 12)
    vals = t.values if t.state == TrialState.COMPLETE else None
    for i, o in enumerate(cfg.objectives):
        r[o.name] = vals[i] if vals else math.nan
    got = {"rmse_over_cap": 0.0, **t.constraints}  # a trial stored before the cap existed had none
    cons = [got[c] for c in CONSTRAINTS] if all(c in got for c in CONSTRAINTS) else None
    for i, c in enumerate(CONSTRAINTS):
        r[c] = cons[i] if cons else math.nan
    r["feasible"] = bool(cons) and all(c <= 0 for c in cons) and vals is not None
    r["pareto"] = t.number in front_ids
    r["wall_s"] = t.user_attrs.get("wall_s", math.nan)
    r["error"] = t.user_attrs.get("error", "")
    return r


def collect(cfg: TuneConfig, study: optuna.Study) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, Any] | None]:
    """(rows of every trial, the feasible Pareto front sorted along the first objective, the start's row)."""
    from optuna.trial import TrialState

    trials = [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state in (TrialState.COMPLETE, TrialState.FAIL) and not t.user_attrs.get("interrupted")
    ]
    best = study.best_trials if any(t.state == TrialState.COMPLETE for t in trials) else []
    front_ids = {t.number for t in best if t.constraints and all(c <= 0 for c in t.constraints.values())}
    rows = [_row(cfg, t, front_ids) for t in trials]
    front = _once(cfg, sorted((r for r in rows if r["pareto"]), key=lambda r: [r[o.name] for o in cfg.objectives]))
    start = study.user_attrs.get("start")
    for r, t in zip(rows, trials):
        if t.user_attrs.get("start"):
            start = {**r, "number": t.number}
    return rows, front, start


def _once(cfg: TuneConfig, front: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``front`` with each setting once: of trials with identical settings (the same run), the first."""
    seen: dict[tuple[Any, ...], dict[str, Any]] = {}
    for r in sorted(front, key=lambda r: r["number"]):
        seen.setdefault(tuple(r[d.name] for d in cfg.space), r)
    kept = {id(r) for r in seen.values()}
    return [r for r in front if id(r) in kept]


def first_choice(
    front: Sequence[Mapping[str, Any]], start: Mapping[str, Any] | None, objectives: Sequence[Objective]
) -> int | None:
    """The trial number of the point offered first: the best first objective among the points whose second
    is no worse than the starting point's (the lowest transmission at or below its RMSE); else the best second.

    A study of one objective, or without a starting point, offers its best first objective.
    """
    if not front:
        return None
    a = objectives[0]
    sign_a = 1.0 if a.direction == "minimize" else -1.0
    if len(objectives) < 2:
        return int(min(front, key=lambda r: sign_a * r[a.name])["number"])
    b = objectives[1]
    sign_b = 1.0 if b.direction == "minimize" else -1.0
    ok = front
    if start and not start.get("error") and start.get(b.name) is not None and math.isfinite(start[b.name]):
        ok = [r for r in front if sign_b * r[b.name] <= sign_b * start[b.name] * (1 + 1e-12)]
    if not ok:
        return int(min(front, key=lambda r: sign_b * r[b.name])["number"])
    return int(min(ok, key=lambda r: (sign_a * r[a.name], sign_b * r[b.name]))["number"])


def importances(cfg: TuneConfig, study: optuna.Study, min_trials: int = 4) -> dict[str, dict[str, float]] | None:
    """optuna's parameter importances (``optuna.importance``, PED-ANOVA) over the study's feasible trials.

    ``{"front": {param: importance}, <objective>: {...}}``: for reaching the feasible front, then for each
    objective alone; each sums to 1. None with fewer than ``min_trials`` feasible trials.
    """
    import warnings

    import optuna
    from optuna.trial import TrialState

    feasible = [
        t
        for t in study.get_trials(deepcopy=False)
        if t.state == TrialState.COMPLETE and t.constraints and all(c <= 0 for c in t.constraints.values())
    ]
    if len(feasible) < min_trials:
        return None
    sub = optuna.create_study(directions=[o.direction for o in cfg.objectives])
    sub.add_trials(feasible)
    out: dict[str, dict[str, float]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # too few trials, or all alike: importances come out equal, as shown
        try:
            if len(cfg.objectives) > 1:
                out["front"] = optuna.importance.get_param_importances(sub)
            for i, o in enumerate(cfg.objectives):
                sign = 1.0 if o.direction == "minimize" else -1.0  # PED-ANOVA takes lower as better
                out[o.name] = optuna.importance.get_param_importances(sub, target=lambda t, i=i, sign=sign: sign * t.values[i])
        except (ValueError, RuntimeError, ZeroDivisionError):
            return None
    return {k: {p: float(v) for p, v in d.items()} for k, d in out.items()}
