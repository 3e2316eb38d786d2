"""``petc reproduce``: the paper's tables and figures rebuilt, its claims checked.

One command runs, in parallel worker processes, the iiwa comparison
(``docs/paper-map.md`` §6A: the proposed law ``iiwa14_paper`` against the re-implemented
baselines ``iiwa14_chen2023`` and ``iiwa14_wang2022``) and the four FR3 cases
(§6B: ``fr3_paper_h1``, ``fr3_paper_h2``, ``fr3_paper_h1_payload``,
``fr3_paper_h2_payload``), each as ``simulate(load_preset(name),
duration=...)``, and writes into one folder:

- ``report.md``: per method the steady-state RMSE per joint (deg, deg/s),
  the transmission % and the mean / min / max inter-event time, each with
  the paper's figure beside ours, a sentence on every difference of more than
  a factor 2 (pointing to ``docs/paper-map.md`` §7 where it explains it), the FR3
  tables likewise, and the paper's four claims checked one by one
  (:func:`check_claims`);
- ``iiwa_comparison.csv`` (:data:`IIWA_COLUMNS`, one row per method that
  ran) and ``fr3_cases.csv`` (:data:`FR3_COLUMNS`);
- ``<preset>.npz``: the run record of every run (``server.engine.record``);
- ``<preset>_states.png``: q, dq and u against time per joint, with the
  limits and T marked; ``iiwa_error_norms.png`` and ``fr3_error_norms.png``:
  ||e|| and ||de|| on a log scale, every method on one axis;
  ``iiwa_events.png`` and ``fr3_events.png``: the event raster and the
  inter-event-time histogram.

    result = reproduce("out/reproduce", quick=True)
    print(result.files, [c.line() for c in result.claims])

A preset that is not shipped (``load_preset`` raises "unknown preset") is
skipped and reported as not available; a run that fails is reported with
its error. Nothing is tuned: every run is the preset as shipped.
The command line is ``petc reproduce`` (server/cli.py).
"""

from __future__ import annotations

import csv
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from server.schema.units import as_float, fmt, fmt_list, fmt_ms, is_finite

__all__ = [
    "IIWA_CASES",
    "FR3_CASES",
    "QUICK_DURATION_S",
    "IIWA_COLUMNS",
    "FR3_COLUMNS",
    "Case",
    "Claim",
    "CLAIM_STATEMENTS",
    "ReproduceResult",
    "reproduce",
    "check_claims",
    "differences",
    "write_csvs",
    "write_report",
]

#: What each of the paper's four claims states, in a few words (the claim's ``text`` has the details).
CLAIM_STATEMENTS: dict[int, str] = {
    1: "the proposed law has a lower steady-state RMSE than both baselines, q and dq, per joint and overall",
    2: "the proposed law transmits less (lower transmission %) than both baselines",
    3: "no constraint violation (q, dq, u) for any method, iiwa and FR3",
    4: "MIET = h: the proposed law's minimum inter-event time equals the monitoring period",
}
#: (method, preset, baseline module in ``controller.baselines`` or None) of the iiwa comparison.
IIWA_CASES: tuple[tuple[str, str, str | None], ...] = (
    ("proposed", "iiwa14_paper", None),
    ("chen2023", "iiwa14_chen2023", "chen2023"),
    ("wang2022", "iiwa14_wang2022", "wang2022"),
)
#: The FR3 cases (paper-map §6B), all with the proposed law.
FR3_CASES: tuple[str, ...] = ("fr3_paper_h1", "fr3_paper_h2", "fr3_paper_h1_payload", "fr3_paper_h2_payload")
#: [s] Run length of ``--quick`` per family (T = 4 s: both leave a steady-state window).
QUICK_DURATION_S = {"iiwa": 5.0, "fr3": 6.0}
#: Rate [Hz] of the time series the workers send back for the figures.
FIGURE_RATE_HZ = 2000.0

N_JOINTS = 7
_METRIC_COLUMNS = (
    "transmission_pct",
    "iet_mean_s",
    "iet_min_s",
    "iet_max_s",
    *(f"rmse_q_deg_{i}" for i in range(1, N_JOINTS + 1)),
    *(f"rmse_dq_deg_s_{i}" for i in range(1, N_JOINTS + 1)),
    "violations",
)
#: Columns of ``iiwa_comparison.csv``, in order (``violations``: q + dq + u violation samples).
IIWA_COLUMNS: tuple[str, ...] = ("method", *_METRIC_COLUMNS)
#: Columns of ``fr3_cases.csv``, in order (``method`` is the preset's name).
FR3_COLUMNS: tuple[str, ...] = ("method", "h_s", "payload_kg", *_METRIC_COLUMNS)

PROPOSED_LABEL = "proposed (the paper's law)"
OK, NOT_AVAILABLE, FAILED = "ok", "not available", "failed"
TRUE, FALSE, NOT_CHECKED = "true", "false", "not checked"


@dataclass
class Case:
    """One run of the reproduction and what came of it.

    Attributes:
        method: ``proposed`` / ``chen2023`` / ``wang2022`` for the iiwa, the
            preset's name for an FR3 case.
        preset: The shipped preset's name.
        family: ``iiwa`` or ``fr3``.
        role: ``proposed`` (the paper's law) or ``baseline``.
        label: What tables and figures call it (a baseline's ``LABEL``).
        status: ``ok``, ``not available`` (no such preset) or ``failed``.
        note: Why not ok (the error), else empty.
        duration_s, dt_s, h_s, T_s, payload_kg, noise: the run's grid,
            monitoring period, prescribed time, payload and whether the
            preset has measurement noise.
        paper: ``preset.paper.model_dump()`` or None.
        metrics: ``result.metrics`` (``controller.metrics.summarize`` keys).
        series: Small arrays for the combined figures: ``t``, ``e_norm_deg``,
            ``de_norm_deg_s`` (decimated to about :data:`FIGURE_RATE_HZ`)
            and ``event_t`` (every event time).
        files: Files the run wrote (its npz and its states figure).
        wall_s: Wall time of the run in its worker.
    """

    method: str
    preset: str
    family: str
    role: str
    label: str
    status: str = OK
    note: str = ""
    duration_s: float = math.nan
    dt_s: float = math.nan
    h_s: float = math.nan
    T_s: float = math.nan
    payload_kg: float = 0.0
    noise: bool = False
    paper: dict[str, Any] | None = None
    metrics: dict[str, Any] | None = None
    series: dict[str, np.ndarray] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    wall_s: float = math.nan

    @property
    def ok(self) -> bool:
        return self.status == OK and self.metrics is not None


@dataclass
class Claim:
    """One of the paper's claims: ``verdict`` is ``true``, ``false`` or ``not checked``."""

    number: int
    text: str
    verdict: str
    lines: list[str] = field(default_factory=list)
    why: str = ""

    @property
    def statement(self) -> str:
        """The claim in a few words (:data:`CLAIM_STATEMENTS`; the full :attr:`text` otherwise)."""
        return CLAIM_STATEMENTS.get(self.number, self.text)

    def line(self) -> str:
        """One line for a terminal: the claim's number, what it states, its verdict and, unless true, why.

        ``claim 3 (no constraint violation (q, dq, u) for any method, iiwa and FR3): false; why: wang2022 ...``
        """
        out = f"claim {self.number} ({self.statement}): {self.verdict}"
        return out + (f"; why: {self.why}" if self.why and self.verdict != TRUE else "")


@dataclass
class ReproduceResult:
    """A finished reproduction: the cases (in report order), the claims, the files written."""

    out: Path
    cases: list[Case]
    claims: list[Claim]
    files: list[Path]
    quick: bool
    jobs: int
    wall_s: float

    @property
    def failed(self) -> list[Case]:
        return [c for c in self.cases if c.status == FAILED]


# --------------------------------------------------------------------------
# Small helpers


def _rms(values: Sequence[Any]) -> float:
    """RMS over joints of per-joint RMSEs = the RMSE over every joint and sample."""
    vals = [as_float(v) for v in values]
    if not vals or not all(math.isfinite(v) for v in vals):
        return math.nan
    return math.sqrt(sum(v * v for v in vals) / len(vals))


def _violations(m: Mapping[str, Any]) -> int:
    v = m["violations"]
    return int(v["q"]) + int(v["dq"]) + int(v["u"])


def _baseline_label(module: str) -> str:
    import importlib

    try:
        return str(importlib.import_module(f"controller.baselines.{module}").LABEL)
    except (ImportError, AttributeError):
        return f"{module} (re-implemented, structure reconstructed)"


# --------------------------------------------------------------------------
# The worker: one run, its npz and its states figure; returns metrics + small arrays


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


def _run_case(name: str, duration: float | None, out_dir: str, title: str) -> dict[str, Any]:
    """One run in a worker: writes ``<name>.npz`` and ``<name>_states.png``; returns
    the metrics and the small arrays the combined figures need (or ``error``)."""
    from server.engine.simulation import SimulationError, simulate
    from server.schema import load_preset

    t0 = time.perf_counter()
    out = Path(out_dir)
    try:
        preset = load_preset(name)
        result = simulate(preset, duration=duration)
    except SimulationError as e:
        return {"error": str(e), "wall_s": time.perf_counter() - t0}
    except Exception as e:  # a broken run must not cost the other six their report
        return {"error": f"{type(e).__name__}: {e}", "wall_s": time.perf_counter() - t0}
    npz = result.record.save_npz(out / f"{name}.npz")
    v = result.record.view()
    dt = float(preset.simulation.dt)
    stride = max(1, int(round(1.0 / (FIGURE_RATE_HZ * dt))))
    t = np.asarray(v["t"])
    e = np.asarray(v["q"]) - np.asarray(v["q_ref"])
    de = np.asarray(v["dq"]) - np.asarray(v["dq_ref"])
    deg = 180.0 / math.pi
    event = np.asarray(v["event"]).astype(bool)
    event_t = t[np.asarray(v["mon_idx"])[event]]
    lim = preset.limits
    limits = {k: list(getattr(lim, k)) for k in ("q_lo", "q_hi", "dq_lo", "dq_hi", "u_lo", "u_hi")}
    png = out / f"{name}_states.png"
    q_plot = v["q_true"] if "q_true" in v else v["q"]
    dq_plot = v["dq_true"] if "dq_true" in v else v["dq"]
    _states_figure(
        png,
        f"{title}: {name}, {t.size * dt:g} s",
        t[::stride],
        np.asarray(q_plot)[::stride],
        np.asarray(dq_plot)[::stride],
        np.asarray(v["u"])[::stride],
        limits,
        float(preset.controller.T),
    )
    return {
        "metrics": result.metrics,
        "series": {
            "t": t[::stride].astype(np.float32),
            "e_norm_deg": (np.linalg.norm(e, axis=1) * deg)[::stride].astype(np.float32),
            "de_norm_deg_s": (np.linalg.norm(de, axis=1) * deg)[::stride].astype(np.float32),
            "event_t": event_t,
        },
        "files": [str(npz), str(png)],
        "wall_s": time.perf_counter() - t0,
    }


def _mp_context() -> multiprocessing.context.BaseContext:
    # As server/studies/sweep.py: fork from a clean single-threaded forkserver that has
    # imported the simulator (and here matplotlib) once.
    if sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["server.engine.simulation", "matplotlib.figure", "matplotlib.backends.backend_agg"])
        return ctx
    return multiprocessing.get_context("spawn")


# --------------------------------------------------------------------------
# The cases


def _plan(quick: bool) -> list[Case]:
    """Every case, loaded (or marked not available / failed) in report order."""
    from server.schema import PresetError, load_preset

    specs: list[tuple[str, str, str, str, str]] = []
    for method, name, module in IIWA_CASES:
        label = PROPOSED_LABEL if module is None else _baseline_label(module)
        specs.append((method, name, "iiwa", "proposed" if module is None else "baseline", label))
    for name in FR3_CASES:
        specs.append((name, name, "fr3", "proposed", PROPOSED_LABEL))
    cases = []
    for method, name, family, role, label in specs:
        c = Case(method=method, preset=name, family=family, role=role, label=label)
        try:
            p = load_preset(name)
        except PresetError as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            if "unknown preset" in str(e):
                c.status, c.note = NOT_AVAILABLE, f"load_preset({name!r}): {msg.split(';')[0]}"
            else:
                c.status, c.note = FAILED, f"load_preset({name!r}): {msg}"
        else:
            c.dt_s = float(p.simulation.dt)
            c.h_s = float(p.trigger.h)
            c.T_s = float(p.controller.T)
            c.payload_kg = float(p.plant.payload_kg)
            c.noise = bool(p.simulation.noise.q_std or p.simulation.noise.dq_std)
            c.duration_s = QUICK_DURATION_S[family] if quick else float(p.simulation.duration)
            c.paper = p.paper.model_dump() if p.paper is not None else None
        cases.append(c)
    return cases


def reproduce(
    out: str | os.PathLike[str] = "out/reproduce",
    *,
    quick: bool = False,
    jobs: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> ReproduceResult:
    """Run every case, then write the CSVs, the figures and ``report.md`` into ``out``.

    ``quick`` shortens the runs to :data:`QUICK_DURATION_S`; otherwise each
    runs for its preset's ``simulation.duration``. ``jobs`` worker processes
    (default ``os.cpu_count()``; 1 runs in this process) share the runs, the
    slow pure-Python baselines first. ``progress(fraction)`` is called as
    runs finish. Raises ``ValueError`` for ``jobs < 1`` and ``OSError`` when
    ``out`` cannot be written.
    """
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs = {jobs}: allowed: a whole number >= 1")
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cases = _plan(quick)
    todo = [c for c in cases if c.status == OK]
    todo.sort(key=lambda c: (c.role != "baseline", c.family != "iiwa"))  # the slow runs first
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    steps = len(todo) + 1  # + the report and the combined figures

    def take(c: Case, r: dict[str, Any]) -> None:
        c.wall_s = float(r.get("wall_s", math.nan))
        if "error" in r:
            c.status, c.note = FAILED, r["error"]
            return
        c.metrics, c.series, c.files = r["metrics"], r["series"], r["files"]

    args = [(c.preset, c.duration_s, str(out), c.label) for c in todo]
    if n_jobs == 1 or len(todo) <= 1:
        for i, (c, a) in enumerate(zip(todo, args)):
            take(c, _run_case(*a))
            if progress is not None:
                progress((i + 1) / steps)
    else:
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=_mp_context()) as pool:
            futures = {pool.submit(_run_case, *a): c for c, a in zip(todo, args)}
            pending = set(futures)
            done_n = 0
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        take(futures[fut], fut.result())
                        done_n += 1
                    if progress is not None:
                        progress(done_n / steps)
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    claims = check_claims(cases)
    files: list[Path] = []
    files += write_csvs(cases, out)
    files += _combined_figures(cases, out)
    for c in cases:
        files += [Path(f) for f in c.files]
    files.insert(0, out / "report.md")
    result = ReproduceResult(
        out=out, cases=cases, claims=claims, files=files, quick=quick, jobs=n_jobs, wall_s=time.perf_counter() - t0
    )
    write_report(result, out / "report.md")
    result.wall_s = time.perf_counter() - t0
    if progress is not None:
        progress(1.0)
    return result


# --------------------------------------------------------------------------
# The claims


def _joint_compare(ours: Sequence[Any], theirs: Sequence[Any]) -> tuple[bool | None, list[int]]:
    """(ours lower on every joint, joints where not); None when a value is undefined."""
    a, b = [as_float(v) for v in ours], [as_float(v) for v in theirs]
    if not a or len(a) != len(b) or not all(math.isfinite(v) for v in a + b):
        return None, []
    worse = [j for j in range(len(a)) if not a[j] < b[j]]
    return not worse, worse


def _claim_rmse(prop: Case | None, bases: list[Case], missing: list[Case]) -> Claim:
    text = (
        "The proposed law has a lower steady-state RMSE (t >= T) than both baselines: "
        "position (deg) and velocity (deg/s), per joint (every joint) and overall (RMS over the joints)"
    )
    claim = Claim(1, text, NOT_CHECKED)
    if not _comparable(claim, prop, bases, missing):
        return claim
    pm = prop.metrics
    results: list[bool] = []
    fails: list[str] = []
    for b in bases:
        bm = b.metrics
        for key, unit, what in (("rmse_q_deg", "deg", "position"), ("rmse_dq_deg_s", "deg/s", "velocity")):
            ok, worse = _joint_compare(pm[key], bm[key])
            if ok is None:
                claim.lines.append(f"against {b.method}: {what} RMSE undefined (a run ends before T)")
                claim.why = "an RMSE is undefined: a run ends before T = 4 s"
                return claim
            n = len(pm[key])
            line = f"against {b.method}, {what} per joint [{unit}]: ours [{fmt_list(pm[key])}] vs [{fmt_list(bm[key])}]: "
            if ok:
                line += f"lower on all {n} joints: true"
            else:
                w = ", ".join(f"j{j + 1} ({fmt(pm[key][j])} vs {fmt(bm[key][j])})" for j in worse)
                line += f"lower on {n - len(worse)} of {n}; not on {w}: false"
                fails.append(f"{what} RMSE not lower than {b.method} on {len(worse)} joint(s) ({w})")
            claim.lines.append(line)
            results.append(ok)
            ra, rb = _rms(pm[key]), _rms(bm[key])
            low = ra < rb
            claim.lines.append(
                f"against {b.method}, {what} overall (RMS over the joints) [{unit}]: "
                f"ours {fmt(ra)} vs {fmt(rb)}: {'true' if low else 'false'}"
            )
            results.append(low)
            if not low:
                fails.append(f"overall {what} RMSE {fmt(ra)} {unit} is not below {b.method}'s {fmt(rb)}")
    return _conclude(claim, results, fails, prop, bases, missing)


def _comparable(claim: Claim, prop: Case | None, bases: list[Case], missing: list[Case]) -> bool:
    """Whether a claim against the baselines can be checked; if not, ``claim.why`` says why."""
    if prop is None or not prop.ok:
        claim.why = "the proposed run (iiwa14_paper) did not run"
        return False
    if not bases:
        claim.why = "no baseline run: " + "; ".join(f"{c.preset} {c.status}" for c in missing)
        return False
    return True


def _conclude(claim: Claim, results: list[bool], fails: list[str], prop: Case, bases: list[Case], missing: list[Case]) -> Claim:
    """The verdict of a claim against the baselines, what was not checked, and why it fails."""
    claim.verdict = TRUE if all(results) else FALSE
    if missing:
        claim.lines.append("not checked against: " + "; ".join(f"{c.preset} ({c.status})" for c in missing))
    if fails:
        claim.why = "; ".join(fails + _context(prop, [b for b in bases if any(b.method in f for f in fails)]))
    return claim


def _context(prop: Case, winners: list[Case]) -> list[str]:
    """What the numbers say about a baseline that beats the proposed law on a claim."""
    out = []
    for b in winners:
        m = b.metrics
        tx = as_float(m["transmission_pct"])
        if tx >= 99.0:
            out.append(
                f"{b.method} updates its command at {tx:.1f} % of the base samples: in effect a "
                f"continuously updated controller, against the proposed law's {as_float(prop.metrics['transmission_pct']):.2f} %"
            )
        viol = _violations(m)
        if viol:
            v = m["violations"]
            out.append(f"{b.method} meanwhile leaves its limits (q {v['q']}, dq {v['dq']}, u {v['u']} samples; claim 3)")
    return out


def _claim_transmission(prop: Case | None, bases: list[Case], missing: list[Case]) -> Claim:
    claim = Claim(
        2, "The proposed law transmits less (lower transmission %, events / base samples) than both baselines", NOT_CHECKED
    )
    if not _comparable(claim, prop, bases, missing):
        return claim
    pt = as_float(prop.metrics["transmission_pct"])
    results, fails = [], []
    for b in bases:
        bt = as_float(b.metrics["transmission_pct"])
        low = pt < bt
        base = "" if b.dt_s == prop.dt_s else f" (base samples differ: dt {b.dt_s:g} s vs {prop.dt_s:g} s)"
        claim.lines.append(f"against {b.method}: ours {pt:.2f} % vs {bt:.2f} %{base}: {'true' if low else 'false'}")
        results.append(low)
        if not low:
            fails.append(f"{b.method} transmits {bt:.2f} %, not more than the proposed {pt:.2f} %")
    return _conclude(claim, results, fails, prop, bases, missing)


def _claim_violations(cases: Sequence[Case]) -> Claim:
    claim = Claim(3, "No constraint violation (q, dq, u) for any method, iiwa and FR3", NOT_CHECKED)
    ran = [c for c in cases if c.ok]
    if not ran:
        claim.why = "no run finished"
        return claim
    fails = []
    for c in ran:
        v = c.metrics["violations"]
        bad = {k: int(v[k]) for k in ("q", "dq", "u") if int(v[k])}
        line = f"{c.method}: q {int(v['q'])}, dq {int(v['dq'])}, u {int(v['u'])} violation samples"
        if bad:
            times = c.metrics.get("violation_times", {})
            spans = []
            for k in bad:
                tk = times.get(k) or {}
                if tk.get("first_s") is not None:
                    spans.append(f"{k} from {tk['first_s']:.4g} s to {tk['last_s']:.4g} s")
            n = int(c.metrics.get("samples") or 0)
            share = f" (up to {100 * max(bad.values()) / n:.1f} % of the samples)" if n else ""
            fails.append(
                f"{c.method} leaves its limits: "
                + ", ".join(f"{k} at {n_} samples" for k, n_ in bad.items())
                + share
                + (f" ({'; '.join(spans)})" if spans else "")
            )
            line += ": false"
        else:
            line += ": true"
        claim.lines.append(line)
    missing = [c for c in cases if not c.ok]
    if missing:
        claim.lines.append("not checked: " + "; ".join(f"{c.preset} ({c.status})" for c in missing))
    claim.verdict = FALSE if fails else TRUE
    claim.why = "; ".join(fails)
    return claim


def _claim_miet(cases: Sequence[Case]) -> Claim:
    claim = Claim(
        4,
        "MIET = h for the proposed law: the minimum inter-event time equals the monitoring period h "
        "(iiwa14_paper and the FR3 cases)",
        NOT_CHECKED,
    )
    runs = [c for c in cases if c.role == "proposed"]
    ran = [c for c in runs if c.ok]
    if not ran:
        claim.why = "no run of the proposed law finished"
        return claim
    fails = []
    noise_free = False
    for c in ran:
        miet = c.metrics.get("iet_min_s")
        tol = 0.5 * c.dt_s if math.isfinite(c.dt_s) else 1e-9
        if not is_finite(miet):
            claim.lines.append(f"{c.method}: fewer than two events, no inter-event time: false")
            fails.append(f"{c.method} has fewer than two events")
            continue
        eq = abs(float(miet) - c.h_s) <= tol
        claim.lines.append(f"{c.method}: min IET {fmt_ms(miet)} ms, h = {fmt_ms(c.h_s)} ms: {'true' if eq else 'false'}")
        if not eq:
            if float(miet) > c.h_s:
                why = f"{c.method}: min IET {fmt_ms(miet)} ms = {float(miet) / c.h_s:.3g} h > h"
                if c.family == "fr3" and not c.noise:
                    noise_free = True
            else:
                why = f"{c.method}: min IET {fmt_ms(miet)} ms < h = {fmt_ms(c.h_s)} ms: events closer than h (a fault of the trigger)"
            fails.append(why)
    missing = [c for c in runs if not c.ok]
    if missing:
        claim.lines.append("not checked: " + "; ".join(f"{c.preset} ({c.status})" for c in missing))
    claim.verdict = FALSE if fails else TRUE
    above = [c for c in ran if is_finite(c.metrics.get("iet_min_s")) and float(c.metrics["iet_min_s"]) > c.h_s + 0.5 * c.dt_s]
    below = [c for c in ran if is_finite(c.metrics.get("iet_min_s")) and float(c.metrics["iet_min_s"]) < c.h_s - 0.5 * c.dt_s]
    if above:
        fails.append(
            "where MIET > h the trigger never fired at two consecutive monitoring instants"
            + ("" if below else "; MIET >= h, the theorem's guarantee, holds in every run")
        )
    if noise_free:
        fails.append(
            "the robot's MIET = h on the FR3 comes with its sensor noise, which these runs do not model (paper-map §7, item 6)"
        )
    claim.why = "; ".join(fails)
    return claim


def check_claims(cases: Sequence[Case]) -> list[Claim]:
    """The paper's four claims, each ``true`` / ``false`` / ``not checked``, with the numbers.

    1. the proposed law (``method == "proposed"``) has a lower steady-state
       RMSE than every baseline run, of q and of dq, on every joint and in
       the RMS over the joints; 2. it has a lower transmission %; 3. no run
       violates a limit (``metrics["violations"]`` q, dq, u all zero); 4. for
       every run of the proposed law, ``iet_min_s`` equals ``h_s`` to within
       half a base period. Cases that did not run are listed, not counted;
       claims 1 and 2 are ``not checked`` without a baseline.
    """
    prop = next((c for c in cases if c.family == "iiwa" and c.role == "proposed"), None)
    bases = [c for c in cases if c.family == "iiwa" and c.role == "baseline" and c.ok]
    missing = [c for c in cases if c.family == "iiwa" and c.role == "baseline" and not c.ok]
    return [
        _claim_rmse(prop, bases, missing),
        _claim_transmission(prop, bases, missing),
        _claim_violations(cases),
        _claim_miet(cases),
    ]


# --------------------------------------------------------------------------
# Ours against the paper's figures

_SCALARS = (
    ("transmission_pct", "transmission", "%", 1.0),
    ("iet_mean_s", "mean IET", "ms", 1e3),
    ("iet_min_s", "min IET", "ms", 1e3),
    ("iet_max_s", "max IET", "ms", 1e3),
)
_JOINTWISE = (("rmse_q_deg", "steady-state RMSE of q", "deg"), ("rmse_dq_deg_s", "steady-state RMSE of dq", "deg/s"))


def _half_unit(values: Sequence[float]) -> float:
    """Half the last printed digit of the paper's figures (0.000 means < 0.0005)."""
    decimals = 0
    for v in values:
        s = repr(float(v))
        if "e" in s:
            return 0.0
        decimals = max(decimals, len(s.split(".")[1].rstrip("0")) if "." in s else 0)
    return 0.5 * 10.0 ** (-max(decimals, 1))


def _explain(c: Case, key: str, larger: bool) -> str:
    """Where ``docs/paper-map.md`` (§7, or §8-9 for the baselines) explains a difference, or that it does not."""
    if c.role == "baseline":
        return (
            "paper-map §7 does not cover the baselines: they are re-implemented with a reconstructed structure and a "
            "guessed parameter mapping (paper-map §8.1-8.2, §9.1-9.2) on our plant, the same plant on which "
            "the proposed law already differs from the paper (paper-map §7, items 3-5)"
        )
    if c.family == "iiwa":
        if key in ("transmission_pct",) and larger or key in ("iet_mean_s", "iet_max_s") and not larger:
            return (
                "paper-map §7 (items 3-5): joint 2's lightly damped mode (K_2 = 8000) re-triggers within a few monitoring "
                "periods of each event; neither the inertial set, the start-up offset, the reference nor the "
                "integrator explains the gap, plant dissipation does (joint damping 20 N m s/rad gives about 8 % "
                "and a mean / max IET of 1.2 / 9.6 ms): the paper's plant was most likely more dissipative than MuJoCo's"
            )
        if key == "rmse_q_deg":
            return (
                "the paper's figures come from the authors' own model and tricuspid, whose size, period and plane "
                "it does not give (paper-map §6A and its closing note); paper-map §7 (item 4) found the same pattern: about "
                "0.036 deg on joints 2 and 4 (gravity bias), <= 0.004 deg on the others"
            )
        if key == "rmse_dq_deg_s":
            return (
                "the velocity error depends on the plant's dissipation and the reference's speed, neither given in "
                "the paper (paper-map §7, items 3 and 5: <= 0.4 deg/s here, lower still with more damping)"
            )
        if key == "iet_min_s":
            return "see claim 4"
    if c.family == "fr3":
        if (
            (key == "transmission_pct" and not larger)
            or (key in ("iet_mean_s", "iet_min_s", "iet_max_s") and larger)
            or (key == "rmse_dq_deg_s" and not larger)
        ):
            if not c.noise:
                return (
                    "paper-map §7 (item 6): the robot's transmission, its MIET = h and its velocity RMSE of 1-5 deg/s "
                    "are a property of real sensor noise, which this run does not model (simulation.noise is 0); "
                    "a velocity noise of 0.0075-0.02 rad/s (`--set simulation.noise.dq_std=...`) brings the "
                    "simulation to the robot's figures (README, Reproduction)"
                )
        if key == "rmse_q_deg":
            return (
                "paper-map §7 (item 6): the noise-free simulated FR3 tracks to 0.04-0.11 deg (<= 0.20 deg with the "
                "unmodelled payload); the paper's minimum-jerk waypoints and durations are not given"
            )
    return "paper-map §7 does not explain this difference"


def _differences(c: Case, factor: float = 2.0) -> list[tuple[str, str]]:
    """(clause, why) per figure where ours and the paper's differ by more than ``factor``."""
    if not c.ok or not c.paper:
        return []
    m, p = c.metrics, c.paper
    out = []
    for key, what, unit, scale in _SCALARS:
        ours, theirs = m.get(key), p.get(key)
        if not (is_finite(ours) and is_finite(theirs)) or float(theirs) <= 0 or float(ours) <= 0:
            continue
        r = float(ours) / float(theirs)
        if r > factor or r < 1 / factor:
            larger = r > 1
            out.append(
                (
                    f"{what} {float(ours) * scale:.3g} {unit} against the paper's {float(theirs) * scale:.3g} {unit} "
                    f"({r:.3g} times, {'larger' if larger else 'smaller'})",
                    _explain(c, key, larger),
                )
            )
    for key, what, unit in _JOINTWISE:
        ours, theirs = m.get(key), p.get(key)
        if not ours or not theirs or len(ours) != len(theirs):
            continue
        half = _half_unit(theirs)
        bigger, smaller = [], []
        for j, (a, b) in enumerate(zip(ours, theirs)):
            if not (is_finite(a) and is_finite(b)):
                continue
            a, b = float(a), float(b)
            if b <= 0:  # the paper printed 0.000: its value is below half the last digit
                if half > 0 and a > factor * half:
                    bigger.append(f"j{j + 1} ({a:.3g} against {b:g}, i.e. < {half:g})")
                continue
            r = a / b
            if r > factor:
                bigger.append(f"j{j + 1} ({a:.3g} against {b:g}, x{r:.3g})")
            elif r < 1 / factor:
                smaller.append(f"j{j + 1} ({a:.3g} against {b:g}, x{r:.3g})")
        for joints, larger in ((bigger, True), (smaller, False)):
            if joints:
                out.append(
                    (
                        f"{what} [{unit}] more than {factor:g} times {'larger' if larger else 'smaller'} "
                        f"than the paper's on {', '.join(joints)}",
                        _explain(c, key, larger),
                    )
                )
    return out


def differences(c: Case, factor: float = 2.0) -> list[str]:
    """A sentence per figure where ours and the paper's differ by more than ``factor`` (either way),
    with where ``docs/paper-map.md`` §7 explains it (or that it does not)."""
    return [f"{c.method}: {clause}. Why: {why}." for clause, why in _differences(c, factor)]


# --------------------------------------------------------------------------
# CSV


def _csv_value(v: Any) -> str:
    if v is None:
        return "nan"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def _csv_row(c: Case) -> dict[str, Any]:
    m = c.metrics
    row: dict[str, Any] = {
        "method": c.method,
        "h_s": c.h_s,
        "payload_kg": c.payload_kg,
        "transmission_pct": as_float(m["transmission_pct"]),
        "iet_mean_s": as_float(m["iet_mean_s"]),
        "iet_min_s": as_float(m["iet_min_s"]),
        "iet_max_s": as_float(m["iet_max_s"]),
        "violations": _violations(m),
    }
    for i in range(N_JOINTS):
        row[f"rmse_q_deg_{i + 1}"] = as_float(m["rmse_q_deg"][i]) if i < len(m["rmse_q_deg"]) else math.nan
        row[f"rmse_dq_deg_s_{i + 1}"] = as_float(m["rmse_dq_deg_s"][i]) if i < len(m["rmse_dq_deg_s"]) else math.nan
    return row


def write_csvs(cases: Sequence[Case], out: str | os.PathLike[str]) -> list[Path]:
    """``iiwa_comparison.csv`` and ``fr3_cases.csv``: one row per run that finished."""
    out = Path(out)
    paths = []
    for fname, family, cols in (("iiwa_comparison.csv", "iiwa", IIWA_COLUMNS), ("fr3_cases.csv", "fr3", FR3_COLUMNS)):
        path = out / fname
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for c in cases:
                if c.family == family and c.ok:
                    row = _csv_row(c)
                    w.writerow([_csv_value(row[k]) for k in cols])
        paths.append(path)
    return paths


# --------------------------------------------------------------------------
# Combined figures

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


# --------------------------------------------------------------------------
# report.md


def _rmse_table(cases: Sequence[Case]) -> list[str]:
    head = "| run | quantity | " + " | ".join(f"j{i}" for i in range(1, N_JOINTS + 1)) + " | RMS over joints |"
    lines = [head, "|" + "---|" * (N_JOINTS + 3)]
    for c in cases:
        if not c.ok:
            continue
        p = c.paper or {}
        first = True
        for key, unit in (("rmse_q_deg", "q [deg]"), ("rmse_dq_deg_s", "dq [deg/s]")):
            for src, vals in (("ours", c.metrics[key]), ("paper", p.get(key))):
                cells = [fmt(v) for v in vals] if vals else ["-"] * N_JOINTS
                rms = fmt(_rms(vals)) if vals else "-"
                who = f"**{c.method}**" if first else ""
                first = False
                lines.append(f"| {who} | {unit}, {src} | " + " | ".join(cells) + f" | {rms} |")
    return lines


def _events_table(cases: Sequence[Case], fr3: bool) -> list[str]:
    extra = " h [ms] | payload [kg] |" if fr3 else ""
    lines = [
        f"| run |{extra} transmission % (ours / paper) | mean IET [ms] | min IET [ms] | max IET [ms] "
        f"| violations q / dq / u | barrier breaches |",
        "|" + "---|" * (7 + (2 if fr3 else 0)),
    ]
    for c in cases:
        if not c.ok:
            continue
        m, p = c.metrics, c.paper or {}
        v = m["violations"]
        ex = f" {1e3 * c.h_s:g} | {c.payload_kg:g} |" if fr3 else ""
        lines.append(
            f"| {c.method} |{ex} {fmt(m['transmission_pct'], '.2f')} / {fmt(p.get('transmission_pct'), '.2f')} "
            f"| {fmt_ms(m['iet_mean_s'])} / {fmt_ms(p.get('iet_mean_s'))} | {fmt_ms(m['iet_min_s'])} / {fmt_ms(p.get('iet_min_s'))} "
            f"| {fmt_ms(m['iet_max_s'])} / {fmt_ms(p.get('iet_max_s'))} | {v['q']} / {v['dq']} / {v['u']} "
            f"| {m['barrier_breaches']} |"
        )
    return lines


def write_report(result: ReproduceResult, path: str | os.PathLike[str]) -> Path:
    """``report.md``: the runs, the paper's tables beside ours, the differences, the claims, the figures."""
    path = Path(path)
    cases = result.cases
    L: list[str] = ["# The paper's tables and figures, reproduced", ""]
    mode = (
        "`--quick`: shortened runs (iiwa "
        f"{QUICK_DURATION_S['iiwa']:g} s, FR3 {QUICK_DURATION_S['fr3']:g} s); "
        "the steady-state window t >= T is short, and transmission and IET are over the shortened run, "
        "while the paper's figures are for full runs"
        if result.quick
        else "full runs (each preset's duration)"
    )
    L += [
        f"`petc reproduce`: {mode}. {len([c for c in cases if c.ok])} runs on {result.jobs} worker(s), "
        f"{result.wall_s:.1f} s. Every run is the shipped preset, untuned. Steady state: t >= T (4 s); "
        "RMSE from what the controller measured; transmission % = events / base samples x 100 "
        "(paper-map §11.3; the same base period dt for every iiwa method).",
        "",
    ]
    L += [
        "## Runs",
        "",
        "| run | preset | controller | duration [s] | engine | wall [s] | status |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        eng = c.metrics.get("engine", "-") if c.metrics else "-"
        L.append(
            f"| {c.method} | {c.preset} | {c.label} | {fmt(c.duration_s, 'g')} | {eng} | {fmt(c.wall_s, '.1f')} "
            f"| {c.status}{': ' + c.note if c.note else ''} |"
        )
    L.append("")
    for c in cases:
        if c.status == NOT_AVAILABLE:
            L.append(f"- {c.method} ({c.label}): not available: preset {c.preset} is not shipped; skipped.")
        elif c.status == FAILED:
            L.append(f"- {c.method} ({c.label}): failed: {c.note}")
    if any(not c.ok for c in cases):
        L.append("")

    for family, title in (
        ("iiwa", "## iiwa 14 (paper case A, docs/paper-map.md §6A): the proposed law against the baselines"),
        ("fr3", "## FR3 (paper case B, docs/paper-map.md §6B): the paper's experiment, in simulation"),
    ):
        fc = [c for c in cases if c.family == family]
        L += [title, ""]
        if family == "iiwa":
            L += [
                "Baselines are labelled as what they are: "
                + "; ".join(f"{c.method} = {c.label}" for c in fc if c.role == "baseline")
                + ".",
                "",
            ]
        srcs = [f"{c.method}: {c.paper['source']}" for c in fc if c.ok and c.paper and c.paper.get("source")]
        if srcs:
            L += ["The paper's figures: " + "; ".join(srcs) + ".", ""]
        L += ["### Steady-state RMSE (t >= T) per joint, ours beside the paper's", ""] + _rmse_table(fc) + [""]
        L += ["### Transmission and inter-event times (ours / paper)", ""] + _events_table(fc, family == "fr3") + [""]
        L += ["### Differences of more than a factor 2", ""]
        notes: dict[str, str] = {}
        for c in fc:
            groups: dict[str, list[str]] = {}
            for clause, why in _differences(c):
                groups.setdefault(why, []).append(clause)
            for why, clauses in groups.items():
                mark = notes.setdefault(why, chr(ord("A") + len(notes)))
                L.append(f"- **{c.method}**: " + "; ".join(clauses) + f". Why: note {mark}.")
        if notes:
            L += ["", "Notes:", ""] + [f"{mark}. {why}." for why, mark in notes.items()]
        else:
            L.append("None.")
        L.append("")

    L += ["## The paper's claims, checked", ""]
    for cl in result.claims:
        L.append(f"**Claim {cl.number}: {cl.verdict}.** {cl.text}.")
        L.append("")
        L += [f"- {ln}" for ln in cl.lines]
        if cl.why:
            L.append(f"- {'Why it fails' if cl.verdict == FALSE else 'Why'}: {cl.why}.")
        L.append("")

    L += ["## Files", ""]
    for p in result.files:
        L.append(f"- `{Path(p).name}`")
    L.append("")
    path.write_text("\n".join(L))
    return path
