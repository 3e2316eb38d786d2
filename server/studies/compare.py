"""A against B: the metrics of two runs side by side, with the differences (``GET /api/compare``, ``petc compare``).

:func:`compare_metrics` is pure: two metrics dicts of
``controller.metrics.summarize`` (as the live session or :func:`metrics_of`
gives them) in, one row per metric out: A's value, B's value, B - A and the
relative change (B - A) / |A| in %, and after the largest steady-state RMSE
of q one row per joint (``rmse_q_deg_j1``, ...). The live API, the runs panel
and the CLI share it, so the three tables agree; :func:`settings_diff` is
which settings differ between the two, shared the same way, and
:func:`format_row` the text of a row's four numbers.

Offline, :func:`load_compare_run` reads a record (``server.engine.record.load_run``)
and computes its metrics with the parameters in force at each instant
(``server.engine.record_check.params_by_instant``); :func:`write_outputs`
writes ``compare.md``, ``compare.csv`` and the figures (PNG, matplotlib's Agg
canvas): ||e|| and ||u|| over time with the events of A and B, and the
inter-event time histogram.
"""

from __future__ import annotations

import csv
import math
import os
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.metrics import summarize
from server.engine.record import LoadedRun, load_run
from server.engine.record_check import RecordMismatch, params_by_instant
from server.schema import PresetError
from server.schema.paths import leaf_values, split_path

__all__ = [
    "METRICS",
    "CompareError",
    "CompareRun",
    "compare_metrics",
    "format_row",
    "format_table",
    "format_markdown",
    "write_csv",
    "settings_diff",
    "format_diff",
    "load_compare_run",
    "metrics_of",
    "write_outputs",
    "A_COLOUR",
    "B_COLOUR",
    "diff_title",
    "figure_norms",
]


def _max(key: str) -> Callable[[Mapping[str, Any]], Any]:
    def get(m: Mapping[str, Any]) -> Any:
        vals = [v for v in (m.get(key) or []) if isinstance(v, (int, float)) and math.isfinite(v)]
        return max(vals) if vals else None

    return get


def _key(*path: str) -> Callable[[Mapping[str, Any]], Any]:
    def get(m: Mapping[str, Any]) -> Any:
        v: Any = m
        for p in path:
            if not isinstance(v, Mapping):
                return None
            v = v.get(p)
        return v

    return get


def _ms(key: str) -> Callable[[Mapping[str, Any]], Any]:
    def get(m: Mapping[str, Any]) -> Any:
        v = m.get(key)
        return 1e3 * v if isinstance(v, (int, float)) else None

    return get


METRICS: tuple[tuple[str, str, str, Callable[[Mapping[str, Any]], Any]], ...] = (
    ("transmission_pct", "transmission", "%", _key("transmission_pct")),
    ("events", "events", "", _key("events")),
    ("samples", "base samples", "", _key("samples")),
    ("iet_mean_ms", "mean inter-event time", "ms", _ms("iet_mean_s")),
    ("iet_min_ms", "min inter-event time", "ms", _ms("iet_min_s")),
    ("iet_max_ms", "max inter-event time", "ms", _ms("iet_max_s")),
    ("rmse_q_deg_max", "max steady-state RMSE of q", "deg", _max("rmse_q_deg")),
    ("rmse_dq_deg_s_max", "max steady-state RMSE of dq", "deg/s", _max("rmse_dq_deg_s")),
    ("barrier_breaches", "barrier breaches (||xi|| >= omega)", "", _key("barrier_breaches")),
    ("max_xi_over_omega", "max ||xi|| / omega", "", _key("max_xi_over_omega")),
    ("violations_q", "position limit violations", "samples", _key("violations", "q")),
    ("violations_dq", "velocity limit violations", "samples", _key("violations", "dq")),
    ("violations_u", "torque limit violations", "samples", _key("violations", "u")),
    ("saturated_instants", "saturated instants", "", _key("saturated_instants", "count")),
    ("settle_s", "settling time (||e|| < 1 deg)", "s", _key("settle_s")),
)
"""(key, label, unit, how to read it from a metrics dict), in the table's order."""


def _num(v: Any) -> float | int | None:
    """A finite number as it is (counts stay whole), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    if isinstance(v, (int, np.integer)):
        return int(v)
    return float(v) if math.isfinite(v) else None


def _row(key: str, label: str, unit: str, va: Any, vb: Any) -> dict[str, Any]:
    va, vb = _num(va), _num(vb)
    diff = vb - va if va is not None and vb is not None else None
    rel = 100.0 * diff / abs(va) if diff is not None and va not in (None, 0.0) else None
    return {"metric": key, "label": label, "unit": unit, "a": va, "b": vb, "diff": diff, "rel_pct": rel}


def _joint(values: Any, i: int) -> Any:
    return values[i] if isinstance(values, Sequence) and not isinstance(values, str) and i < len(values) else None


def compare_metrics(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per :data:`METRICS` entry: ``metric``, ``label``, ``unit``, ``a``, ``b``, ``diff`` (B - A), ``rel_pct``.

    After ``rmse_q_deg_max``, one row per joint of either run: ``rmse_q_deg_j1``, ... (its steady-state
    RMSE of q). ``rel_pct`` is 100 (B - A) / |A|; None when A is 0 or a value is missing
    (a run without steady state has no RMSE; one without two events no IET).
    """
    rows = []
    for key, label, unit, get in METRICS:
        rows.append(_row(key, label, unit, get(a), get(b)))
        if key == "rmse_q_deg_max":
            ra, rb = a.get("rmse_q_deg") or [], b.get("rmse_q_deg") or []
            for i in range(max(len(ra), len(rb))):
                rows.append(_row(f"rmse_q_deg_j{i + 1}", f"RMSE of q, J{i + 1}", "deg", _joint(ra, i), _joint(rb, i)))
    return rows


def _fmt(v: float | int | None, signed: bool = False) -> str:
    if v is None:
        return "-"
    if float(v).is_integer() and abs(v) < 1e12:
        return f"{int(v):+d}" if signed else f"{int(v)}"
    return f"{v:+.3g}" if signed else f"{v:.4g}"


def _rel(v: float | None) -> str:
    return "-" if v is None else f"{v:+.1f} %"


def format_row(r: Mapping[str, Any]) -> tuple[str, str, str, str]:
    """A row's A, B, B - A and change as the tables print them (``-``: no value)."""
    return _fmt(r["a"]), _fmt(r["b"]), _fmt(r["diff"], True), _rel(r["rel_pct"])


def format_table(rows: Sequence[Mapping[str, Any]], a_name: str = "A", b_name: str = "B") -> str:
    """The table as plain text (what ``petc compare`` prints)."""
    head = ("metric", a_name, b_name, "B - A", "change")
    body = [(f"{r['label']}" + (f" [{r['unit']}]" if r["unit"] else ""), *format_row(r)) for r in rows]
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(5)]
    lines = [
        "  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(line)) for line in [head, *body]
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def format_markdown(rows: Sequence[Mapping[str, Any]], a_name: str = "A", b_name: str = "B") -> str:
    """The table as Markdown (``compare.md``, the runs panel)."""
    out = [f"| metric | A: {a_name} | B: {b_name} | B - A | change |", "|---|---:|---:|---:|---:|"]
    for r in rows:
        label = r["label"].replace("|", "\\|") + (f" [{r['unit']}]" if r["unit"] else "")
        out.append("| " + " | ".join((label, *format_row(r))) + " |")
    return "\n".join(out)


def write_csv(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike[str]) -> Path:
    """The table as CSV: ``metric, label, unit, a, b, diff, rel_pct`` (empty cell: no value)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = ("metric", "label", "unit", "a", "b", "diff", "rel_pct")
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r[c] is None else (repr(r[c]) if isinstance(r[c], float) else r[c]) for c in cols])
    return path


# -- offline: two record files ------------------------------------------------------------


class CompareError(ValueError):
    """A record file that cannot be compared (missing, not a run record, inconsistent)."""


@dataclass
class CompareRun:
    """One side of an offline comparison: its file, record and metrics."""

    path: Path
    run: LoadedRun
    metrics: dict[str, Any]

    @property
    def name(self) -> str:
        return f"{self.run.params.get('name', '?')} ({self.path.name})"


def metrics_of(run: LoadedRun) -> dict[str, Any]:
    """``summarize`` of a loaded record, with the parameters in force at each instant (its retunes)."""
    sets = params_by_instant(run.params, run.param_changes, int(run.arrays["mon_idx"].size))
    return summarize(run.arrays, sets[0][1], changes=sets[1:])


_NOT_SETTINGS = ("name", "description", "paper")  # labels and the paper's published figures, not settings


def settings_diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
    """(dotted path, A's value, B's value) of every setting that differs between two resolved presets (at the start)."""
    la, lb = leaf_values(a), leaf_values(b)
    out = []
    for p in sorted(la.keys() | lb.keys()):
        if split_path(p)[0] in _NOT_SETTINGS:
            continue
        va, vb = la.get(p), lb.get(p)
        if va != vb:
            out.append((p, va, vb))
    return out


def format_diff(diff: Sequence[tuple[str, Any, Any]], limit: int = 8) -> str:
    """One line: ``trigger.alpha: 0.05 -> 0.1; ...`` (``same settings`` when none differ)."""
    if not diff:
        return "same settings"
    items = [f"{p}: {va} -> {vb}" for p, va, vb in diff[:limit]]
    more = f"; +{len(diff) - limit} more" if len(diff) > limit else ""
    return "; ".join(items) + more


_NEEDED = ("t", "q", "dq", "q_ref", "dq_ref", "u", "mon_idx", "u_c", "event", "xi")


def load_compare_run(path: str | os.PathLike[str]) -> CompareRun:
    """Read a record (``petc simulate --out`` or ``GET /api/run.npz``) and compute its metrics.

    Raises:
        CompareError: naming the file and what is wrong with it.
    """
    p = Path(path)
    if not p.is_file():
        raise CompareError(f"{p}: no such file (give a record written by petc simulate --out or GET /api/run.npz)")
    try:
        run = load_run(p)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
        raise CompareError(f"{p}: not a run record (.npz with params): {type(e).__name__}: {e}") from None
    missing = [k for k in _NEEDED if k not in run.arrays]
    if missing:
        raise CompareError(f"{p}: not a run record: missing arrays {', '.join(missing)}")
    if run.arrays["t"].size == 0:
        raise CompareError(f"{p}: the record has no samples")
    try:
        m = metrics_of(run)
    except (PresetError, RecordMismatch, ValueError, KeyError, IndexError) as e:
        raise CompareError(f"{p}: the record's parameters do not fit its arrays: {str(e).splitlines()[0]}") from None
    return CompareRun(p, run, m)


def _events_t(run: LoadedRun) -> np.ndarray:
    a = run.arrays
    return a["t"][a["mon_idx"][a["event"].astype(bool)]]


A_COLOUR, B_COLOUR = "#aa3ce6", "#d9480f"
"""A and B in the figures: A violet as on the dashboard (its ghost arm, its traces: ``ui._plots.A_COLOR``), B in the
orange of the dashboard's own ||e||."""

TITLE_WIDTH = 100
"""Characters of a figure title's line at most (the figure is 9 in wide): a longer difference wraps."""


def diff_title(diff: Sequence[tuple[str, Any, Any]], limit: int = 3, width: int = TITLE_WIDTH) -> str:
    """The settings B differs in, one per line, each wrapped at ``width`` characters (a K list of 7 joints ran
    off both sides of the figure on one line); past ``limit`` of them, how many more."""
    import textwrap

    if not diff:
        return "B has the same settings as A"
    lines = ["B differs in:"]
    for p, va, vb in diff[:limit]:
        lines += textwrap.wrap(f"{p}: {va} -> {vb}", width=width, subsequent_indent="    ", break_on_hyphens=False)
    if len(diff) > limit:
        lines.append(f"and {len(diff) - limit} more (compare.md lists them)")
    return "\n".join(lines)


def figure_norms(a: CompareRun, b: CompareRun) -> Any:
    """The figure of ``compare_norms.png`` (a matplotlib ``Figure``): ||e|| and ||u|| of A and B, their events."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 6.4), dpi=120, layout="constrained")
    ax_e, ax_u = fig.subplots(2, 1, sharex=True)
    for side, colour in ((a, A_COLOUR), (b, B_COLOUR)):
        arr = side.run.arrays
        t = arr["t"]
        e = np.degrees(np.linalg.norm(arr["q"] - arr["q_ref"], axis=1))
        u = np.linalg.norm(arr["u"], axis=1)
        tag = "A" if side is a else "B"
        ax_e.plot(t, e, color=colour, lw=1.0, label=f"{tag}: {side.name}")
        ax_u.plot(t, u, color=colour, lw=0.8, label=f"{tag}: ||u||")
        tev = _events_t(side.run)
        # The events as a rug under each curve: A's lower, B's upper band of the axis.
        y0, y1 = (0.0, 0.04) if side is a else (0.05, 0.09)
        ax_u.vlines(tev, y0, y1, transform=ax_u.get_xaxis_transform(), color=colour, lw=0.4, alpha=0.6)
        ax_u.plot([], [], "|", color=colour, label=f"{tag} events ({tev.size}, {side.metrics['transmission_pct']:.2f} %)")
    ax_e.set_ylabel("||e|| = ||q - q_ref|| [deg]")
    e_all = np.concatenate([np.linalg.norm(x.run.arrays["q"] - x.run.arrays["q_ref"], axis=1) for x in (a, b)])
    pos = e_all[e_all > 0]
    if pos.size and pos.max() > 30 * pos.min():  # the error falls by decades: a log axis
        ax_e.set_yscale("log")
    ax_e.grid(True, alpha=0.3)
    ax_e.legend(loc="upper right", fontsize="small")
    ax_u.set_ylabel("||u|| [N m]")
    ax_u.set_xlabel("t [s]")
    ax_u.grid(True, alpha=0.3)
    ax_u.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncols=4, fontsize="small", frameon=False)
    fig.suptitle(
        "A against B: tracking error and applied torque, events as ticks at the bottom\n"
        + diff_title(settings_diff(a.run.params, b.run.params)),
        fontsize="medium",
    )
    return fig


def _figure_norms(a: CompareRun, b: CompareRun, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure_norms(a, b)).print_png(str(path))
    return path


def _figure_iet(a: CompareRun, b: CompareRun, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 4.4), dpi=120, layout="constrained")
    ax = fig.subplots()
    iets, hs = [], []
    for side in (a, b):
        arr = side.run.arrays
        dt = float(side.run.params["simulation"]["dt"])
        hs.append(float(side.run.params["trigger"].get("h") or dt) * 1e3)
        iets.append(np.diff(arr["mon_idx"][arr["event"].astype(bool)]) * dt * 1e3)
    allv = np.concatenate(iets)
    if allv.size:
        # Inter-event times are whole multiples of h: bins of whole multiples, at most 60 of them.
        step = min(hs) * max(1, math.ceil(allv.max() / min(hs) / 60))
        bins = np.arange(0.5 * step, allv.max() + step, step)
        for side, colour, x, kind in ((a, A_COLOUR, iets[0], "stepfilled"), (b, B_COLOUR, iets[1], "step")):
            tag = "A" if side is a else "B"
            mean = f", mean {x.mean():.3g} ms" if x.size else ""
            ax.hist(
                x,
                bins=bins,
                color=colour,
                alpha=0.45 if kind == "stepfilled" else 1.0,
                histtype=kind,
                lw=1.6,
                label=f"{tag}: {side.name} ({x.size} intervals{mean})",
            )
        for x, colour in ((iets[0], A_COLOUR), (iets[1], B_COLOUR)):
            if x.size:
                ax.axvline(float(x.mean()), color=colour, ls="--", lw=1.0)
        ax.legend(fontsize="small")
    else:
        ax.text(0.5, 0.5, "no two events in either run", transform=ax.transAxes, ha="center", color="grey")
    ax.set_xlabel("inter-event time [ms]")
    ax.set_ylabel("intervals")
    ax.grid(True, alpha=0.3)
    ax.set_title("Inter-event times of A and B (dashed: the means)", fontsize="medium")
    FigureCanvasAgg(fig).print_png(str(path))
    return path


def write_outputs(a: CompareRun, b: CompareRun, rows: Sequence[Mapping[str, Any]], out: str | os.PathLike[str]) -> list[Path]:
    """``compare.md``, ``compare.csv``, ``compare_norms.png`` and ``compare_iet.png`` in ``out``; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = out / "compare.md"
    md.write_text(
        f"# A against B\n\n- A: `{a.path.name}` ({a.run.params.get('name', '?')})\n"
        f"- B: `{b.path.name}` ({b.run.params.get('name', '?')})\n"
        f"- settings that differ (A -> B): {format_diff(settings_diff(a.run.params, b.run.params), limit=50)}\n\n"
        f"{format_markdown(rows, a.path.name, b.path.name)}\n\n"
        "B - A and the change (B - A) / |A| per metric; `-`: no value (no steady state, or fewer than two events).\n\n"
        "![||e|| and ||u|| with events](compare_norms.png)\n\n![inter-event times](compare_iet.png)\n"
    )
    paths = [md, write_csv(rows, out / "compare.csv")]
    paths.append(_figure_norms(a, b, out / "compare_norms.png"))
    paths.append(_figure_iet(a, b, out / "compare_iet.png"))
    return paths
