"""Sweep the monitoring period h of a preset (the experiment of Remark rem:PETC).

The paper's Remark rem:PETC: the monitoring period h sets how often the
trigger (eq:petc_mechanism) is checked, so it bounds the control update
frequency (at most one event per instant: transmission <= 100 dt / h %) and,
past the admissible bound h* of Prop. thm:petc_upper_bound_h, degrades the
tracking through a larger actuation error u_e. :func:`sweep_h` runs one
closed-loop simulation per h, everything else as in the preset (trigger.mode
included), in parallel worker processes, and :func:`write_csv` and
:func:`plot` report transmission and steady-state RMSE against h.

    result = sweep_h("iiwa14_paper", parse_h("0.1e-3:2e-3:6", dt=1e-4), duration=2.0)
    write_csv(result, "out/sweep_h_iiwa14_paper.csv")
    plot(result, "out/sweep_h_iiwa14_paper.png")

The command line is ``petc sweep-h`` (server/cli/study_commands.py).
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.schema.units import as_float
from server.studies._pool import mp_context

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "COLUMNS",
    "MAX_VALUES",
    "SweepError",
    "SweepResult",
    "parse_h",
    "sweep_h",
    "write_csv",
    "plot",
    "figure",
    "violated",
    "VIOLATED_LABEL",
    "format_sweep_table",
]

#: At most this many h values per sweep (``--h A:B:N`` with 1 <= N <= MAX_VALUES).
MAX_VALUES = 200

#: The CSV's columns, in order; ``error`` is empty unless that run failed
#: (e.g. the physics diverged at a large h), when the metrics are nan.
COLUMNS = (
    "h_s",
    "transmission_pct",
    "events",
    "iet_min_s",
    "iet_mean_s",
    "rmse_q_deg_max",
    "rmse_dq_deg_s_max",
    "barrier_breaches",
    "violations_q",
    "violations_dq",
    "violations_u",
    "max_xi_over_omega",
    "error",
)


class SweepError(ValueError):
    """Bad sweep input (the ``--h`` values, the run length); the message names the flag."""


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise SweepError(f"--h: {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise SweepError(f"--h: {what} {text.strip()!r} is not a finite number")
    return v


def parse_h(text: str, dt: float) -> list[float]:
    """The monitoring periods of ``--h``, snapped to the grid of ``dt``, ascending.

    ``A:B:N`` is N values spaced linearly from A to B inclusive (N = 1 gives
    A alone); ``h1,h2,...`` is a list (a single value is a list of one). All in
    seconds. Each value is rounded to the nearest whole multiple k dt, k >= 1
    (a value below dt / 2 runs at dt), and duplicates after rounding are
    dropped, so the result may be shorter than N. Refused, with
    :class:`SweepError`: A <= 0, B < A, N not a whole number in
    [1, MAX_VALUES], a list value <= 0, more than MAX_VALUES values.
    """
    if not (isinstance(dt, (int, float)) and dt > 0):
        raise ValueError(f"dt must be positive, got {dt!r}")
    s = text.strip()
    if not s:
        raise SweepError(f"--h is empty; allowed: A:B:N (N values from A to B s, 1 <= N <= {MAX_VALUES}) or h1,h2,... s")
    if ":" in s:
        parts = s.split(":")
        if len(parts) != 3:
            raise SweepError(f"--h {s!r}: a range is A:B:N (N values from A to B s inclusive, linear), e.g. 0.1e-3:5e-3:12")
        a, b = _number(parts[0], "A"), _number(parts[1], "B")
        try:
            n = int(parts[2])
        except ValueError:
            raise SweepError(
                f"--h {s!r}: N = {parts[2].strip()!r} is not a whole number; allowed: 1 <= N <= {MAX_VALUES}"
            ) from None
        if a <= 0:
            raise SweepError(f"--h {s!r}: A = {a:g} s must be > 0; allowed: 0 < A <= B")
        if b < a:
            raise SweepError(f"--h {s!r}: B = {b:g} s is below A = {a:g} s; allowed: 0 < A <= B")
        if not 1 <= n <= MAX_VALUES:
            raise SweepError(f"--h {s!r}: N = {n} is outside the allowed range 1 <= N <= {MAX_VALUES}")
        raw = [a] if n == 1 else [a + (b - a) * i / (n - 1) for i in range(n)]
    else:
        items = [x for x in s.split(",")]
        if any(not x.strip() for x in items):
            raise SweepError(f"--h {s!r}: an empty item in the list; allowed: h1,h2,... s, each > 0")
        if len(items) > MAX_VALUES:
            raise SweepError(f"--h: {len(items)} values; allowed: at most {MAX_VALUES}")
        raw = [_number(x, "value") for x in items]
        for v in raw:
            if v <= 0:
                raise SweepError(f"--h {s!r}: {v:g} s must be > 0; allowed: h1,h2,... s, each > 0")
    ks = sorted({max(1, int(round(v / dt))) for v in raw})
    # round(.., 12): 3 * 1e-4 is 0.00030000000000000003; the grid check allows 1e-6 relative.
    return [round(k * dt, 12) for k in ks]


@dataclass
class SweepResult:
    """A finished sweep.

    Attributes:
        preset: The preset's name (``preset.name``).
        rows: One dict per h, ascending, with the keys of :data:`COLUMNS`
            (nan where a metric is undefined, e.g. RMSE before T).
        dt: simulation.dt [s]. duration: simulated time per run [s].
        T: the prescribed time [s] (the RMSE is over t >= T).
        mode: trigger.mode of the preset.
        h_star: Prop. thm:petc_upper_bound_h's bound [s], or None if unknown.
        overrides: the ``--set`` overrides applied to every run.
        jobs: worker processes used. wall_s: wall time of the sweep [s].
    """

    preset: str
    rows: list[dict[str, Any]]
    dt: float
    duration: float
    T: float
    mode: str
    h_star: float | None = None
    overrides: tuple[str, ...] = ()
    jobs: int = 1
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def hs(self) -> list[float]:
        return [r["h_s"] for r in self.rows]


def _max(values: Sequence[float]) -> float:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return max(finite) if finite else math.nan


def _row(h: float, m: dict[str, Any] | None, error: str = "") -> dict[str, Any]:
    if m is None:
        row = {k: math.nan for k in COLUMNS}
        row.update(h_s=h, error=error)
        return row
    return {
        "h_s": h,
        "transmission_pct": float(m["transmission_pct"]),
        "events": int(m["events"]),
        "iet_min_s": as_float(m["iet_min_s"]),
        "iet_mean_s": as_float(m["iet_mean_s"]),
        "rmse_q_deg_max": _max(m["rmse_q_deg"]),
        "rmse_dq_deg_s_max": _max(m["rmse_dq_deg_s"]),
        "barrier_breaches": int(m["barrier_breaches"]),
        "violations_q": int(m["violations"]["q"]),
        "violations_dq": int(m["violations"]["dq"]),
        "violations_u": int(m["violations"]["u"]),
        "max_xi_over_omega": as_float(m["max_xi_over_omega"]),
        "error": error,
    }


def _run_one(preset_name: str, overrides: tuple[str, ...], h: float, duration: float | None) -> dict[str, Any]:
    """One run of the sweep (in a worker process): its CSV row."""
    from server.engine.simulation import SimulationError, simulate
    from server.schema import load_preset

    preset = load_preset(preset_name, list(overrides) + [f"trigger.h={h!r}"])
    try:
        m = simulate(preset, duration=duration).metrics
    except SimulationError as e:
        return _row(h, None, str(e))
    return _row(h, m)


def sweep_h(
    preset_name: str,
    hs: Sequence[float],
    *,
    overrides: Sequence[str] = (),
    duration: float | None = None,
    jobs: int | None = None,
    progress: Callable[[float], None] | None = None,
    h_star: float | None = None,
) -> SweepResult:
    """Run ``preset_name`` (a shipped name or a YAML path) once per h in ``hs``.

    Each run is ``simulate(load_preset(preset_name, overrides + [f"trigger.h={h}"]),
    duration=duration)``; every h must be a whole multiple of simulation.dt
    (see :func:`parse_h`) no longer than the run. ``jobs`` worker processes
    (default ``os.cpu_count()``; 1 runs in this process) share the runs;
    ``progress(fraction)`` is called as runs finish. A run whose physics
    diverges gives a row of nan with its ``error``; a bad preset or override
    raises :class:`server.schema.PresetError` before anything runs.
    ``h_star`` is stored on the result for :func:`plot`.
    """
    from server.schema import load_preset

    overrides = tuple(overrides)
    hs = sorted({float(h) for h in hs})
    if not hs:
        raise SweepError("--h: no values to run")
    if jobs is not None and jobs < 1:
        raise SweepError(f"--jobs {jobs}: allowed: a whole number >= 1")
    base = load_preset(preset_name, overrides)
    run_s = float(duration) if duration is not None else float(base.simulation.duration)
    for h in hs:  # refuse every bad h before starting a worker
        load_preset(preset_name, list(overrides) + [f"trigger.h={h!r}"])
        if h > run_s:
            raise SweepError(
                f"--h: h = {h:g} s is longer than the run ({run_s:g} s); allowed: {base.simulation.dt:g} .. {run_s:g} s"
            )
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(hs)))

    t0 = time.perf_counter()
    rows: dict[float, dict[str, Any]] = {}
    if n_jobs == 1:
        for i, h in enumerate(hs):
            rows[h] = _run_one(preset_name, overrides, h, duration)
            if progress is not None:
                progress((i + 1) / len(hs))
    else:
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp_context()) as pool:
            # the longest runs (small h: most events) first, so the tail is short
            futures = {pool.submit(_run_one, preset_name, overrides, h, duration): h for h in hs}
            pending = set(futures)
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        rows[futures[fut]] = fut.result()
                    if progress is not None:
                        progress(len(rows) / len(hs))
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    return SweepResult(
        preset=base.name,
        rows=[rows[h] for h in hs],
        dt=float(base.simulation.dt),
        duration=run_s,
        T=float(base.controller.T),
        mode=str(base.trigger.mode),
        h_star=h_star,
        overrides=overrides,
        jobs=n_jobs,
        wall_s=time.perf_counter() - t0,
    )


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def write_csv(result: SweepResult, path: str | os.PathLike[str]) -> Path:
    """Write one row per h with :data:`COLUMNS` (nan where undefined); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for row in result.rows:
            w.writerow([_csv_value(row[k]) for k in COLUMNS])
    return path


H_STAR_LABEL = "h* (Prop. thm:petc_upper_bound_h)"


VIOLATED_LABEL = "limits violated (q, dq or u; counts in the CSV)"
"""The legend entry of the red markers at the h whose run left a limit (:func:`figure`)."""


def violated(result: SweepResult) -> list[dict[str, Any]]:
    """The rows (runs that finished) whose run violated a limit: q, dq or u outside its box at least once."""
    return [
        r for r in result.rows if not r["error"] and (r["violations_q"] > 0 or r["violations_dq"] > 0 or r["violations_u"] > 0)
    ]


def plot(result: SweepResult, path: str | os.PathLike[str]) -> Path:
    """The figure of :func:`figure`, as a PNG at ``path`` (its folder made if needed)."""
    # The Agg canvas on a bare Figure: no pyplot, no global backend, no display.
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure(result)).print_png(str(path))
    return path


def figure(result: SweepResult) -> Figure:
    """Transmission % (top) and steady-state RMSE (bottom) against h [ms].

    The top panel also draws the one-event-per-instant ceiling 100 dt / h;
    the bottom one max_i RMSE of q_i [deg] (left axis) and of dq_i [deg/s]
    (right axis) over t >= T, on a log scale when they span decades. h* is
    a vertical dashed line when known; a failed run a thin black line; every
    h whose run violated a limit (:func:`violated`) a red cross on both
    panels, with the legend entry :data:`VIOLATED_LABEL`.
    """
    from matplotlib.figure import Figure

    h_ms = [1e3 * r["h_s"] for r in result.rows]
    tx = [r["transmission_pct"] for r in result.rows]
    rq = [r["rmse_q_deg_max"] for r in result.rows]
    rdq = [r["rmse_dq_deg_s_max"] for r in result.rows]
    failed = [1e3 * r["h_s"] for r in result.rows if r["error"]]

    fig = Figure(figsize=(8.0, 6.4), dpi=130, layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(h_ms, tx, "o-", color="tab:blue", label="transmission")
    if result.mode == "petc" or result.mode == "time":
        lo, hi = min(h_ms), max(h_ms)
        grid = [lo + (hi - lo) * i / 200 for i in range(201)] if hi > lo else [lo]
        ax1.plot(
            grid, [100 * result.dt * 1e3 / g for g in grid], ":", color="grey", label="ceiling 100 dt/h (one event per instant)"
        )
    ax1.set_ylabel("transmission [%]")
    ax1.set_ylim(bottom=0)
    ax1.grid(True, alpha=0.3)

    ax2.plot(h_ms, rq, "s-", color="tab:red", label="max$_i$ RMSE $q_i$ [deg]")
    ax2.set_ylabel("steady-state RMSE of q [deg]", color="tab:red")
    ax2.tick_params(axis="y", colors="tab:red")
    ax2b = ax2.twinx()
    ax2b.plot(h_ms, rdq, "^--", color="tab:green", label="max$_i$ RMSE $\\dot q_i$ [deg/s]")
    ax2b.set_ylabel("steady-state RMSE of dq [deg/s]", color="tab:green")
    ax2b.tick_params(axis="y", colors="tab:green")
    ax2.grid(True, alpha=0.3)
    ax2.set_xlabel("monitoring period h [ms]")
    for ax, ys in ((ax2, rq), (ax2b, rdq)):  # RMSE spans decades between a small and a large h
        pos = [v for v in ys if math.isfinite(v) and v > 0]
        if len(pos) >= 2 and max(pos) > 30 * min(pos):
            ax.set_yscale("log")
    if all(math.isnan(v) for v in rq):
        ax2.text(
            0.5,
            0.5,
            f"no steady state: the runs ({result.duration:g} s) end before T = {result.T:g} s",
            transform=ax2.transAxes,
            ha="center",
            va="center",
            color="grey",
        )
        ax2.set_yticks([])
        ax2b.set_yticks([])
    for ax in (ax1, ax2):
        for x in failed:
            ax.axvline(x, color="black", lw=0.8, alpha=0.5)
    if failed:
        ax1.plot([], [], color="black", lw=0.8, alpha=0.5, label="run failed (see CSV 'error')")
    bad = violated(result)
    if bad:
        xb = [1e3 * r["h_s"] for r in bad]
        mark = {"marker": "X", "s": 70, "color": "red", "edgecolors": "darkred", "linewidths": 0.6, "zorder": 5}
        ax1.scatter(xb, [r["transmission_pct"] for r in bad], label=VIOLATED_LABEL, **mark)
        for ax in (ax1, ax2):  # a pale band too: the crosses on the RMSE panel can sit under its lines
            for x in xb:
                ax.axvline(x, color="red", lw=7, alpha=0.12, zorder=0)
        yq = [r["rmse_q_deg_max"] for r in bad]
        if any(math.isfinite(v) for v in yq):
            ax2.scatter(xb, yq, label=VIOLATED_LABEL, **mark)
        else:  # no steady state: mark the h on the axis itself
            ax2.scatter(xb, [0.02] * len(xb), transform=ax2.get_xaxis_transform(), label=VIOLATED_LABEL, **mark)
    if result.h_star is not None and math.isfinite(result.h_star):
        xs = 1e3 * result.h_star
        for ax in (ax1, ax2):
            ax.axvline(xs, ls="--", color="tab:purple", lw=1.4, label=H_STAR_LABEL if ax is ax1 else None)
    ax1.legend(loc="upper right", fontsize="small")
    lines = ax2.get_legend_handles_labels()
    lines_b = ax2b.get_legend_handles_labels()
    if not all(math.isnan(v) for v in rq):
        ax2.legend(lines[0] + lines_b[0], lines[1] + lines_b[1], loc="upper left", fontsize="small")
    sets = f", {', '.join(result.overrides)}" if result.overrides else ""
    fig.suptitle(
        f"{result.preset}: transmission and tracking against h\n"
        f"trigger.mode = {result.mode}, dt = {1e3 * result.dt:g} ms, {result.duration:g} s per run, "
        f"RMSE over t >= T = {result.T:g} s{sets}",
        fontsize="medium",
    )
    return fig


def _cell(v: Any, spec: str, width: int = 8) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "-".rjust(width)
    return format(v, spec)


def format_sweep_table(result: SweepResult) -> str:
    """The short table ``petc sweep-h`` prints: one line per h."""
    head = (
        f"{'h [ms]':>8} {'tx [%]':>8} {'events':>7} {'iet min':>8} {'iet mean':>8} "
        f"{'rmse q':>8} {'rmse dq':>8} {'breach':>6} {'viol q/dq/u':>14} {'xi/omega':>8}"
    )
    units = f"{'':>8} {'':>8} {'':>7} {'[ms]':>8} {'[ms]':>8} {'[deg]':>8} {'[deg/s]':>8} {'':>6} {'':>14} {'':>8}"
    out = [head, units]
    for r in result.rows:
        if r["error"]:
            out.append(f"{1e3 * r['h_s']:8.3g}  failed: {r['error']}")
            continue
        viol = f"{r['violations_q']}/{r['violations_dq']}/{r['violations_u']}"
        out.append(
            f"{1e3 * r['h_s']:8.3g} {_cell(r['transmission_pct'], '8.2f')} {r['events']:7d} "
            f"{_cell(1e3 * r['iet_min_s'], '8.3g')} {_cell(1e3 * r['iet_mean_s'], '8.3g')} "
            f"{_cell(r['rmse_q_deg_max'], '8.3g')} {_cell(r['rmse_dq_deg_s_max'], '8.3g')} "
            f"{r['barrier_breaches']:6d} {viol:>14} {_cell(r['max_xi_over_omega'], '8.3f')}"
        )
    return "\n".join(out)
