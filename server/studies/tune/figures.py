"""The study's figure: the first two objectives, the feasible Pareto front, dominated and infeasible trials apart.

Drawn on matplotlib's Agg canvas only (no GUI backend): :func:`plot` writes
pareto.png, :func:`figure_rgb` the same as an image. The starting preset and
the paper's published values (:func:`paper_point`) are marked where known,
with :func:`paper_note` when the paper measured on the robot (with its sensor
noise) and the study has no noise; a study of one objective is drawn against
the trial number. :func:`front_plotly` is the dashboard's figure of the same
(plotly, read point by point: hovering a trial shows its gains), drawn from
the study's summary (:func:`server.studies.tune.outputs.summary`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from server.studies.tune.results import TuneResult
    from server.studies.tune.study import TuneConfig


ROBOT_MODELS = ("fr3",)
"""The models whose paper figures were measured on the real robot, with its sensor noise (docs/paper-map.md §6B, §7.6)."""


def paper_note(cfg: TuneConfig, noise: bool) -> str:
    """What to read beside the paper's point: empty unless it is a robot's measurement and the study has no noise."""
    if noise or paper_point(cfg) is None or cfg.preset.plant.model not in ROBOT_MODELS:
        return ""
    return (
        "The paper's point was measured on the robot, with its sensor noise; this study runs without noise "
        "(add a noise scenario), so its transmissions are not comparable with it."
    )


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
            label=f"infeasible ({len(infeasible)}: a limit after T, a breach, MIET < h or over the cap)",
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
            label="the paper's published values" + (" (robot, noisy; here none)" if paper_note(cfg, _noise(cfg)) else ""),
        )
    from server.studies.tune.study import cap_of

    cap = cap_of(cfg, result.study)
    if cap is not None and len(objs) >= 2 and objs[1].name == "rmse":
        ax.axhline(cap, color="tab:red", ls="--", lw=1, label=f"error cap {cap:.3g} deg (--max-rmse)")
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


def _noise(cfg: TuneConfig) -> bool:
    from server.studies.tune.scenarios import has_noise

    return has_noise(cfg.preset, cfg.scenarios)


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


def _hover(summ: Mapping[str, Any], r: Mapping[str, Any]) -> str:
    """One trial's hover text: its number, objectives with units, every searched setting, why it is infeasible."""
    from server.studies.tune.outputs import setting_text

    units = summ.get("units", {})
    head = [f"<b>#{r['number']}</b>"] + [_value_text(r.get(o), units.get(o, "")) for o in summ["objectives"]]
    lines = [" · ".join(head)]
    settings = r.get("settings", {})
    lines += [setting_text(d, settings.get(d["name"]), summ.get("dt", 0.0)) for d in summ.get("space", [])]
    if r.get("violated"):
        lines.append("infeasible: " + ", ".join(r["violated"]))
    return "<br>".join(lines)


def _value_text(v: Any, unit: str) -> str:
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        return "-"
    return f"{v:.4g} {unit}".strip()


def front_plotly(summ: Mapping[str, Any], *, loaded: int | None = None) -> Any:
    """The study's front as a plotly figure, from its summary with ``objectives`` (GET /api/tune and ``rows``).

    The feasible Pareto front (a line, along the first objective), feasible dominated trials in grey,
    infeasible ones as red crosses, the starting point (a star), the paper's point (a diamond, with its
    note), the error cap (a dashed line when the RMSE is drawn) and trial ``loaded`` ringed. Hovering a
    point shows its trial number, objectives and gains. A study of one objective is drawn against the
    trial number.
    """
    import plotly.graph_objects as go

    objs = list(summ["objectives"])
    units = summ.get("units", {})
    rows = [r for r in summ.get("rows", []) if r.get("state") == "COMPLETE"]
    one = len(objs) < 2
    x = (lambda r: r["number"]) if one else (lambda r: r[objs[0]])
    y = (lambda r: r[objs[0]]) if one else (lambda r: r[objs[1]])
    front_ids = {p["number"] for p in summ.get("front", [])}
    fig = go.Figure()

    def scatter(pts: list[Mapping[str, Any]], name: str, **kw: Any) -> None:
        if pts:
            fig.add_trace(
                go.Scatter(
                    x=[x(r) for r in pts],
                    y=[y(r) for r in pts],
                    text=[_hover(summ, r) for r in pts],
                    hovertemplate="%{text}<extra></extra>",
                    name=name,
                    **kw,
                )
            )

    infeasible = [r for r in rows if not r["feasible"]]
    dominated = [r for r in rows if r["feasible"] and r["number"] not in front_ids]
    front = sorted((r for r in rows if r["number"] in front_ids), key=x)
    scatter(
        infeasible,
        f"infeasible ({len(infeasible)})",
        mode="markers",
        marker={"symbol": "x", "size": 6, "color": "#d62728"},
        opacity=0.6,
    )
    scatter(dominated, f"feasible, dominated ({len(dominated)})", mode="markers", marker={"size": 6, "color": "#999999"})
    scatter(
        front, f"Pareto front ({len(front)})", mode="lines+markers", marker={"size": 8, "color": "#1f77b4"}, line={"width": 1.5}
    )
    start = summ.get("start")
    if start and not start.get("error") and not one:
        scatter(
            [{**start, "settings": {d["name"]: start.get(d["name"]) for d in summ.get("space", [])}}],
            "starting point",
            mode="markers",
            marker={"symbol": "star", "size": 15, "color": "black"},
        )
    chosen = next((r for r in rows if r["number"] == loaded), None)
    if chosen is not None:
        scatter(
            [chosen],
            f"loaded: #{loaded}",
            mode="markers",
            marker={"symbol": "circle-open", "size": 18, "color": "#2ca02c", "line": {"width": 3}},
        )
    paper = summ.get("paper")
    if paper and not one:
        note = " (robot, with noise)" if summ.get("paper_note") else ""
        fig.add_trace(
            go.Scatter(
                x=[paper[0]],
                y=[paper[1]],
                mode="markers",
                marker={"symbol": "diamond", "size": 11, "color": "#ff7f0e", "line": {"width": 1, "color": "black"}},
                name="the paper" + note,
                hovertemplate="the paper's published values" + note + "<br>%{x:.4g}, %{y:.4g}<extra></extra>",
            )
        )
    cap = summ.get("max_rmse")
    if cap is not None and not one and "rmse" in objs[:2]:
        if objs[1] == "rmse":
            fig.add_hline(y=cap, line={"dash": "dash", "color": "#d62728", "width": 1}, annotation_text=f"cap {cap:.3g} deg")
        else:
            fig.add_vline(x=cap, line={"dash": "dash", "color": "#d62728", "width": 1}, annotation_text=f"cap {cap:.3g} deg")

    def axis(name: str, values: list[float]) -> dict[str, Any]:
        pos = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v) and v > 0]
        label = f"{name} [{units[name]}]" if units.get(name) else name
        return {"title": {"text": label}, "type": "log" if len(pos) >= 2 and max(pos) > 30 * min(pos) else "linear"}

    xa = {"title": {"text": "trial"}} if one else axis(objs[0], [x(r) for r in rows])
    ya = axis(objs[0] if one else objs[1], [y(r) for r in rows])
    if not one and objs[1] == "rmse" and ya["type"] == "linear":
        # the front, the start, the paper and the cap in view; trials far above (a diverging gain) zoomed out of it
        seen = [y(r) for r in rows if r["feasible"]] + [v for v in (cap, (paper or [None, None])[1]) if v is not None]
        if start and not start.get("error"):
            seen.append(start[objs[1]])
        seen = [v for v in seen if isinstance(v, (int, float)) and math.isfinite(v)]
        if seen:
            ya["range"] = [0.0, 1.3 * max(seen)]
    fig.update_layout(
        xaxis=xa,
        yaxis=ya,
        margin={"l": 50, "r": 10, "t": 10, "b": 10},
        legend={"orientation": "h", "y": -0.22, "font": {"size": 10}},
        hovermode="closest",
        template="plotly_white",
        height=460,
    )
    return fig
