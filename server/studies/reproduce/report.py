"""The reproduction's written outputs: the CSVs and ``report.md``.

- ``iiwa_comparison.csv`` (:data:`IIWA_COLUMNS`, one row per method that
  ran) and ``fr3_cases.csv`` (:data:`FR3_COLUMNS`): :func:`write_csvs`;
- ``report.md``: the runs, the paper's tables beside ours (steady-state RMSE
  per joint [deg], [deg/s]; transmission [%] and inter-event times [ms]),
  the differences of more than a factor 2 with their notes, the claims and
  the files: :func:`write_report`, from a :class:`ReproduceResult`.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.schema.units import as_float, fmt, fmt_ms
from server.studies.reproduce.cases import FAILED, NOT_AVAILABLE, QUICK_DURATION_S, Case, _rms, _violations
from server.studies.reproduce.claims import FALSE, Claim
from server.studies.reproduce.differences import _differences

#: Joints of the arms compared: the per-joint columns of the CSVs and tables.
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
