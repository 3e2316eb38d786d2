"""The reproduction's cases: which runs, a :class:`Case` per run, the plan, and one run in a worker.

The iiwa comparison (``docs/paper-map.md`` §6A, :data:`IIWA_CASES`: the
proposed law against the re-implemented baselines) and the four FR3 cases
(§6B, :data:`FR3_CASES`), each the shipped preset run as is. :func:`_plan`
loads them (or marks them not available / failed); :func:`_run_case` runs
one in a worker process and writes its ``<preset>.npz`` and
``<preset>_states.png`` (:func:`server.studies.reproduce.figures._states_figure`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from server.schema.units import as_float
from server.studies.reproduce.figures import _states_figure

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

PROPOSED_LABEL = "proposed (the paper's law)"
OK, NOT_AVAILABLE, FAILED = "ok", "not available", "failed"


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


# --------------------------------------------------------------------------
# Small helpers on a case's metrics (the claims and the report read them too)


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
