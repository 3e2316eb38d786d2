"""The reproduction's figures (matplotlib, Agg canvas only): one per run and the combined ones.

- ``<preset>_states.png`` (:func:`_states_figure`, drawn in the run's worker):
  q [rad], dq [rad/s] and u [N m] against t [s] per joint, with the limits
  and T marked;
- ``iiwa_error_norms.png`` and ``fr3_error_norms.png``: ||e|| [deg] and
  ||de|| [deg/s] on a log scale, every method on one axis;
- ``iiwa_events.png`` and ``fr3_events.png``: the event raster (whole run
  and a zoom after T), the inter-event times [ms] against time and their
  histogram (:func:`_combined_figures`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from server.studies.reproduce.cases import Case


def _states_figure(
    path: Path,
    title: str,
    t: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    u: np.ndarray,
    limits: Mapping[str, Sequence[float]],
    T: float,
) -> None:
    """q, dq, u per joint (3 rows x n columns) with the limits (dashed red) and T (dotted)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = q.shape[1]
    fig = Figure(figsize=(2.3 * n, 6.6), dpi=100)  # a fixed layout: constrained costs 0.3 s on 21 axes
    fig.subplots_adjust(left=0.045, right=0.99, bottom=0.07, top=0.88, wspace=0.38, hspace=0.12)
    axes = fig.subplots(3, n, sharex=True, squeeze=False)
    rows = (
        (q, "q_lo", "q_hi", "q [rad]"),
        (dq, "dq_lo", "dq_hi", "dq [rad/s]"),
        (u, "u_lo", "u_hi", "u [N m]"),
    )
    for r, (x, lo, hi, ylabel) in enumerate(rows):
        for j in range(n):
            ax = axes[r][j]
            ax.plot(t, x[:, j], lw=0.7, color="tab:blue")
            ax.axhline(limits[lo][j], ls="--", lw=0.9, color="tab:red")
            ax.axhline(limits[hi][j], ls="--", lw=0.9, color="tab:red")
            ax.axvline(T, ls=":", lw=1.0, color="black")
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize="x-small")
            if r == 0:
                ax.set_title(f"joint {j + 1}", fontsize="small")
            if j == 0:
                ax.set_ylabel(ylabel, fontsize="small")
            if r == 2:
                ax.set_xlabel("t [s]", fontsize="small")
    fig.suptitle(f"{title}\nlimits dashed red, T = {T:g} s dotted", fontsize="medium")
    FigureCanvasAgg(fig).print_png(str(path))


_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink")


def _combined_figures(cases: Sequence[Case], out: Path) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    paths = []
    for family, title in (("iiwa", "iiwa 14 (paper case A): proposed and baselines"), ("fr3", "FR3 (paper case B), simulated")):
        ran = [c for c in cases if c.family == family and c.ok]
        absent = [c for c in cases if c.family == family and not c.ok]
        note = ("; not shown: " + ", ".join(f"{c.method} ({c.status})" for c in absent)) if absent else ""
        T = next((c.T_s for c in ran), math.nan)

        # ||e|| and ||de|| on a log scale, every method on one axis
        fig = Figure(figsize=(10.0, 6.4), dpi=110, layout="constrained")
        ax1, ax2 = fig.subplots(2, 1, sharex=True)
        for ax, key, lab in ((ax1, "e_norm_deg", "||e|| [deg]"), (ax2, "de_norm_deg_s", "||de|| [deg/s]")):
            ys = []
            for i, c in enumerate(ran):
                s = c.series
                name = c.label if family == "iiwa" else c.method
                y = np.maximum(np.asarray(s[key], dtype=float), 1e-12)
                ys.append(y)
                ls = "--" if family == "fr3" and i % 2 else "-"  # the FR3 h = 1 / 2 ms pairs overlap
                ax.plot(s["t"], y, lw=0.8, ls=ls, color=_COLORS[i % len(_COLORS)], label=name)
            if ys:  # the floor: what the runs spend time at, not the single sample at t = 0
                allv = np.concatenate(ys)
                ax.set_ylim(bottom=0.5 * float(np.percentile(allv, 0.5)))
            ax.set_yscale("log")
            ax.set_ylabel(lab)
            ax.grid(True, which="both", alpha=0.3)
            if math.isfinite(T):
                ax.axvline(T, ls=":", color="black", lw=1.0)
        ax1.plot([], [], ls=":", color="black", label=f"T = {T:g} s")
        fig.legend(*ax1.get_legend_handles_labels(), loc="outside lower center", ncols=2, fontsize="small")
        ax2.set_xlabel("t [s]")
        fig.suptitle(f"{title}: tracking error norms{note}", fontsize="medium")
        p = out / f"{family}_error_norms.png"
        FigureCanvasAgg(fig).print_png(str(p))
        paths.append(p)

        # event raster (the whole run, and a zoom after T), IET against t, IET histogram
        fig = Figure(figsize=(12.0, 7.6), dpi=100, layout="constrained")
        (ax1, ax1z), (ax3, ax2) = fig.subplots(2, 2, gridspec_kw={"width_ratios": [1.6, 1.0]})
        names = [c.method for c in ran]
        colors = [_COLORS[i % len(_COLORS)] for i in range(len(ran))]
        evs = [np.asarray(c.series["event_t"], dtype=float) for c in ran]
        end = max((c.duration_s for c in ran), default=0.0)
        h_max = max((c.h_s for c in ran), default=0.0)
        win = 200 * h_max  # 200 monitoring periods: the ticks stay apart
        z0 = T if math.isfinite(T) and T + win <= end else max(0.0, end - win)
        for ax, lo, hi, sub in (
            (ax1, 0.0, end, "event raster, whole run"),
            (ax1z, z0, z0 + win, f"zoom: {1e3 * win:g} ms from t = {z0:g} s"),
        ):
            ax.eventplot(
                [x[(x >= lo) & (x <= hi)] for x in evs],
                lineoffsets=list(range(len(ran))),
                linelengths=0.8,
                linewidths=0.4 if ax is ax1 else 0.9,
                colors=colors,
            )
            ax.set_yticks(list(range(len(ran))), names if ax is ax1 else [""] * len(ran))
            ax.set_ylim(len(ran) - 0.4, -0.6)
            ax.set_xlim(lo, hi)
            ax.set_title(sub, fontsize="small")
            ax.set_xlabel("t [s] (an event: a tick)")
        if math.isfinite(T):
            ax1.axvline(T, ls=":", color="black", lw=1.0)
        iets = [np.diff(x) for x in evs]
        for i, (x, dx) in enumerate(zip(evs, iets)):
            if dx.size:
                ax3.plot(x[1:], dx * 1e3, ".", ms=1.5, color=colors[i], label=names[i])
        ax3.set_yscale("log")
        ax3.set_xlabel("t_k [s]")
        ax3.set_ylabel("inter-event time t_k - t_(k-1) [ms]")
        ax3.grid(True, which="both", alpha=0.3)
        ax3.set_title("inter-event times against time", fontsize="small")
        if math.isfinite(T):
            ax3.axvline(T, ls=":", color="black", lw=1.0)
        pos = np.concatenate([x[x > 0] for x in iets]) if iets else np.zeros(0)
        if pos.size:
            lo, hi = pos.min() * 1e3, pos.max() * 1e3
            bins = np.geomspace(lo * 0.9, hi * 1.1, 60) if hi > lo * 1.05 else np.array([lo * 0.9, lo * 1.1])
            for i, (c, x) in enumerate(zip(ran, iets)):
                if x.size:
                    ax2.hist(
                        x * 1e3,
                        bins=bins,
                        histtype="step",
                        lw=1.2,
                        color=colors[i],
                        label=f"{c.method}: {x.size} IETs, min {1e3 * x.min():.3g} ms",
                    )
            ax2.set_xscale("log")
            ax2.set_yscale("log")
            ax2.legend(fontsize="x-small")
        ax2.set_xlabel("inter-event time [ms]")
        ax2.set_ylabel("count")
        ax2.grid(True, which="both", alpha=0.3)
        ax2.set_title("inter-event-time histogram", fontsize="small")
        hs = ", ".join(sorted({f"{1e3 * c.h_s:g}" for c in ran}))
        fig.suptitle(f"{title}: events (monitoring period h = {hs} ms; T = {T:g} s dotted){note}", fontsize="medium")
        p = out / f"{family}_events.png"
        FigureCanvasAgg(fig).print_png(str(p))
        paths.append(p)
    return paths
