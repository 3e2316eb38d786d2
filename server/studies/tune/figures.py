"""The study's figure: the first two objectives, the feasible Pareto front, dominated and infeasible trials apart.

Drawn on matplotlib's Agg canvas only (no GUI backend): :func:`plot` writes
pareto.png, :func:`figure_rgb` is the dashboard's picture of the front as it
grows. The starting preset and the paper's published values
(:func:`paper_point`) are marked where known; a study of one objective is
drawn against the trial number.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from server.studies.tune.results import TuneResult
    from server.studies.tune.study import TuneConfig


def paper_point(cfg: TuneConfig) -> list[float] | None:
    """The paper's published values of the first two objectives, where it gives both."""
    paper = cfg.preset.paper
    if paper is None:
        return None
    known = {
        "transmission": paper.transmission_pct,
        "rmse": max(paper.rmse_q_deg) if paper.rmse_q_deg else None,
        "rmse_dq": max(paper.rmse_dq_deg_s) if paper.rmse_dq_deg_s else None,
        "iet": paper.iet_mean_s,
    }
    vals = [known.get(o.name) for o in cfg.objectives[:2]]
    return [float(v) for v in vals] if len(vals) == 2 and all(v is not None for v in vals) else None


def figure(result: TuneResult, *, size: tuple[float, float] = (8.0, 5.6), dpi: int = 130) -> Figure:
    """The first two objectives: the feasible Pareto front, dominated and infeasible trials apart, the start and the paper."""
    from matplotlib.figure import Figure

    cfg = result.config
    objs = cfg.objectives
    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    ax = fig.subplots()
    done = [r for r in result.rows if r["state"] == "COMPLETE"]
    failed = len(result.rows) - len(done)
    if len(objs) == 1:
        o = objs[0]
        x = lambda r: r["number"]  # noqa: E731
        y = lambda r: r[o.name]  # noqa: E731
        ax.set_xlabel("trial")
        ax.set_ylabel(o.label)
    else:
        x = lambda r: r[objs[0].name]  # noqa: E731
        y = lambda r: r[objs[1].name]  # noqa: E731
        ax.set_xlabel(objs[0].label + ("" if objs[0].direction == "minimize" else " (maximized)"))
        ax.set_ylabel(objs[1].label + ("" if objs[1].direction == "minimize" else " (maximized)"))
    infeasible = [r for r in done if not r["feasible"]]
    dominated = [r for r in done if r["feasible"] and not r["pareto"]]
    front = sorted(result.front, key=x)
    if infeasible:
        ax.scatter(
            [x(r) for r in infeasible],
            [y(r) for r in infeasible],
            marker="x",
            s=22,
            color="tab:red",
            alpha=0.55,
            label=f"infeasible ({len(infeasible)}: a limit after T, a breach or MIET < h)",
        )
    if dominated:
        ax.scatter(
            [x(r) for r in dominated],
            [y(r) for r in dominated],
            s=16,
            color="0.6",
            alpha=0.8,
            label=f"feasible, dominated ({len(dominated)})",
        )
    if front:
        ax.plot(
            [x(r) for r in front],
            [y(r) for r in front],
            "o-",
            color="tab:blue",
            ms=6,
            lw=1.2,
            label=f"Pareto front ({len(front)}: pareto/*.yaml)",
            zorder=4,
        )
    start = result.start
    if start and not start.get("error") and len(objs) >= 2:
        ax.scatter(
            [start[objs[0].name]],
            [start[objs[1].name]],
            marker="*",
            s=220,
            color="black",
            zorder=6,
            label=f"starting preset {cfg.preset.name}" + ("" if start.get("feasible") else " (infeasible)"),
        )
    pp = paper_point(cfg)
    if pp is not None:
        ax.scatter(
            [pp[0]],
            [pp[1]],
            marker="D",
            s=70,
            color="tab:orange",
            edgecolors="black",
            zorder=6,
            label="the paper's published values",
        )
    pos = [y(r) for r in done if math.isfinite(y(r)) and y(r) > 0]
    if len(objs) >= 2 and len(pos) >= 2 and max(pos) > 30 * min(pos):
        ax.set_yscale("log")
    posx = [x(r) for r in done if math.isfinite(x(r)) and x(r) > 0]
    if len(objs) >= 2 and len(posx) >= 2 and max(posx) > 30 * min(posx):
        ax.set_xscale("log")
    ax.grid(True, alpha=0.3, which="both")
    where = f", {len(cfg.scenarios)} scenarios (worst kept)" if cfg.scenarios else ""
    ax.set_title(
        f"petc tune {cfg.preset.name}: {len(result.rows)} trials ({failed} failed), {cfg.sampler}, seed {cfg.seed}{where}",
        fontsize="medium",
    )
    if not done:
        ax.text(0.5, 0.5, "no finished trial yet", transform=ax.transAxes, ha="center", va="center", color="grey")
    else:  # below the axes: the points reach every corner
        fig.legend(loc="outside lower center", ncols=2, fontsize="small", frameon=False)
    return fig


def plot(result: TuneResult, path: str | os.PathLike[str]) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure(result)).print_png(str(path))
    return path


def figure_rgb(result: TuneResult, *, size: tuple[float, float] = (6.0, 5.2), dpi: int = 90) -> Any:
    """:func:`figure` as an RGB image array (H, W, 3), uint8: the dashboard's picture of the front."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(figure(result, size=size, dpi=dpi))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
