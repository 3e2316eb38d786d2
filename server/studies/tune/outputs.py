"""What a study leaves: trials.csv, pareto.csv, pareto.png and pareto/<preset>_t<N>.yaml; its front as text or JSON.

:func:`write_outputs` writes the files into the study's folder (the figure
is :func:`server.studies.tune.figures.plot`'s); :func:`trial_preset` is the
starting preset with one trial's settings, named ``<preset>_t<N>`` (a Pareto
file, or the dashboard's Load point). :func:`format_front` is the table
``petc tune`` prints, :func:`summary` what the dashboard shows.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.studies.tune.figures import plot
from server.studies.tune.objectives import CONSTRAINTS
from server.studies.tune.scenarios import _preset_with
from server.studies.tune.space import settings_of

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
    head = ["trial"] + [o.name for o in cfg.objectives] + [d.name for d in cfg.space]
    lines.append("  ".join(f"{h:>14}" for h in head))
    for r in result.front[:limit]:
        cells = [f"{r['number']:>14d}"] + [f"{r[o.name]:>14.5g}" for o in cfg.objectives]
        cells += [f"{r[d.name]:>14.5g}" if isinstance(r[d.name], (int, float)) else f"{'':>14}" for d in cfg.space]
        lines.append("  ".join(cells))
    if len(result.front) > limit:
        lines.append(f"... {len(result.front) - limit} more in pareto.csv")
    return "\n".join(lines)


def summary(result: TuneResult) -> dict[str, Any]:
    """What the dashboard shows of a study (JSON-safe): counts, the front with each point's settings, the start."""
    cfg = result.config
    front = []
    for r in result.front:
        point = {"number": r["number"], **{o.name: r[o.name] for o in cfg.objectives}}
        point["settings"] = {d.name: r[d.name] for d in cfg.space}
        front.append(point)
    return {
        "trials": len(result.rows),
        "feasible": sum(1 for r in result.rows if r["feasible"]),
        "front": front,
        "start": result.start,
    }
