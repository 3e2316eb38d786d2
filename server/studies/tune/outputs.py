"""What a study leaves: trials.csv, pareto.csv, pareto.png and pareto/<preset>_t<N>.yaml; its front as text or JSON.

:func:`write_outputs` writes the files into the study's folder (the figure
is :func:`server.studies.tune.figures.plot`'s); :func:`trial_preset` is the
starting preset with one trial's settings, named ``<preset>_t<N>`` (a Pareto
file, or the dashboard's Load point). :func:`format_front` is the table
``petc tune`` prints, :func:`summary` what the dashboard shows (the front, every
trial, the point offered first, the error cap, the importances),
:func:`setting_text` one searched setting as a reader reads it.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.schema.paths import split_path
from server.studies.tune.figures import paper_note, paper_point, plot
from server.studies.tune.objectives import CONSTRAINTS
from server.studies.tune.results import first_choice, importances
from server.studies.tune.scenarios import _preset_with, has_noise
from server.studies.tune.space import settings_of
from server.studies.tune.study import cap_of

if TYPE_CHECKING:
    from server.schema import Preset
    from server.studies.tune.results import TuneResult
    from server.studies.tune.study import TuneConfig


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if v is None:
        return ""
    return str(v)


def _columns(cfg: TuneConfig) -> list[str]:
    cols = ["number", "state", "feasible", "pareto"]
    for d in cfg.space:
        cols.append(d.name)
        if d.kind == "steps":
            cols.append(d.path)
    cols += [o.name for o in cfg.objectives] + list(CONSTRAINTS) + ["wall_s", "error"]
    return cols


def _write_csv(path: Path, cols: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in cols])
    return path


def pareto_presets(result: TuneResult) -> list[tuple[str, Preset]]:
    """(file name, preset) of every Pareto point: the starting preset with the trial's settings."""
    cfg = result.config
    out = []
    trials = {t.number: t for t in result.study.get_trials(deepcopy=False)}
    for r in result.front:
        t = trials[r["number"]]
        what = ", ".join(f"{o.name} {r[o.name]:.4g}" for o in cfg.objectives)
        worst = f" (worst of {len(cfg.scenarios)} scenarios)" if cfg.scenarios else ""
        preset = trial_preset(cfg, t.number, t.params, f"petc tune of {cfg.preset.name}, trial {t.number}: {what}{worst}")
        out.append((f"{preset.name}.yaml", preset))
    return out


def trial_preset(cfg: TuneConfig, number: int, params: Mapping[str, Any], description: str | None = None) -> Preset:
    """The starting preset with trial ``number``'s settings (and the study's run length), named ``<preset>_t<N>``."""
    settings = settings_of(cfg.space, params, cfg.preset)
    if cfg.duration is not None:
        settings["simulation.duration"] = float(cfg.duration)
    settings["name"] = f"{cfg.preset.name}_t{number}"[:64]
    if description is not None:
        settings["description"] = description[:200]
    return _preset_with(cfg.preset, None, settings)


def write_outputs(result: TuneResult, out: str | os.PathLike[str] | None = None) -> list[Path]:
    """trials.csv, pareto.csv, pareto.png and pareto/<preset>_t<N>.yaml in ``out`` (default the config's)."""
    cfg = result.config
    out = Path(out if out is not None else cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = _columns(cfg)
    paths = [_write_csv(out / "trials.csv", cols, result.rows), _write_csv(out / "pareto.csv", cols, result.front)]
    paths.append(plot(result, out / "pareto.png"))
    pdir = out / "pareto"
    pdir.mkdir(exist_ok=True)
    for old in pdir.glob(f"{cfg.preset.name}_t*.yaml"):
        old.unlink()
    for name, preset in pareto_presets(result):
        p = pdir / name
        p.write_text(preset.to_yaml(), encoding="utf-8")
        paths.append(p)
    return paths


def format_front(result: TuneResult, limit: int = 20) -> str:
    """The front as a table, sorted along the first objective."""
    cfg = result.config
    lines = []
    head = ["trial"] + [f"{o.name} [{o.unit}]" if o.unit else o.name for o in cfg.objectives] + [d.name for d in cfg.space]
    lines.append("  ".join(f"{h:>14}" for h in head))
    for r in result.front[:limit]:
        cells = [f"{r['number']:>14d}"] + [f"{r[o.name]:>14.5g}" for o in cfg.objectives]
        cells += [f"{r[d.name]:>14.5g}" if isinstance(r[d.name], (int, float)) else f"{'':>14}" for d in cfg.space]
        lines.append("  ".join(cells))
    if len(result.front) > limit:
        lines.append(f"... {len(result.front) - limit} more in pareto.csv")
    return "\n".join(lines)


def setting_text(dim: Mapping[str, Any], value: Any, dt: float) -> str:
    """One searched setting as read: ``alpha 0.0312``, ``h 3 ms (3 dt)``, ``K x 1.25 (the preset's)``.

    ``dim`` is a :meth:`Dim.as_dict` (with ``name``); ``value`` the trial's optuna parameter.
    """
    short = split_path(str(dim["path"]))[-1]
    if not isinstance(value, (int, float)):
        return f"{short} -"
    if dim["kind"] == "steps":
        return f"{short} {int(value) * dt * 1e3:.6g} ms ({int(value)} dt)"
    if dim["kind"] == "scale":
        return f"{short} x {value:.4g} (the preset's)"
    return f"{short} {value:.4g}"


def _trial_row(cfg: TuneConfig, r: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: r[k] for k in ("number", "state", "feasible", "pareto")}
    out.update({o.name: r[o.name] for o in cfg.objectives})
    out["settings"] = {d.name: r[d.name] for d in cfg.space}
    out["violated"] = [c for c in CONSTRAINTS if isinstance(r[c], float) and r[c] > 0]
    out["error"] = str(r["error"])[:200]
    return out


def summary(result: TuneResult, *, with_importances: bool = True) -> dict[str, Any]:
    """What the dashboard shows of a study (JSON-safe).

    The counts; the front with each point's settings; the start; ``selected``, the point offered first
    (:func:`~server.studies.tune.results.first_choice`); ``units`` of the objectives; ``max_rmse`` [deg]
    (the error cap, None without one) and ``max_rmse_text``; ``noise`` (whether the runs measure with
    noise); ``paper`` (the paper's published point, when it gives the two objectives) and ``paper_note``;
    ``space`` (each searched dimension, with ``name``) and ``dt`` [s]; ``rows``, every trial
    (:func:`_trial_row`); ``importances`` (:func:`~server.studies.tune.results.importances`; None
    without ``with_importances``).
    """
    cfg = result.config
    front = []
    for r in result.front:
        point = {"number": r["number"], **{o.name: r[o.name] for o in cfg.objectives}}
        point["settings"] = {d.name: r[d.name] for d in cfg.space}
        front.append(point)
    cap = cap_of(cfg, result.study)
    noise = has_noise(cfg.preset, cfg.scenarios)
    return {
        "trials": len(result.rows),
        "feasible": sum(1 for r in result.rows if r["feasible"]),
        "front": front,
        "start": result.start,
        "selected": first_choice(result.front, result.start, cfg.objectives),
        "units": {o.name: o.unit for o in cfg.objectives},
        "max_rmse": cap,
        "max_rmse_text": cfg.max_rmse.describe(cap),
        "noise": noise,
        "paper": paper_point(cfg),
        "paper_note": paper_note(cfg, noise),
        "space": [{**d.as_dict(), "name": d.name} for d in cfg.space],
        "dt": float(cfg.preset.simulation.dt),
        "rows": [_trial_row(cfg, r) for r in result.rows],
        "importances": importances(cfg, result.study) if with_importances else None,
    }
