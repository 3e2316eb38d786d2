"""A study's outcome as rows: :class:`TuneResult`, and :func:`collect`, which makes the rows of a study's trials.

A row is one counted trial (finished, and not cut short by a stop): its
number and state, its parameters (``trigger.h`` also in seconds), its
objectives and constraint values, ``feasible``, ``pareto``, ``wall_s`` [s]
and ``error``, the columns of trials.csv (:mod:`server.studies.tune.outputs`).
The front is the feasible Pareto front, sorted along the first objective.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from server.studies.tune.objectives import CONSTRAINTS

if TYPE_CHECKING:
    import optuna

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
    got = t.constraints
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
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: [r[o.name] for o in cfg.objectives])
    start = study.user_attrs.get("start")
    for r, t in zip(rows, trials):
        if t.user_attrs.get("start"):
            start = {**r, "number": t.number}
    return rows, front, start
